"""Measured evaluation cells, kept by what their outcome depends on, so an evaluation resumes and grows.

A cell is one controller variant on one object at one pose error, with its per-trial outcomes. Its key
is a digest of (:meth:`ObjectTrials.cell_key`):

- the variant: a policy file's content (or the baseline's name), its image control, the colours;
- ``world``: the world sections of the config (``scene``, ``sim``, ``gripper``, ``grasp``, ``camera``),
  the object's name or path among them;
- ``stage``: the content of the stage's USD file and of the layers it references (:func:`usd_digest`);
- ``object``: the content of the file(s) the object resolves to (:func:`object_digest`): a catalogue
  name (``cylinder``) its ``scenes/objects`` file, a generated part (``parts-test`` expands to paths) or
  a USD file that file and the layers it references, a mesh file its bytes (and a glTF's buffers);
- ``trials``: the trial settings (count, seed, spread) and the pose error;
- ``code``: the code version (:func:`~wgps.files.code_version`), and ``libraries``: the versions of the
  simulator's and the learner's libraries (:data:`LIBRARIES`):

a changed world, object file, planner, judgement or library never reuses a cell. Conditions and pose
errors are drawn from the seed and the policies act noise-free, so a cell is deterministic.

Old ``cells.json`` files stay readable: a cell is found by its key alone, so a cell written under an
older key (before the stage, object content and library versions were part of it) simply matches no
key asked for now and is measured again; it stays in the file beside the new one.
"""

from __future__ import annotations

import hashlib
import json
from importlib import metadata
from pathlib import Path

import numpy as np

from wgps.config import WorldConfig, resolve_path, to_dict
from wgps.errors import WgpsError
from wgps.files import atomic_write, code_version
from wgps.scene import objects

#: Suffix of a variant's name whose image is blanked (part of the cell key).
BLANKED = "(image blanked)"
#: Suffix of a variant's name whose image shows the object at the pose given to the planner (part of the key).
GIVEN_POSE = "(image at given pose)"
#: Suffix of an object's column whose object is drawn in random colours (``--random-colours``).
RECOLOURED = "(random colours)"
#: The distributions whose versions are part of a cell's key: the simulator (warp-lang, newton), the
#: grasp routine's solver (mujoco, and mujoco-warp, which newton's SolverMuJoCo imports) and the learner.
LIBRARIES = ("warp-lang", "newton", "mujoco", "mujoco-warp", "torch")


class CellCache:
    """Measured cells in a JSON file, written atomically after each one; a cell's outcome is its ``payload``
    field (an evaluation's: ``trials``), beside the fields that describe it."""

    def __init__(self, path: Path, fresh: bool = False, payload: str = "trials"):
        self.path, self.payload = path, payload
        self.cells: dict[str, dict] = {}
        self.reused = self.measured = 0
        if path.is_file() and not fresh:
            self.cells = _read_cells(path)

    def get(self, key: str):
        """The cell's outcome (an evaluation's: its trials, see :meth:`TrialResult.per_trial`), or None if it
        was never measured."""
        cell = self.cells.get(key)
        outcome = None if cell is None else cell.get(self.payload)
        self.reused += outcome is not None
        return outcome

    def put(self, key: str, description: dict, outcome) -> None:
        self.measured += 1
        self.cells[key] = {**description, self.payload: outcome}
        atomic_write(self.path, json.dumps(self.cells, indent=1))


def _read_cells(path: Path) -> dict[str, dict]:
    """The cells of the cache file ``path``; a :class:`WgpsError` with the way out where it is damaged or
    is no cells file (it is never overwritten: its cells may be all that is left of a long evaluation)."""
    way_out = "move it away (or pass --fresh to measure every cell again, replacing it)"
    try:
        cells = json.loads(path.read_text())
    except ValueError:  # UnicodeDecodeError among them
        raise WgpsError(f"the cell cache {path} is damaged (not JSON): {way_out}") from None
    except OSError as exc:
        raise WgpsError(f"cannot read the cell cache {path}: {exc.strerror}") from None
    # A cell of an older version (no "trials") is measured again; anything but cells is another file.
    if not isinstance(cells, dict) or not all(isinstance(c, dict) for c in cells.values()):
        raise WgpsError(f"{path} is not a wgps cell cache (a JSON object of cells): {way_out}")
    return cells


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part if isinstance(part, bytes) else json.dumps(part, sort_keys=True).encode())
    return h.hexdigest()[:16]


def file_digest(path: Path) -> str:
    return _digest(path.read_bytes())


def _world_digest(cfg: WorldConfig) -> str:
    """What a trial's outcome depends on besides the controller: the world's sections of the config."""
    d = to_dict(cfg)
    return _digest({k: d[k] for k in ("scene", "sim", "gripper", "grasp", "camera")})


def library_versions() -> dict[str, str]:
    """The installed version of each of :data:`LIBRARIES` (``importlib.metadata``), "not installed" if absent."""
    out = {}
    for name in LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _usd_dependencies(path: Path) -> tuple[list[Path], list[str]]:
    """The files of the layers and assets a USD file references, recursively (``path`` itself not among
    them), and the references that resolve to no file."""
    from pxr import UsdUtils  # deferred: pxr loads to follow a USD file's references; reports never need it

    try:
        layers, assets, unresolved = UsdUtils.ComputeAllDependencies(str(path))
    except Exception:  # noqa: BLE001 -- pxr raises Tf.ErrorException; an unreadable file keys by its bytes
        return [], []
    files = {Path(f).resolve() for f in [*(layer.realPath for layer in layers), *assets] if f}
    files.discard(path.resolve())
    return sorted(f for f in files if f.is_file()), sorted(str(u) for u in unresolved)


