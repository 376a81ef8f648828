"""PLY and PCD through open3d's tensor point cloud (keeps colours, normals, intensity, custom fields)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tunnelclean.errors import CorruptFileError, EmptyCloudError
from tunnelclean.io.cloud import PointCloud
from tunnelclean.io.common import atomic_path, check_coordinates, to_local

__all__ = ["read_o3d", "write_o3d"]


def read_o3d(path: Path, dtype=np.float64, origin: np.ndarray | None = None) -> PointCloud:
    import open3d as o3d

    path = Path(path)
    if path.stat().st_size == 0:
        raise EmptyCloudError(path, "the file is empty")
    try:
        pcd = o3d.t.io.read_point_cloud(str(path))
    except Exception as exc:
        raise CorruptFileError(path, f"open3d cannot read it ({exc})") from exc
    if "positions" not in pcd.point or len(pcd.point.positions) == 0:
        raise EmptyCloudError(path, "the file holds zero points (or open3d could not parse it)")
    xyz = pcd.point.positions.numpy().astype(np.float64)
    check_coordinates(path, xyz)
    attrs: dict[str, np.ndarray] = {}
    for key in pcd.point:
        if key == "positions":
            continue
        arr = pcd.point[key].numpy()
        if key == "colors":
            for i, c in enumerate(("red", "green", "blue")):
                attrs[c] = arr[:, i]
        elif key == "normals":
            for i, c in enumerate(("normal_x", "normal_y", "normal_z")):
                attrs[c] = arr[:, i]
        else:
            attrs[key] = arr[:, 0] if arr.ndim == 2 and arr.shape[1] == 1 else arr
    xyz, origin = to_local(xyz, dtype, origin)
    return PointCloud(xyz=xyz, origin=origin, attributes=attrs, path=path)


def write_o3d(path: Path, cloud: PointCloud, classification=None, extra=None) -> Path:
    import open3d as o3d

    path = Path(path)
    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(cloud.world)
    attrs = dict(cloud.attributes)
    if classification is not None:
        attrs["classification"] = classification
    attrs.update(extra or {})
    rgb_names = ("red", "green", "blue")
    deep = any(np.asarray(attrs[c]).max(initial=0) > 255 for c in rgb_names if c in attrs)
    if all(c in attrs for c in rgb_names) and not (deep and path.suffix.lower() == ".pcd"):
        # PCD packs colour into 8-bit rgb: 16-bit colour stays exact as three scalar fields
        rgb = np.stack([attrs.pop(c) for c in rgb_names], axis=1)
        pcd.point.colors = o3d.core.Tensor(rgb)
    if all(c in attrs for c in ("normal_x", "normal_y", "normal_z")):
        nrm = np.stack([attrs.pop(c) for c in ("normal_x", "normal_y", "normal_z")], axis=1)
        pcd.point.normals = o3d.core.Tensor(nrm.astype(np.float64))
    for k, v in attrs.items():
        v = np.asarray(v)
        if v.ndim == 1 and v.dtype.kind in "iuf":
            # open3d's PLY/PCD writers take float and int32 attributes; keep values exact
            v = v.astype(np.float64 if v.dtype.kind == "f" else np.int32)
            pcd.point[k] = o3d.core.Tensor(v.reshape(-1, 1))
    with atomic_path(path) as tmp:
        ok = o3d.t.io.write_point_cloud(str(tmp), pcd, write_ascii=False)
        if not ok:
            raise CorruptFileError(path, "open3d failed to write the file")
    return path
