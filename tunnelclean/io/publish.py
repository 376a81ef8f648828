"""Output folders published whole: a run locks its output folder, writes everything into a hidden
staging folder beside it, and moves the finished set in at the end, its marker file last.

- The lock is ``.<out>.lock`` beside ``out`` (``fcntl.flock``, released by the kernel when the
  process dies): a second run into the same folder fails at once with :class:`OutputBusyError`
  naming the run that holds it, instead of mixing its files with the first run's.
- The staging folder is ``.<out>.partial-<pid>``. Under the lock, staging folders of runs whose
  process has died are removed, so a killed run leaves no debris past the next run.
- Publishing removes the folder's marker first, then the previous outputs the new set does not
  replace (the outputs of an earlier input), moves the new files in and the marker last: a
  folder holding the marker holds one complete set, never a mix of two runs.
"""
from __future__ import annotations

import atexit
import datetime as dt
import logging
import os
import re
import shutil
import socket
import threading
from collections.abc import Iterable
from pathlib import Path

from tunnelclean.errors import OutputBusyError
from tunnelclean.io.common import check_writable, nearest_existing

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no advisory locks, folders are not locked
    fcntl = None

__all__ = ["open_stage", "publish_stage", "abandon_stage", "lock_path", "stage_prefix",
           "pid_alive", "space_needed"]

log = logging.getLogger(__name__)

_GUARD = threading.Lock()
_HELD: dict[str, _Held] = {}        # staging folder -> the lock its run holds


class _Held:
    def __init__(self, out: Path, stage: Path, fd: int | None, made: list[Path]):
        self.out, self.stage, self.fd, self.made = out, stage, fd, made


def lock_path(out: Path) -> Path:
    """The lock file of an output folder: ``.<name>.lock`` beside it."""
    out = Path(out)
    return out.parent / f".{out.name}.lock"


def stage_prefix(out: Path) -> str:
    """Name prefix of an output folder's staging folders (``.<name>.partial-<pid>``)."""
    return f".{Path(out).name}.partial-"


