"""User-facing errors: one readable line, no traceback."""

from __future__ import annotations


class WgpsError(Exception):
    """A problem the user can fix (bad config, missing file, broken scene, diverged simulation)."""


class SimulationError(WgpsError):
    """The simulation produced non-finite values."""


class Terminated(BaseException):
    """The process was asked to stop (SIGTERM, SIGHUP): it unwinds as Ctrl-C does, so a run closes its
    Ray workers and leaves its files as a kill would (the last checkpoint kept)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum
