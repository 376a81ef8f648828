"""Shared helpers for readers and writers: atomic writes, coordinate checks, file hashes."""
from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from tunnelclean.errors import (InputFileError, InvalidCoordinatesError, MissingFileError,
                                OutputLocationError)

__all__ = ["atomic_path", "check_coordinates", "file_hash", "check_input_file", "check_not_a_directory",
           "check_output_dir", "check_writable", "check_room", "nearest_existing"]


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    A crash or error inside the block leaves no file that looks complete, and an existing file at
    ``path`` is untouched until the new one is whole.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".partial{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_coordinates(path: Path, xyz: np.ndarray) -> None:
    """Raise :class:`InvalidCoordinatesError` naming the first NaN/Inf point of ``path``."""
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise InvalidCoordinatesError(
            path, f"{len(bad)} point(s) have NaN or infinite coordinates (first at index {bad[0]})",
            "remove or repair those points before processing",
        )


def file_hash(path: Path, algorithm: str = "sha256", chunk: int = 1 << 22) -> str:
    """Content hash of a file, ``'sha256:<hex>'``; used to key caches and to record inputs."""
    h = hashlib.new(algorithm)
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return f"{algorithm}:{h.hexdigest()}"


def check_not_a_directory(path: str | Path) -> Path:
    """Refuse a folder where a point-cloud file is expected (a missing path is left to the reader)."""
    path = Path(path)
    if path.is_dir():
        raise InputFileError(path, "is a directory, not a point-cloud file",
                             "give the cloud file itself")
    return path


def check_input_file(path: str | Path) -> Path:
    """``path`` as a Path if it is an existing file; else a clear error naming it."""
    path = check_not_a_directory(path)
    if not path.is_file():
        raise MissingFileError(path, "no such file", "check the path")
    return path


def check_output_dir(out: str | Path) -> Path:
    """Refuse an output folder that cannot be created or written: it, or a folder above it, is a
    file, or the folder (where it exists, else the nearest one above it) is not writable. Found
    before any work, not at the first write or the final rename."""
    out = Path(out)
    for p in (out, *out.parents):
        if p.exists() or p.is_symlink():
            if not p.is_dir():
                where = "it is a file" if p == out else f"{p} is a file"
                raise OutputLocationError(f"{out}: cannot create the output folder, {where}; "
                                          "choose another output folder")
            check_writable(p, out)
            break
    return out


def nearest_existing(path: str | Path) -> Path:
    """``path`` if it exists, else the nearest folder above it that does."""
    path = Path(path).absolute()
    for p in (path, *path.parents):
        if p.exists():
            return p
    return Path(path.anchor)


def check_writable(folder: str | Path, out: str | Path | None = None) -> Path:
    """Refuse a folder this process cannot create files in (permissions, a read-only or
    immutable file system), by creating and removing a probe file: ``os.access`` says yes to
    root on read-only mounts. ``out`` is the output folder the message names (default: folder)."""
    folder = Path(folder)
    out = Path(out) if out is not None else folder
    try:
        fd, probe = tempfile.mkstemp(prefix=".tunnelclean-probe-", dir=folder)
    except OSError as exc:
        where = "it is" if folder == out else f"{folder} is"
        raise OutputLocationError(
            f"{out}: cannot write the outputs, {where} not writable ({exc.strerror or exc}); "
            "fix its permissions or choose another output folder") from None
    os.close(fd)
    os.unlink(probe)
    return folder


def check_room(out: str | Path, need_bytes: int, what: str = "the outputs") -> None:
    """Refuse an output folder whose disk has fewer free bytes than ``need_bytes`` (a rough
    estimate of ``what`` a run will write), before any work rather than at a write half-way."""
    import shutil

    if need_bytes <= 0:
        return
    free = shutil.disk_usage(nearest_existing(out)).free
    if free < need_bytes:
        mb = 1 << 20
        raise OutputLocationError(
            f"{out}: {free / mb:,.0f} MB free on its disk, {what} need about "
            f"{need_bytes / mb:,.0f} MB; free some space or choose an output folder on another disk")