def pid_alive(pid: int) -> bool:
    """Whether a process with this id runs on this machine."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


#: Bytes per point of a file-based run's work files (tile: index, world and tunnel coordinates,
#: core flag; merged labels), counted once: an under-estimate, so no run that fits is refused.
WORK_BYTES_PER_POINT = 64


def space_needed(input_path: str | Path, work_files: bool = False) -> int:
    """Rough bytes a denoise of ``input_path`` writes: labelled, clean and noise outputs hold the
    input twice over (LAZ from uncompressed LAS: about half of it), plus the tile files of a
    file-based run (streamed, or the flows' stage cache). 0 when the input is not there."""
    path = Path(input_path)
    try:
        size = path.stat().st_size
    except OSError:
        return 0
    suffix = path.suffix.lower()
    need = size // 2 if suffix == ".las" else 2 * size
    if work_files:
        points = size // 32
        if suffix in (".las", ".laz"):
            try:
                from tunnelclean.io.las import read_header

                points = int(read_header(path).point_count)
            except Exception:  # a damaged header is the reader's error to report, not ours
                pass
        need += WORK_BYTES_PER_POINT * points
    return int(need)


def _mkdirs(folder: Path) -> list[Path]:
    """Create ``folder`` and missing parents; returns those created (deepest last)."""
    missing = [p for p in (folder, *folder.parents) if not p.exists()][::-1]
    for p in missing:
        p.mkdir(exist_ok=True)
    return missing


def _lock(out: Path) -> int | None:
    """Take ``out``'s lock without waiting; :class:`OutputBusyError` if another run holds it."""
    if fcntl is None:
        return None
    path = lock_path(out)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 512, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise OutputBusyError(
                f"{out}: another run is writing into this output folder ({holder}; lock "
                f"{path.name}); wait for it to finish or choose another output folder") from None
        # the holder before us may have removed the file on release: lock the one at the path
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.pwrite(fd, (f"pid {os.getpid()} on {socket.gethostname()} since "
                   f"{dt.datetime.now().isoformat(timespec='seconds')}").encode(), 0)
    return fd


def _unlock(held: _Held) -> None:
    if held.fd is not None:
        try:
            os.unlink(lock_path(held.out))     # while still holding it (see _lock)
        except FileNotFoundError:
            pass
        os.close(held.fd)
        held.fd = None


def _remove_stale(out: Path, keep: Path) -> None:
    """Staging folders of ``out`` left by runs that died (called under ``out``'s lock)."""
    pat = re.compile(re.escape(stage_prefix(out)) + r"(\d+)$")
    for p in out.parent.iterdir():
        m = pat.match(p.name)
        if m and p != keep and p.is_dir() and not pid_alive(int(m.group(1))):
            log.info("removing %s, left by a run that did not finish", p)
            shutil.rmtree(p, ignore_errors=True)


def _release_ended() -> None:
    """Release the locks of this process's runs whose staging folder is gone (a run that failed
    and removed its folder without publishing)."""
    with _GUARD:
        for key, held in list(_HELD.items()):
            if not held.stage.exists():
                _finish(key)


def _finish(key: str) -> None:
    held = _HELD.pop(key)
    _unlock(held)
    for d in reversed(held.made):          # folders this run created and left empty
        try:
            d.rmdir()
        except OSError:
            break


def open_stage(out: str | Path, check=None) -> Path:
    """Lock ``out``, run ``check(out)`` under the lock (it raises when the folder holds outputs
    that must not be replaced), remove stale staging folders, and return a new staging folder.

    The writability of ``out`` and of the folder beside it is checked first, before any work."""
    out = Path(out)
    _release_ended()
    check_writable(nearest_existing(out.parent), out)
    if out.exists():
        check_writable(out)
    made = _mkdirs(out.parent)
    held = None
    try:
        held = _Held(out, out.parent / f"{stage_prefix(out)}{os.getpid()}", _lock(out), made)
        if check is not None:
            check(out)
        _remove_stale(out, held.stage)
        if held.stage.exists():
            shutil.rmtree(held.stage)
        held.stage.mkdir()
    except BaseException:
        if held is not None:
            _unlock(held)
        for d in reversed(made):
            try:
                d.rmdir()
            except OSError:
                break
        raise
    with _GUARD:
        _HELD[str(held.stage)] = held
    return held.stage


def publish_stage(stage: str | Path, out: str | Path, previous: Iterable[str] = (),
                  marker: str | None = None) -> list[str]:
    """Move the staged files into ``out`` and release its lock; returns the names published.

    ``previous``: names of the folder's earlier outputs (removed unless the new set replaces
    them); ``marker``: the file that says the set is complete, removed first and moved last.
    Hidden entries of the staging folder (work files) are not published."""
    stage, out = Path(stage), Path(out)
    files = sorted((f for f in stage.iterdir() if not f.name.startswith(".") and f.is_file()),
                   key=lambda f: f.name == marker)
    names = [f.name for f in files]
    out.mkdir(parents=True, exist_ok=True)
    if marker is not None and (out / marker).exists():
        (out / marker).unlink()
    for name in previous:
        if name not in names and name != marker and (out / name).is_file():
            (out / name).unlink()
    for f in files:
        os.replace(f, out / f.name)
    abandon_stage(stage)
    return names


def abandon_stage(stage: str | Path) -> None:
    """Remove a staging folder and release its output folder's lock (a failed run)."""
    stage = Path(stage)
    shutil.rmtree(stage, ignore_errors=True)
    with _GUARD:
        if str(stage) in _HELD:
            _finish(str(stage))


@atexit.register
def _release_all() -> None:
    with _GUARD:
        for key in list(_HELD):
            held = _HELD[key]
            if not held.stage.exists():
                _finish(key)
            else:
                _unlock(held)