def _gltf_buffers(path: Path) -> list[Path]:
    """The external buffer files a glTF file's geometry lives in."""
    try:
        buffers = json.loads(path.read_text()).get("buffers", [])
        uris = [b.get("uri", "") for b in buffers if isinstance(b, dict)]
    except (OSError, ValueError, AttributeError):
        return []
    return sorted(path.parent / u for u in uris if isinstance(u, str) and u and not u.startswith("data:"))


def usd_digest(path: Path) -> str:
    """Digest of a USD file's content and of the files it references (layers, assets) by content, so that
    neither moving a file nor its absolute path enters the key; a reference to no file by its text."""
    dependencies, unresolved = _usd_dependencies(path)
    return _digest(path.read_bytes(), sorted(file_digest(f) for f in dependencies), unresolved)


def object_files(spec: str) -> list[Path]:
    """The file(s) the object ``spec`` resolves to as :func:`~wgps.scene.objects.resolve_object` resolves
    it: a catalogue name to its ``scenes/objects`` file, else a path (absolute, relative to the working
    directory, or to the project root). Empty where ``spec`` names no file."""
    path = objects.object_file(spec) if spec else None
    return [path] if path is not None and path.is_file() else []


def object_digest(spec: str) -> str:
    """What the object ``spec`` is, by content (:func:`object_files`): a USD file's :func:`usd_digest`, a
    mesh file's bytes (a glTF's with its buffers'); ``spec`` itself where it names no file (the stage's
    own object, keyed with the stage, or a name that fails before any trial)."""
    files = object_files(spec)
    if not files:
        return spec
    path = files[0]
    suffix = path.suffix.lower()
    if suffix in objects.USD_SUFFIXES:
        return usd_digest(path)
    buffers = [b for b in _gltf_buffers(path) if b.is_file()] if suffix == ".gltf" else []
    return _digest(path.read_bytes(), [file_digest(b) for b in buffers])


def _stage_digest(cfg: WorldConfig) -> str:
    """The stage's USD file and what it references (its own object among them), by content."""
    path = resolve_path(cfg.scene.stage)
    return usd_digest(path) if path.is_file() else cfg.scene.stage


def run_key(cfg: WorldConfig, **settings) -> str:
    """The key of a run of ``cfg`` (a training, say) with ``settings``: the whole config, the stage and the
    object by content, the code version and the libraries' versions, as a cell's (:class:`ObjectTrials`)."""
    parts = {"stage": _stage_digest(cfg), "object": object_digest(cfg.scene.object), "code": code_version()}
    return _digest(to_dict(cfg), parts, library_versions(), settings)


def image_control(variant: str) -> str:
    """The image control a variant's name ends with (:data:`BLANKED`, :data:`GIVEN_POSE`), or "" for none."""
    return next((c for c in (BLANKED, GIVEN_POSE) if variant.endswith(" " + c)), "")


class ObjectTrials:
    """The cells of one object: their keys, what the cache already holds, and the jobs that measure the rest."""

    def __init__(self, cfg: WorldConfig, conditions: np.ndarray, cache: CellCache, trial_settings: dict):
        self.cfg, self.conditions, self.cache = cfg, conditions, cache
        self.trial_settings = trial_settings
        # The code and the libraries are part of the key: a changed world, planner or judgement, or another
        # simulator, must not reuse old cells. (A key of another shape matches no old cell: measured again.)
        self.key = {
            "world": _world_digest(cfg),
            "stage": _stage_digest(cfg),
            "object": object_digest(cfg.scene.object),
            "trials": trial_settings,
            "code": code_version(),
            "libraries": library_versions(),
        }

    def cell_key(self, name: str, digest: str, offset: float | None, recoloured: bool = False) -> str:
        """The key of variant ``name`` (``digest`` says what it is) at pose error ``offset``, the object in
        its own colour or (``recoloured``) in the random colours of ``--random-colours``."""
        image = image_control(name) or "as seen"
        parts = (self.key, digest, image, offset) + (("random colours",) if recoloured else ())
        return _digest(*parts)

    def cached(self, key: str) -> list[dict] | None:
        """The cell's trials (:meth:`TrialResult.per_trial`) if it was measured, else None."""
        return self.cache.get(key)

    def job(self, controller, pose_error=None, recorder_path=None, colours=None, label=""):
        """The :class:`~wgps.workers.Job` that measures a cell: the trials act noise-free, so its seed is unused."""
        # deferred: workers loads Warp and Newton; reports and the table commands read cells without them
        from wgps.workers import Job

        W = len(self.conditions)
        return Job(
            self.cfg.scene.object,
            self.conditions,
            np.zeros(W, dtype=int),
            controller,
            seed=(0,),
            noisy=False,
            pose_error=pose_error,
            colours=colours,
            recording=recorder_path,
            catch=True,
            label=label,
        )

    def store(self, key: str, name: str, offset: float | None, trials: list[dict]) -> None:
        self.cache.put(
            key, {"variant": name, "object": self.cfg.scene.object, "offset_m": offset, **self.trial_settings}, trials
        )
