"""The evaluation's two splits: ``dev`` for every tuning run and every choice of a default, ``test`` for the
study alone.

- ``dev``: the generated development parts (``parts-dev``, 7 per family) and the training primitives
  (cylinder, cube, sphere), at placements, pose-error directions and colours from the ``dev`` stream.
- ``test``: the six objects (the three primitives and the novel duck, nut and mechanical part), the
  generated test parts (``parts-test``) and any mesh a user gives, at placements from the ``test``
  stream (:mod:`wgps.seeds`): run by the study, once per study, never to choose a default.

The test split's own objects (``parts-test`` and the three novel objects, recognised by their files'
content, wherever they are copied) are sealed: the dev split refuses them. A user's own mesh may be
evaluated on either split; a tuning run should not use it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from wgps.errors import WgpsError
from wgps.evaluate.cache import file_digest
from wgps.scene.objects import object_file
from wgps.scene.parts import part_set
from wgps.seeds import stream

#: The novel catalogue objects of the test split (the policies never train on them).
NOVEL_OBJECTS = ("duck", "nut", "mechanical_part")
#: The streams of a split (:func:`wgps.seeds.stream` keys): placements, colours, pose errors.
PLACEMENTS, COLOURS, POSE_ERRORS = 0, 1, 2


@dataclass(frozen=True)
class Split:
    """One evaluation split: its name (its stream's purpose) and the objects it evaluates by default."""

    name: str
    """``dev`` or ``test``: the stream its placements, errors and colours come from."""
    objects: str
    """Its default ``--objects``."""

    def placements_rng(self, seed: int) -> np.random.Generator:
        """The stream of the trials' placements."""
        return stream(seed, self.name, PLACEMENTS)

    def colours_rng(self, seed: int) -> np.random.Generator:
        """The stream of the objects' random colours."""
        return stream(seed, self.name, COLOURS)

    def pose_error_rng(self, seed: int, offset: float) -> np.random.Generator:
        """The stream of the pose-error directions at ``offset`` [m] (one per offset, 0.1 mm apart)."""
        return stream(seed, self.name, POSE_ERRORS, round(1e4 * offset))

    def check(self, objects: list[str]) -> None:
        """Refuse, in one line, a sealed test object on the dev split."""
        if self.name != "dev":
            return
        sealed = _sealed_digests()
        for spec in objects:
            path = object_file(spec)
            if path.is_file() and file_digest(path) in sealed:
                raise WgpsError(
                    f"{spec}: a test-split object, sealed for the study (wgps study); tune on the dev split "
                    f"(parts-dev, cylinder, cube, sphere), or evaluate it with --split test"
                )


SPLITS = {
    "dev": Split("dev", "cylinder,cube,sphere,parts-dev"),
    "test": Split("test", "cylinder,cube,sphere,duck,nut,mechanical_part,parts-test"),
}


@cache
def _sealed_digests() -> frozenset[str]:
    """The content digests of the sealed objects' files: the test parts (their USD and mesh files) and the
    novel catalogue objects."""
    files = [object_file(name) for name in NOVEL_OBJECTS]
    for usd in part_set("parts-test"):
        files += [usd, usd.with_suffix(".stl")]
    return frozenset(file_digest(f) for f in files if f.is_file())
