"""Writing files so that a kill or a failed write never leaves a half-written one behind, and the hooks
that test it.

Every file the project writes goes through :func:`atomic_write` (bytes or text) or :func:`atomic_output`
(a temporary path for writers that want a file name: a figure, an image, a USD layer): the new version
replaces the old one in one step, and a write that fails (a full disk, no permission) leaves the previous
version as it was, removes its temporary file and ends with one line naming the file.

:func:`fault_point` marks places where a test may kill the process (``WGPS_KILL_AT``), so the
failure-injection test can show that a run killed anywhere resumes to the same numbers;
``WGPS_FAIL_WRITE`` makes a write fail as a full disk would (:func:`write_fault`).
"""

from __future__ import annotations

import contextlib
import errno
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
    cut, ``kill -9`` or the kernel's out-of-memory killer would) the k-th time it passes the point
    called ``name``. With ``WGPS_KILL_ONCE=<file>`` as well, only the first process of a run to get
    there dies (it creates the file): a Ray actor restarted in its place runs on. Otherwise nothing."""
    target = os.environ.get("WGPS_KILL_AT")
    if not target:
        return
    where, _, count = target.rpartition(":")
    if where != name:
        return
    _hits[name] = _hits.get(name, 0) + 1
    if _hits[name] != int(count):
        return
    once = os.environ.get("WGPS_KILL_ONCE")
    if once:
        try:
            os.close(os.open(once, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return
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


def write_fault(path: Path) -> None:
    """Test hook: with ``WGPS_FAIL_WRITE="<file name>"`` (or ``"<file name>:<k>"``: its k-th write) writing
    that file fails as on a full disk (``OSError`` ENOSPC), after part of it was written. Otherwise nothing."""
    target = os.environ.get("WGPS_FAIL_WRITE")
    if not target:
        return
    name, _, count = target.partition(":")
    if name != Path(path).name:
        return
    key = f"fail:{name}"
    _hits[key] = _hits.get(key, 0) + 1
    if _hits[key] == int(count or 1):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


def _failed(path: Path, existed: bool, exc: OSError) -> WgpsError:
    kept = "its previous version is unchanged" if existed else "nothing was written"
    why = exc.strerror or str(exc) or type(exc).__name__
    return WgpsError(f"could not write {path}: {why} ({kept}); free space or write elsewhere, then run again")


def _remove(tmp: Path) -> None:
    """Remove a temporary file if there is one (its folder may be the reason the write failed)."""
    with contextlib.suppress(OSError):
        tmp.unlink(missing_ok=True)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, data: bytes | str, previous: Path | None = None) -> None:
    """Replace ``path`` with ``data`` in one step: written to a temporary file beside it, flushed to
    disk, then renamed over it (a crash leaves either the old file or the new one; a failed write, the old
    one and a :class:`WgpsError` naming the file).

    With ``previous``, the file being replaced is kept there (a hard link, so no copy and no moment
    without a complete ``path``).
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    existed = path.exists()
    try:
        with open(tmp, "wb") as f:
            raw = data.encode() if isinstance(data, str) else data
            f.write(raw[: len(raw) // 2])
            write_fault(path)
            f.write(raw[len(raw) // 2 :])
            f.flush()
            fault_point(f"write:{path.name}")
            os.fsync(f.fileno())
        if previous is not None and existed:
            keep = previous.with_name(previous.name + ".tmp")
            keep.unlink(missing_ok=True)
            os.link(path, keep)
            os.replace(keep, previous)
        os.replace(tmp, path)
    except OSError as exc:
        _remove(tmp)
        raise _failed(path, existed, exc) from None


@contextlib.contextmanager
def atomic_output(path: Path):
    """``with atomic_output(path) as tmp:`` write the file at ``tmp`` (beside ``path``, with its suffix, so
    a writer that picks the format by the suffix picks the same); on leaving the block it replaces
    ``path`` in one step. A writer that fails (an ``OSError``, or a file it did not write) leaves ``path``
    as it was and ends with a :class:`WgpsError` naming it."""
    path = Path(path)
    tmp = path.with_name(f"{path.stem}.tmp{path.suffix}")
    existed = path.exists()
    try:
        yield tmp
        write_fault(path)
        if not tmp.is_file():
            raise OSError(errno.EIO, "the writer wrote nothing", str(tmp))
        _fsync(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        _remove(tmp)
        raise _failed(path, existed, exc) from None
    except BaseException:
        _remove(tmp)
        raise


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


def export_layer(layer, path: Path) -> None:
    """Write the USD ``layer`` (an ``Sdf.Layer``) to ``path`` as :func:`atomic_output` does; the format
    follows the suffix (.usda text, .usdc binary)."""
    with atomic_output(path) as tmp:
        if not layer.Export(str(tmp)):
            raise OSError(errno.EIO, "USD could not write the layer", str(path))
