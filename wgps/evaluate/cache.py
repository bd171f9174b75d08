"""Measured evaluation cells, kept by what their outcome depends on, so an evaluation resumes and grows.

A cell is one controller variant on one object at one pose error, with its per-trial outcomes. Its key
is a digest of the variant (a policy file's content, or the baseline's name), the world sections of
the config, the object (a mesh file's content), the trial settings, the pose error and the code
version (a changed world, planner or judgement never reuses a cell): conditions
and pose errors are drawn from the seed and the policies act noise-free, so a cell is deterministic.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from wgps.config import WorldConfig, to_dict
from wgps.files import atomic_write, code_version

#: Suffix of a variant's name whose image is blanked (part of the cell key).
BLANKED = "(image blanked)"
#: Suffix of a variant's name whose image shows the object at the pose given to the planner (part of the key).
GIVEN_POSE = "(image at given pose)"
#: Suffix of an object's column whose object is drawn in random colours (``--random-colours``).
RECOLOURED = "(random colours)"


class CellCache:
    """Measured cells in a JSON file, written atomically after each one."""

    def __init__(self, path: Path, fresh: bool = False):
        self.path = path
        self.cells: dict[str, dict] = {}
        self.reused = self.measured = 0
        if path.is_file() and not fresh:
            try:
                self.cells = json.loads(path.read_text())
            except (OSError, ValueError):
                self.cells = {}  # a damaged cache only costs a re-measurement

    def get(self, key: str) -> list[dict] | None:
        """The cell's trials (see :meth:`TrialResult.per_trial`), or None if it was never measured."""
        cell = self.cells.get(key)
        trials = None if cell is None else cell.get("trials")
        self.reused += trials is not None
        return trials

    def put(self, key: str, description: dict, trials: list[dict]) -> None:
        self.measured += 1
        self.cells[key] = {**description, "trials": trials}
        atomic_write(self.path, json.dumps(self.cells, indent=1))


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


def _object_digest(obj: str) -> str:
    path = Path(obj)
    return file_digest(path) if path.is_file() else obj


def image_control(variant: str) -> str:
    """The image control a variant's name ends with (:data:`BLANKED`, :data:`GIVEN_POSE`), or "" for none."""
    return next((c for c in (BLANKED, GIVEN_POSE) if variant.endswith(" " + c)), "")


class ObjectTrials:
    """The cells of one object: their keys, what the cache already holds, and the jobs that measure the rest."""

    def __init__(self, cfg: WorldConfig, conditions: np.ndarray, cache: CellCache, trial_settings: dict):
        self.cfg, self.conditions, self.cache = cfg, conditions, cache
        self.trial_settings = trial_settings
        # The code is part of the key: a changed world, planner or judgement must not reuse old cells.
        self.key = (_world_digest(cfg), _object_digest(cfg.scene.object), trial_settings, code_version())

    def cell_key(self, name: str, digest: str, offset: float | None, recoloured: bool = False) -> str:
        """The key of variant ``name`` (``digest`` says what it is) at pose error ``offset``, the object in
        its own colour or (``recoloured``) in the random colours of ``--random-colours``."""
        image = image_control(name) or "as seen"
        parts = (self.key, digest, image, offset) + (("random colours",) if recoloured else ())
        return _digest(*parts)

    def cached(self, key: str) -> list[dict] | None:
        """The cell's trials (:meth:`TrialResult.per_trial`) if it was measured, else None."""
        return self.cache.get(key)

    def job(self, controller, pose_error=None, recorder_path=None, colours=None):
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
        )

    def store(self, key: str, name: str, offset: float | None, trials: list[dict]) -> None:
        self.cache.put(
            key, {"variant": name, "object": self.cfg.scene.object, "offset_m": offset, **self.trial_settings}, trials
        )
