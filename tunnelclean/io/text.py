"""XYZ/TXT/CSV point files: whitespace or comma separated, header line optional."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from tunnelclean.errors import ColumnCountError, CorruptFileError, EmptyCloudError
from tunnelclean.io.cloud import PointCloud
from tunnelclean.io.common import atomic_path, check_coordinates, to_local

__all__ = ["read_text", "write_text", "default_column_names"]

_NUM = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^[-+]?(nan|inf|infinity)$", re.I)


def default_column_names(ncol: int) -> list[str]:
    """Names for a header-less file: x y z, then intensity (4), r g b (6), r g b intensity (7)."""
    base = ["x", "y", "z"]
    rest = {3: [], 4: ["intensity"], 6: ["red", "green", "blue"],
            7: ["red", "green", "blue", "intensity"]}.get(ncol)
    if rest is None:
        rest = [f"scalar_{i}" for i in range(3, ncol)]
    return base + rest


def _first_lines(path: Path, n: int = 5) -> list[str]:
    lines = []
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if line.strip():
                lines.append(line.rstrip("\n"))
            if len(lines) >= n:
                break
    return lines


def read_text(path: Path, dtype=np.float64, origin: np.ndarray | None = None) -> PointCloud:
    """Read an ASCII point file; columns named by its header or by :func:`default_column_names`."""
    import pandas as pd

    path = Path(path)
    lines = _first_lines(path)
    if not lines:
        raise EmptyCloudError(path, "the file holds zero points")
    sep = "," if "," in lines[-1] else r"\s+"
    split = (lambda s: [t.strip() for t in s.split(",")]) if sep == "," else str.split
    first = split(lines[0].lstrip("/#").strip())
    has_header = not all(_NUM.match(t) for t in first if t)
    ncol = len(split(lines[1 if has_header and len(lines) > 1 else 0]))
    if ncol < 3:
        raise ColumnCountError(path, f"rows have {ncol} column(s), need at least x y z")
    if has_header:
        names = [t.lower() or f"scalar_{i}" for i, t in enumerate(first)]
        if len(names) != ncol:
            raise ColumnCountError(path, f"header has {len(names)} columns but rows have {ncol}")
    else:
        names = None
    try:
        df = pd.read_csv(path, sep=sep, header=0 if has_header else None,
                         names=None if has_header else list(range(ncol)), engine="c",
                         skip_blank_lines=True, dtype=np.float64,
                         keep_default_na=False, na_values=["nan", "NaN", "NAN"],
                         index_col=False)
    except (pd.errors.ParserError, ValueError) as exc:
        bad = _first_bad_row(path, split, ncol, skip=1 if has_header else 0)
        if bad is not None:
            raise ColumnCountError(path, f"line {bad[0]} has {bad[1]} columns, expected {ncol}",
                                   "every row needs the same columns") from exc
        raise CorruptFileError(path, f"non-numeric value in a point row ({exc})") from exc
    df.columns = names if names is not None else default_column_names(ncol)
    if len(df) == 0:
        raise EmptyCloudError(path, "the file holds zero points")
    if df.shape[1] < 3:
        raise ColumnCountError(path, f"rows have {df.shape[1]} columns, need at least x y z")
    cols = list(df.columns)
    xyz_names = _xyz_columns(path, cols)
    xyz = df[xyz_names].to_numpy(np.float64)
    check_coordinates(path, xyz)
    attrs = {c: df[c].to_numpy() for c in cols if c not in xyz_names}
    for c in ("red", "green", "blue", "classification", "intensity", "point_source_id"):
        if c in attrs and np.all(np.mod(attrs[c], 1) == 0):
            attrs[c] = attrs[c].astype(np.uint16 if c != "classification" else np.uint8)
    return _finish(path, xyz, attrs, dtype, origin)


def _first_bad_row(path: Path, split, ncol: int, skip: int) -> tuple[int, int] | None:
    """(line number, column count) of the first row whose column count is not ``ncol``."""
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            if not line.strip():
                continue
            if skip:
                skip -= 1
                continue
            n = len([t for t in split(line.strip()) if t != ""])
            if n != ncol:
                return lineno, n
    return None


def _xyz_columns(path: Path, cols: list[str]) -> list[str]:
    for trio in (["x", "y", "z"], ["//x", "y", "z"]):
        if all(c in cols for c in trio):
            return trio
    raise ColumnCountError(path, f"no x, y, z columns in header {cols}", "name them x y z")


def _finish(path, xyz, attrs, dtype, origin) -> PointCloud:
    xyz, origin = to_local(xyz, dtype, origin)
    return PointCloud(xyz=xyz, origin=origin, attributes=attrs, path=Path(path))


def write_text(path: Path, cloud: PointCloud, classification=None, extra=None) -> Path:
    """Write a space-separated text file with a header line ``x y z <attributes>``."""
    import pandas as pd

    world = cloud.world
    data = {"x": world[:, 0], "y": world[:, 1], "z": world[:, 2]}
    for k, v in cloud.attributes.items():
        if np.ndim(v) == 1:
            data[k] = v
    if classification is not None:
        data["classification"] = classification
    data.update(extra or {})
    df = pd.DataFrame(data)
    sep = "," if Path(path).suffix.lower() == ".csv" else " "
    with atomic_path(Path(path)) as tmp:
        df.to_csv(tmp, sep=sep, index=False, float_format="%.6f")
    return Path(path)
