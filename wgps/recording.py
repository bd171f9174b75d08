"""USD recordings of rollouts (open them in any USD viewer, e.g. usdview)."""

from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

import numpy as np
from newton.viewer import ViewerUSD
from pxr import Usd

from wgps.errors import WgpsError
from wgps.files import atomic_output
from wgps.scene.parts import is_object_path


def recording_path(folder: Path, *names: str) -> Path:
    """``folder/<name>_<name>.usdc`` (binary USD, about a quarter of the text form's size); a mesh or USD
    path contributes its file stem, odd characters become ``_``
    (a dot in any other name too: policies ``br0.1`` and ``br0.2`` are two files)."""
    parts = [Path(n).stem if is_object_path(n) else n for n in names]
    slug = "_".join("".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in part) for part in parts)
    return Path(folder) / f"{slug}.usdc"


class Recorder:
    """Records one frame per control step of a :class:`~wgps.world.World` to an animated USD file
    (``.usdc`` binary or ``.usda`` text, by the path's suffix).

    Worlds are laid out side by side (``spacing`` [m]) so a batch can be watched at once.
    """

    def __init__(
        self, world, path: str | Path, max_frames: int = 10_000, spacing: float = 1.5, visible_worlds: int = 4
    ):
        path = Path(path)
        if path.suffix not in (".usd", ".usda", ".usdc"):
            raise WgpsError(f"recording path must end in .usd, .usda or .usdc: {path}")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        # Written beside path and renamed over it on close: a kill or a full disk leaves no half a file.
        self._output = contextlib.ExitStack()
        tmp = self._output.enter_context(atomic_output(path))
        self.viewer = ViewerUSD(str(tmp), fps=int(round(1.0 / world.dt)), up_axis="Z", num_frames=max_frames)
        self.viewer.set_model(world.model)
        if world.num_worlds > 1:
            self.viewer.set_visible_worlds(list(range(min(visible_worlds, world.num_worlds))))
            self.viewer.set_world_offsets((0.0, spacing, 0.0))
        self.world = world
        self.frames = 0

    def frame(self) -> None:
        self.viewer.begin_frame(self.frames * self.world.dt)
        self.viewer.log_state(self.world.state_0)
        self.viewer.end_frame()
        self.frames += 1

    def close(self) -> None:
        # ViewerUSD announces the file it wrote, the temporary one, on stdout: said instead on stderr once it
        # has its name (stdout stays clean for --json output).
        with contextlib.redirect_stdout(io.StringIO()):
            self.viewer.close()
        self._output.close()
        print(f"USD recording: {self.path}", file=sys.stderr)


def record_rollout(world, path: str | Path, torques: np.ndarray, grasp: bool = False):
    """Run ``torques: [T, W, 7]`` from a reset (then the grasp routine if ``grasp``), recording every step."""
    rec = Recorder(world, path)
    world.recorder = rec
    try:
        world.reset()
        rec.frame()
        for u in torques:
            world.step(u)
        outcome = world.grasp() if grasp else None
    finally:
        world.recorder = None
        rec.close()
    return outcome


def recording_summary(path: str | Path) -> dict | None:
    """What a recording written by :class:`Recorder` holds (frames, rate, animated prims), or None where
    ``path`` is no recording: a stage without time samples, such as a task stage."""
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # noqa: BLE001 -- pxr raises its own error types for unreadable layers
        raise WgpsError(f"cannot open {path} as USD: {str(exc).strip().splitlines()[0]}") from None
    if stage is None or stage.GetEndTimeCode() <= stage.GetStartTimeCode():
        return None
    prims = list(stage.Traverse())
    animated = [
        p.GetPath().pathString
        for p in prims
        if any(a.GetNumTimeSamples() > 1 for a in p.GetAttributes() if a.GetName().startswith("xformOp"))
    ]
    fps = stage.GetTimeCodesPerSecond()
    frames = int(stage.GetEndTimeCode() - stage.GetStartTimeCode()) + 1
    return {
        "recording": str(path),
        "format": Path(path).suffix.lstrip("."),
        "bytes": Path(path).stat().st_size,
        "frames": frames,
        "fps": fps,
        "seconds": frames / fps,
        "prims": len(prims),
        "animated_prims": len(animated),
    }
