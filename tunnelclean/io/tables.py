"""NPZ and Parquet point files: one array / column per attribute, ``x y z`` for coordinates."""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from tunnelclean.errors import CorruptFileError, EmptyCloudError
from tunnelclean.io.cloud import PointCloud
from tunnelclean.io.common import atomic_path, check_coordinates, check_origin, to_local

__all__ = ["read_npz", "write_npz", "read_parquet", "write_parquet", "write_table"]


def _local(path, xyz, recorded, dtype, origin=None):
    """``xyz`` stored relative to the file's ``recorded`` origin, checked, then relative to
    ``origin`` (:func:`tunnelclean.io.common.to_local`)."""
    recorded = check_origin(path, recorded)
    check_coordinates(path, xyz, recorded)
    return to_local(xyz, dtype, origin, base=recorded)


def read_npz(path: Path, dtype=np.float64, origin=None) -> PointCloud:
    """Read ``xyz`` (or ``x``, ``y``, ``z``), optional ``origin``, and every other array."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise CorruptFileError(path, f"not a readable .npz archive ({exc})") from exc
    if "xyz" in data:
        xyz = np.asarray(data.pop("xyz"), dtype=np.float64)
    elif all(k in data for k in "xyz"):
        xyz = np.stack([data.pop(k) for k in "xyz"], axis=1).astype(np.float64)
    else:
        raise CorruptFileError(path, f"no 'xyz' array (arrays: {sorted(data)})")
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise CorruptFileError(path, f"'xyz' has shape {xyz.shape}, expected (n, 3)")
    if len(xyz) == 0:
        raise EmptyCloudError(path, "the file holds zero points")
    xyz, org = _local(path, xyz, data.pop("origin", np.zeros(3)), dtype, origin)
    bad = [k for k, v in data.items() if np.ndim(v) == 0 or len(v) != len(xyz)]
    if bad:
        raise CorruptFileError(path, f"arrays {bad} do not have one value per point "
                               f"({len(xyz):,} points)", "write the file again with one value "
                               "per point in every array but xyz and origin")
    return PointCloud(xyz=xyz, origin=org, attributes=data, path=path)


def write_npz(path: Path, cloud: PointCloud, classification=None, extra=None) -> Path:
    arrays = {"xyz": cloud.xyz, "origin": cloud.origin, **cloud.attributes}
    if classification is not None:
        arrays["classification"] = np.asarray(classification)
    arrays.update(extra or {})
    with atomic_path(Path(path)) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    return Path(path)


def read_parquet(path: Path, dtype=np.float64, origin=None) -> PointCloud:
    """Read a table with columns ``x y z`` (+ attributes); a recorded origin is in its metadata."""
    import pyarrow.parquet as pq

    path = Path(path)
    try:
        table = pq.read_table(path)
    except Exception as exc:
        raise CorruptFileError(path, f"not a readable Parquet file ({exc})") from exc
    cols = table.column_names
    if not all(c in cols for c in "xyz"):
        raise CorruptFileError(path, f"no x, y, z columns (columns: {cols})")
    if table.num_rows == 0:
        raise EmptyCloudError(path, "the file holds zero points")
    meta = table.schema.metadata or {}
    try:
        org = json.loads(meta.get(b"tunnelclean.origin", b"[0,0,0]"))
    except (ValueError, UnicodeDecodeError):
        raise CorruptFileError(path, "its tunnelclean.origin metadata is not JSON",
                               "the file is damaged; write it again") from None
    xyz = np.stack([table.column(c).to_numpy() for c in "xyz"], axis=1).astype(np.float64)
    xyz, org = _local(path, xyz, org, dtype, origin)
    attrs = {c: table.column(c).to_numpy() for c in cols if c not in ("x", "y", "z")}
    return PointCloud(xyz=xyz, origin=org, attributes=attrs, path=path)


def write_parquet(path: Path, cloud: PointCloud, classification=None, extra=None) -> Path:
    import pyarrow as pa

    cols = {"x": cloud.xyz[:, 0], "y": cloud.xyz[:, 1], "z": cloud.xyz[:, 2]}
    cols.update({k: v for k, v in cloud.attributes.items() if np.ndim(v) == 1})
    if classification is not None:
        cols["classification"] = np.asarray(classification)
    cols.update(extra or {})
    table = pa.table(cols)
    table = table.replace_schema_metadata(
        {"tunnelclean.origin": json.dumps([float(v) for v in cloud.origin])})
    return write_table(table, path)


def write_table(table, path: Path) -> Path:
    """An Arrow table (a result table conformed to its schema,
    :func:`tunnelclean_schemas.tables.conform`) to Parquet at ``path``, written under a
    temporary name and renamed: a reader never sees half a table."""
    import pyarrow.parquet as pq

    with atomic_path(Path(path)) as tmp:
        pq.write_table(table, tmp)
    return Path(path)
