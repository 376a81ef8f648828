"""Point-cloud input and output: LAS/LAZ, PLY, PCD, XYZ/TXT/CSV, NPZ and Parquet; E57 input
(with the optional ``[e57]`` extra).

``read(path)`` returns a :class:`PointCloud`; ``write(path, cloud, classification=..., extra=...)``
writes one atomically. The format follows the file extension.
"""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from tunnelclean.errors import UnsupportedFormatError
from tunnelclean.io.cloud import PointCloud
from tunnelclean.io.common import (atomic_path, check_coordinates, check_input_file,
                                   check_not_a_directory, check_output_dir, file_hash)
from tunnelclean.io.las import iter_las_chunks, read_las, write_las

__all__ = [
    "PointCloud", "read", "write", "iter_chunks", "file_hash", "atomic_path", "check_coordinates",
    "check_input_file", "check_output_dir",
    "READ_FORMATS", "format_of", "read_las", "write_las", "iter_las_chunks", "resolve_scan",
]

READ_FORMATS = {
    ".las": "las", ".laz": "las", ".ply": "o3d", ".pcd": "o3d",
    ".xyz": "text", ".txt": "text", ".csv": "text", ".pts": "text",
    ".npz": "npz", ".parquet": "parquet", ".pq": "parquet", ".e57": "e57",
}


def resolve_scan(path: str | Path) -> Path:
    """The scan an inspection takes: ``path`` itself, or the one point cloud a folder holds; a
    one-line error where there is no such file, no cloud or more than one, or a format no reader
    takes."""
    from tunnelclean.errors import InputFileError

    path = Path(path)
    if path.is_dir():
        scans = sorted(p for p in path.iterdir() if p.suffix.lower() in READ_FORMATS)
        if len(scans) != 1:
            raise InputFileError(path, f"holds {len(scans)} point clouds; an inspection takes one")
        path = scans[0]
    check_input_file(path)
    format_of(path)
    return path


def format_of(path: str | Path) -> str:
    """The reader family of ``path`` from its extension, or :class:`UnsupportedFormatError`."""
    path = Path(path)
    fmt = READ_FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise UnsupportedFormatError(
            path, f"unknown point-cloud extension {path.suffix!r}",
            f"supported: {', '.join(sorted(READ_FORMATS))}",
        )
    return fmt


def read(path: str | Path, dtype=np.float64, origin=None) -> PointCloud:
    """Read any supported point file.

    ``dtype=np.float32`` returns coordinates relative to a local origin (``cloud.origin``), which
    keeps millimetres on georeferenced clouds; float64 returns world coordinates.
    """
    path = check_not_a_directory(path)
    fmt = format_of(path)
    check_input_file(path)
    if fmt == "las":
        return read_las(path, dtype=dtype, origin=origin)
    if fmt == "e57":
        from tunnelclean.io.e57 import read_e57
        return read_e57(path, dtype=dtype, origin=origin)
    if fmt == "o3d":
        from tunnelclean.io.o3d import read_o3d
        return read_o3d(path, dtype=dtype, origin=origin)
    if fmt == "text":
        from tunnelclean.io.text import read_text
        return read_text(path, dtype=dtype, origin=origin)
    if fmt == "npz":
        from tunnelclean.io.tables import read_npz
        return read_npz(path, dtype=dtype, origin=origin)
    from tunnelclean.io.tables import read_parquet
    return read_parquet(path, dtype=dtype, origin=origin)


def write(path: str | Path, cloud: PointCloud, classification=None, extra=None, **kw) -> Path:
    """Write ``cloud`` (with ``classification`` and ``extra`` per-point arrays) atomically."""
    path = Path(path)
    fmt = format_of(path)
    if fmt == "las":
        return write_las(path, cloud, classification=classification, extra=extra, **kw)
    if fmt == "e57":
        raise UnsupportedFormatError(path, "tunnelclean reads E57 but does not write it",
                                     "write LAS/LAZ (.laz) instead")
    if fmt == "o3d":
        from tunnelclean.io.o3d import write_o3d
        return write_o3d(path, cloud, classification, extra)
    if fmt == "text":
        from tunnelclean.io.text import write_text
        return write_text(path, cloud, classification, extra)
    if fmt == "npz":
        from tunnelclean.io.tables import write_npz
        return write_npz(path, cloud, classification, extra)
    from tunnelclean.io.tables import write_parquet
    return write_parquet(path, cloud, classification, extra)


def iter_chunks(path: str | Path, chunk_size: int = 2_000_000, dtype=np.float64,
                origin=None) -> Iterator[PointCloud]:
    """Stream LAS/LAZ in chunks; other formats are read whole and yielded in slices."""
    path = check_not_a_directory(path)
    fmt = format_of(path)
    check_input_file(path)
    if fmt == "las":
        yield from iter_las_chunks(path, chunk_size=chunk_size, dtype=dtype, origin=origin)
        return
    cloud = read(path, dtype=dtype, origin=origin)
    for start in range(0, len(cloud), chunk_size):
        yield cloud.subset(np.arange(start, min(start + chunk_size, len(cloud))))
