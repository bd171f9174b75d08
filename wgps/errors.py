"""User-facing errors: one readable line, no traceback."""

from __future__ import annotations

import functools
import os
import sys


class WgpsError(Exception):
    """A problem the user can fix (bad config, missing file, broken scene, diverged simulation)."""


class SimulationError(WgpsError):
    """The simulation produced non-finite values."""


def cli_main(func):
    """Wrap a command-line ``main`` so a :class:`WgpsError` prints one line and exits with status 2."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        quiet_warp()
        try:
            return func(*args, **kwargs)
        except WgpsError as exc:
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(2)
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            sys.exit(130)

    return wrapper


def quiet_warp() -> None:
    """Silence Warp's per-module load messages in command-line tools (``WGPS_VERBOSE=1`` keeps them)."""
    if os.environ.get("WGPS_VERBOSE"):
        return
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
