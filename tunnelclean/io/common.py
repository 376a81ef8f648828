"""Shared helpers for readers and writers: atomic writes, coordinate checks, file hashes."""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from tunnelclean.errors import (DiskFullError, InputFileError, InvalidCoordinatesError,
                                MissingFileError, OutputLocationError)

__all__ = ["atomic_path", "disk_full_as_error", "is_disk_full", "check_coordinates", "check_origin",
           "file_hash", "check_input_file",
           "check_not_a_directory", "check_output_dir", "check_writable", "check_room",
           "nearest_existing", "MAX_COORDINATE", "float32_origin", "to_local"]

#: Largest coordinate magnitude (m) a cloud may hold: ten times the Earth's circumference. Larger
#: ones come from a damaged scale, offset or origin, and overflow the float32 tile frames.
MAX_COORDINATE = 1e8


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    A crash or error inside the block leaves no file that looks complete, and an existing file at
    ``path`` is untouched until the new one is whole. A disk that fills in the block raises
    :class:`DiskFullError` naming ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".partial{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        with disk_full_as_error(path):
            yield tmp
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def disk_full_as_error(path: Path, what: str = "it") -> Iterator[None]:
    """Re-raise a full disk inside the block (:func:`is_disk_full`) as :class:`DiskFullError`
    naming ``path``: one line for the user instead of a traceback from the writer."""
    try:
        yield
    except Exception as exc:
        if is_disk_full(exc):
            raise DiskFullError(
                f"{path}: no space left on its disk while writing {what}; free some space or "
                "choose an output folder on another disk") from None
        raise


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` (or an exception it wraps) says the disk or the user's quota is full:
    an OSError with ENOSPC / EDQUOT, or a library error that quotes the system's message
    (lazrs, pyarrow)."""
    import errno

    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", -1)):
            return True
        text = str(exc)
        if "No space left on device" in text or "Disk quota exceeded" in text:
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_coordinates(path: Path, xyz: np.ndarray, origin=None) -> None:
    """Raise :class:`InvalidCoordinatesError` naming the first NaN/Inf point of ``path``, or the
    first beyond :data:`MAX_COORDINATE` metres (``xyz + origin``, the world coordinates)."""
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise InvalidCoordinatesError(
            path, f"{len(bad)} point(s) have NaN or infinite coordinates (first at index {bad[0]})",
            "remove or repair those points before processing",
        )
    if not len(xyz):
        return
    shift = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    lo = xyz.min(axis=0).astype(np.float64) + shift
    hi = xyz.max(axis=0).astype(np.float64) + shift
    if max(np.abs(lo).max(), np.abs(hi).max()) > MAX_COORDINATE:
        far = np.zeros(len(xyz), dtype=bool)
        for i in range(3):
            far |= np.abs(xyz[:, i].astype(np.float64) + shift[i]) > MAX_COORDINATE
        bad = np.flatnonzero(far)
        raise InvalidCoordinatesError(
            path, f"{len(bad)} point(s) lie more than {MAX_COORDINATE:g} m from the coordinate "
            f"origin (first at index {bad[0]})",
            "coordinates that large come from a damaged scale, offset or origin; repair the file")


def float32_origin(xyz) -> np.ndarray:
    """The local origin float32 coordinates are stored against (metres): the minimum corner of
    ``xyz`` (points ``(n, 3)`` or a corner ``(3,)``) rounded down to whole metres, so the offsets
    are at most the cloud's extent and keep millimetres on georeferenced coordinates."""
    return np.floor(np.min(np.reshape(np.asarray(xyz, dtype=np.float64), (-1, 3)), axis=0))


def to_local(xyz: np.ndarray, dtype=np.float64, origin=None,
             base=None) -> tuple[np.ndarray, np.ndarray]:
    """``xyz`` (metres, relative to ``base``; default: world coordinates) re-expressed relative
    to ``origin``, and that origin: float32 offsets when ``dtype`` is float32, float64 otherwise.
    Without ``origin``, float32 takes :func:`float32_origin` and float64 keeps ``base``'s frame
    (the array itself, no copy, where nothing moves)."""
    base = np.zeros(3) if base is None else np.asarray(base, dtype=np.float64)
    single = np.dtype(dtype) == np.float32
    if origin is None:
        if not single:
            return xyz, base
        shift = float32_origin(xyz)
        origin = base + shift
    else:
        origin = np.asarray(origin, dtype=np.float64)
        shift = origin - base
    if not single and not np.any(shift):
        return xyz, origin
    out = xyz - shift
    return (out.astype(np.float32) if single else out), origin


def check_origin(path: Path, origin) -> np.ndarray:
    """A file's recorded local origin as three finite float64 numbers (metres), else
    :class:`CorruptFileError` naming the file: a NaN origin would turn every point into NaN."""
    from tunnelclean.errors import CorruptFileError

    try:
        o = np.asarray(origin, dtype=np.float64)
    except (TypeError, ValueError):
        o = None
    if o is None or o.shape != (3,) or not np.isfinite(o).all() or \
            (np.abs(o) > MAX_COORDINATE).any():
        shown = np.array2string(o, precision=6) if o is not None and o.size <= 6 else \
            (f"shape {o.shape}" if o is not None else "not numbers")
        raise CorruptFileError(path, f"its origin {shown} is not three finite coordinates "
                               f"within {MAX_COORDINATE:g} m",
                               "the file is damaged; write it again")
    return o


def file_hash(path: Path, algorithm: str = "sha256", chunk: int = 1 << 22) -> str:
    """Content hash of a file, ``'sha256:<hex>'``; used to key caches and to record inputs."""
    h = hashlib.new(algorithm)
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return f"{algorithm}:{h.hexdigest()}"


def strict_json(obj, indent: int | None = 1) -> str:
    """JSON that every reader parses: non-finite floats (NaN, inf: "no value here") written as
    null, not as the NaN / Infinity that Python accepts and JSON does not; anything else not
    JSON-native as its string."""
    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, (float, np.floating)):
            return float(v) if np.isfinite(v) else None
        if isinstance(v, np.integer):
            return int(v)
        if isinstance(v, np.bool_):
            return bool(v)
        return v

    return json.dumps(clean(obj), indent=indent, default=str, allow_nan=False)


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
