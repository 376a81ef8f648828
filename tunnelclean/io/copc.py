"""COPC output (cloud-optimised LAZ: an octree of LAZ chunks that QGIS and web viewers stream)
with copclib, the optional ``[copc]`` extra.

The points are the LAS records of a labelled cloud, bit for bit (scale and offset kept), arranged
in a level-of-detail octree: a node keeps one point per cell of a ``grid``-cubed lattice and
passes the rest to its children, until a node holds at most ``max_node_points``. The order of the
points therefore differs from the input's (the labelled LAZ keeps the input order). Every extra
dimension (``noise_prob`` and any the input carried) and every VLR other than the CRS (the class
names) is left out: copclib's Python binding cannot describe extra bytes. The run names them in
a warning (:func:`dropped_by_copc`). :func:`check_copc` refuses ``--copc`` before any work when
copclib is missing or the input does not give LAS/LAZ output.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from tunnelclean.errors import ConfigError, UnsupportedFormatError
from tunnelclean.io.common import atomic_path

__all__ = ["write_copc", "octree_keys", "check_copc", "dropped_by_copc", "COPC_INSTALL_HINT"]

log = logging.getLogger(__name__)

COPC_INSTALL_HINT = "pip install 'tunnelclean[copc]' (or: pip install copclib)"

#: COPC holds point formats 6, 7 and 8; 9 and 10 lose their wave packets.
_COPC_FORMAT = {6: 6, 7: 7, 8: 8, 9: 6, 10: 8}


def check_copc(input_path: Path) -> None:
    """Refuse ``--copc`` before a run writes anything: copclib must be installed, and the input
    must give a LAS/LAZ labelled output (LAS, LAZ or E57 input)."""
    from tunnelclean.io import format_of

    try:
        import copclib  # noqa: F401
    except ImportError:
        raise ConfigError(f"--copc needs the copclib package, which is not installed: "
                          f"{COPC_INSTALL_HINT}; or leave out --copc") from None
    path = Path(input_path)
    if format_of(path) not in ("las", "e57"):
        raise UnsupportedFormatError(path, f"--copc is written from a LAS/LAZ labelled output, and "
                                     f"{path.suffix or 'this'} input gives a "
                                     f"{path.suffix or 'non-LAS'} one",
                                     "give LAS/LAZ or E57 input, or leave out --copc")


def dropped_by_copc(header) -> dict[str, list[str]]:
    """What a COPC file written from a LAS with ``header`` leaves out: its extra dimensions by
    name, its VLRs other than the CRS (by description), and wave packets (formats 9, 10)."""
    fmt = header.point_format
    vlrs = [(getattr(v, "description", "") or f"{getattr(v, 'user_id', '')} "
             f"{getattr(v, 'record_id', '')}").strip()
            for v in header.vlrs if getattr(v, "record_id", None) != 2112      # the CRS: kept
            and not (getattr(v, "record_id", None) == 4                      # extra bytes: above
                     and getattr(v, "user_id", "").rstrip("\0") == "LASF_Spec")]
    dropped = {"extra dimensions": list(fmt.extra_dimension_names), "VLRs": vlrs}
    if fmt.id in (4, 5, 9, 10):
        dropped["wave packets"] = ["wavepacket_index", "wavepacket_offset", "wavepacket_size",
                                   "return_point_wave_location", "x_t", "y_t", "z_t"]
    return {k: v for k, v in dropped.items() if v}


def octree_keys(xyz: np.ndarray, center: np.ndarray, halfsize: float, grid: int = 128,
                max_node_points: int = 100_000, max_depth: int = 16) -> np.ndarray:
    """The COPC voxel key (depth, x, y, z) of each point: ``(n, 4)`` int64.

    A node whose points exceed ``max_node_points`` keeps one point per cell of a ``grid``^3
    lattice over the node (the first in input order) and sends the others one level down."""
    n = len(xyz)
    keys = np.zeros((n, 4), dtype=np.int64)
    lo = np.asarray(center, float) - halfsize
    rel = (np.asarray(xyz, float) - lo) / (2 * halfsize)          # 0..1 in the cube
    rest = np.arange(n)
    for depth in range(max_depth + 1):
        if not len(rest):
            break
        cells = 1 << depth
        node = np.clip(np.floor(rel[rest] * cells).astype(np.int64), 0, cells - 1)
        _, inverse, counts = np.unique(node, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        leaf = (counts <= max_node_points)[inverse] | (depth == max_depth)
        stay = leaf.copy()
        inner = np.flatnonzero(~leaf)
        if len(inner):
            sub = np.clip(np.floor(rel[rest[inner]] * cells * grid).astype(np.int64), 0,
                          cells * grid - 1)
            _, first = np.unique(sub, axis=0, return_index=True)
            stay[inner[first]] = True
        keys[rest[stay]] = np.c_[np.full(int(stay.sum()), depth), node[stay]]
        rest = rest[~stay]
    return keys


def _wkt_of(header) -> str:
    for vlr in header.vlrs:
        if getattr(vlr, "record_id", None) == 2112 and hasattr(vlr, "string"):
            return vlr.string
    return ""


def write_copc(path: Path, las, *, grid: int = 128, max_node_points: int = 100_000) -> Path:
    """Write the records of ``las`` (a laspy.LasData) as a COPC file at ``path``, atomically."""
    path = Path(path)
    try:
        import copclib
    except ImportError:
        raise UnsupportedFormatError(path, "writing COPC needs the copclib package, which is not "
                                     "installed", COPC_INSTALL_HINT) from None
    import laspy
    from numpy.lib import recfunctions

    dropped = dropped_by_copc(las.header)
    if dropped:
        log.warning("%s: COPC leaves out %s (copclib cannot write them; the labelled LAS/LAZ "
                    "keeps them)", path,
                    "; ".join(f"{k} {', '.join(v)}" for k, v in dropped.items()))
    fmt = las.header.point_format.id
    if fmt not in _COPC_FORMAT:
        las = laspy.convert(las, point_format_id=7 if las.header.point_format.id in (2, 3, 5)
                            else 6, file_version="1.4")
    elif _COPC_FORMAT[fmt] != fmt:
        las = laspy.convert(las, point_format_id=_COPC_FORMAT[fmt])
    fmt = las.header.point_format.id
    std = list(laspy.PointFormat(fmt).dtype().names)
    records = recfunctions.repack_fields(las.points.array[std])
    scales, offsets = np.asarray(las.header.scales), np.asarray(las.header.offsets)
    xyz = np.c_[las.x, las.y, las.z].astype(np.float64)
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    center = (lo + hi) / 2
    halfsize = float(max((hi - lo).max() / 2, 1e-3)) * (1 + 1e-9) + float(scales.max())
    keys = octree_keys(xyz, center, halfsize, grid=grid, max_node_points=max_node_points)
    order = np.lexsort((keys[:, 3], keys[:, 2], keys[:, 1], keys[:, 0]))
    keys, records = keys[order], records[order]
    starts = np.flatnonzero(np.r_[True, np.any(keys[1:] != keys[:-1], axis=1)])
    ends = np.r_[starts[1:], len(keys)]
    with atomic_path(path) as tmp:
        cfg = copclib.CopcConfigWriter(fmt, copclib.Vector3(*scales), copclib.Vector3(*offsets),
                                       _wkt_of(las.header))
        writer = copclib.FileWriter(str(tmp), cfg)
        try:
            header = writer.copc_config.las_header
            header.min = copclib.Vector3(*lo)
            header.max = copclib.Vector3(*hi)
            info = writer.copc_config.copc_info
            info.center_x, info.center_y, info.center_z = map(float, center)
            info.halfsize = halfsize
            info.spacing = 2 * halfsize / grid
            for a, b in zip(starts, ends):
                d, x, y, z = map(int, keys[a])
                data = np.frombuffer(records[a:b].tobytes(), dtype=np.int8)
                writer.AddNode(copclib.VoxelKey(d, x, y, z), copclib.VectorChar(data))
        finally:
            writer.Close()
    log.info("COPC %s: %d points in %d nodes, depth %d", path, len(records), len(starts),
             int(keys[:, 0].max()))
    return path
