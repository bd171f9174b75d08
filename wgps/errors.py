"""User-facing errors: one readable line, no traceback."""

from __future__ import annotations


class WgpsError(Exception):
    """A problem the user can fix (bad config, missing file, broken scene, diverged simulation)."""


class SimulationError(WgpsError):
    """The simulation produced non-finite values."""
