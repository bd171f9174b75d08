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
from wgps.evaluate.trials import run_trials
from wgps.files import atomic_write, code_version

#: Suffix of a variant's name whose image is blanked (part of the cell key).
BLANKED = "(image blanked)"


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


class ObjectTrials:
    """The trials on one object: results come from the cache, or from a World built on first need."""

    def __init__(self, cfg: WorldConfig, conditions: np.ndarray, cache: CellCache, trial_settings: dict, rng):
        self.cfg, self.conditions, self.cache, self.rng = cfg, conditions, cache, rng
        self.trial_settings = trial_settings
        # The code is part of the key: a changed world, planner or judgement must not reuse old cells.
        self.key = (_world_digest(cfg), _object_digest(cfg.scene.object), trial_settings, code_version())
        self.world = None

    def measure(
        self, name: str, digest: str, controller, offset: float | None, pose_error=None, recorder_path=None
    ) -> list[dict]:
        """The trials (:meth:`TrialResult.per_trial`) of one variant (``digest`` names what it is) at one pose error."""
        from wgps.world import World

        key = _digest(self.key, digest, name.endswith(BLANKED), offset)
        hit = None if recorder_path is not None else self.cache.get(key)
        if hit is not None:
            return hit
        if self.world is None:
            self.world = World(self.cfg, num_worlds=len(self.conditions))
        trials = run_trials(
            self.world, controller, self.conditions, self.rng, pose_error=pose_error, recording=recorder_path
        ).per_trial()
        self.cache.put(
            key, {"variant": name, "object": self.cfg.scene.object, "offset_m": offset, **self.trial_settings}, trials
        )
        return trials
