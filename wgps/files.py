"""Writing files so that a kill never leaves a half-written one behind, and the hook that tests it.

:func:`fault_point` marks places where a test may kill the process (``WGPS_KILL_AT``), so the
failure-injection test can show that a run killed anywhere resumes to the same numbers.
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
from pathlib import Path

from wgps.errors import WgpsError

_hits: dict[str, int] = {}
_ROOT = Path(__file__).resolve().parent.parent


def fault_point(name: str) -> None:
    """Test hook: with ``WGPS_KILL_AT="<name>:<k>"`` the process kills itself (SIGKILL, as a power
    cut or ``kill -9`` would) the k-th time it passes the point called ``name``. Otherwise nothing."""
    target = os.environ.get("WGPS_KILL_AT")
    if not target:
        return
    where, _, count = target.rpartition(":")
    if where != name:
        return
    _hits[name] = _hits.get(name, 0) + 1
    if _hits[name] == int(count):
        os.kill(os.getpid(), signal.SIGKILL)


def writable_folder(path: Path, flag: str) -> Path:
    """``path`` as a folder this process may write into (created if missing); a :class:`WgpsError`
    naming ``flag`` (the command-line option that gave it) otherwise."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise WgpsError(f"{flag} {path} is a file, not a folder: choose another {flag}")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise WgpsError(f"cannot create {flag} {path}: {exc.strerror}") from None
    if not os.access(path, os.W_OK):
        raise WgpsError(f"{flag} {path} is not writable: choose another {flag}")
    return path


def atomic_write(path: Path, data: bytes | str, previous: Path | None = None) -> None:
    """Replace ``path`` with ``data`` in one step: written to a temporary file beside it, flushed to
    disk, then renamed over it (a crash leaves either the old file or the new one).

    With ``previous``, the file being replaced is kept there (a hard link, so no copy and no moment
    without a complete ``path``).
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
        f.flush()
        fault_point(f"write:{path.name}")
        os.fsync(f.fileno())
    if previous is not None and path.exists():
        keep = previous.with_name(previous.name + ".tmp")
        keep.unlink(missing_ok=True)
        os.link(path, keep)
        os.replace(keep, previous)
    os.replace(tmp, path)


@functools.cache
def code_version() -> str:
    """The git commit of the code that runs (``abc1234``, ``-dirty`` with uncommitted changes to tracked
    files), or ``unknown``. Untracked files (a run folder, a link to one) do not make it dirty, as in
    setuptools-scm."""
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=_ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=_ROOT, capture_output=True, text=True
        ).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
