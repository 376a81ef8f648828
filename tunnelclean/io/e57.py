"""E57 input (the exchange format laser scanners export) with pye57, the optional ``[e57]`` extra.

Every scan of the file is read with its pose (rotation and translation) applied, so the scans
land in the file's common frame; the scan index travels as ``point_source_id``. Points flagged
invalid by the scanner are dropped. Intensity and colour become LAS-style uint16 attributes.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from tunnelclean.errors import CorruptFileError, EmptyCloudError, UnsupportedFormatError
from tunnelclean.io.cloud import PointCloud
from tunnelclean.io.common import check_coordinates, to_local

__all__ = ["read_e57", "INSTALL_HINT"]

log = logging.getLogger(__name__)

INSTALL_HINT = "pip install 'tunnelclean[e57]' (or: pip install pye57)"


def _pye57(path: Path):
    try:
        import pye57
    except ImportError:
        raise UnsupportedFormatError(path, "reading E57 needs the pye57 package, which is not "
                                     "installed", INSTALL_HINT) from None
    return pye57


def _to_uint16(values: np.ndarray) -> np.ndarray:
    """Intensity or colour as LAS uint16: 0..1 scaled to 0..65535, 0..255 by 257, other ranges
    spread over 0..65535."""
    v = np.asarray(values, dtype=np.float64)
    if not len(v):
        return v.astype(np.uint16)
    lo, hi = float(v.min()), float(v.max())
    if lo >= 0 and hi <= 1:
        v = v * 65535
    elif lo >= 0 and hi <= 255 and np.all(np.mod(v, 1) == 0):
        v = v * 257
    elif lo < 0 or hi > 65535:
        v = (v - lo) / ((hi - lo) or 1) * 65535
    return np.clip(np.round(v), 0, 65535).astype(np.uint16)


def read_e57(path: Path, dtype=np.float64, origin: np.ndarray | None = None) -> PointCloud:
    """Read every scan of an E57 file in the file's frame (each scan's pose applied).

    float32 coordinates are relative to ``origin`` (default: the bounding-box minimum rounded
    down to metres), as for the other readers.
    """
    path = Path(path)
    pye57 = _pye57(path)
    try:
        e57 = pye57.E57(str(path))
    except Exception as exc:   # libE57Format raises its own types for damaged files
        raise CorruptFileError(path, f"cannot decode E57 ({type(exc).__name__}: {exc})",
                               "the file is truncated or corrupt; re-export it from the "
                               "scanner software") from exc
    xyz, attrs = [], {"point_source_id": [], "intensity": [], "red": [], "green": [], "blue": []}
    try:
        for i in range(e57.scan_count):
            header = e57.get_header(i)
            data = e57.read_scan(i, intensity=True, colors=True, transform=True,
                                 ignore_missing_fields=True)
            n = len(data["cartesianX"])
            log.info("E57 scan %d (%s): %d points, pose %s", i, _name(header), n,
                     "applied" if header.has_pose() else "none (identity)")
            xyz.append(np.c_[data["cartesianX"], data["cartesianY"], data["cartesianZ"]])
            attrs["point_source_id"].append(np.full(n, i, dtype=np.uint16))
            for key, field in (("intensity", "intensity"), ("red", "colorRed"),
                               ("green", "colorGreen"), ("blue", "colorBlue")):
                attrs[key].append(data.get(field))
    except (CorruptFileError, EmptyCloudError):
        raise
    except Exception as exc:
        raise CorruptFileError(path, f"cannot read its scans ({type(exc).__name__}: {exc})",
                               "re-export it from the scanner software") from exc
    finally:
        e57.close()
    if not xyz or sum(len(a) for a in xyz) == 0:
        raise EmptyCloudError(path, "the file holds zero points")
    world = np.concatenate(xyz).astype(np.float64)
    check_coordinates(path, world)
    out = {"point_source_id": np.concatenate(attrs.pop("point_source_id"))}
    for key, parts in attrs.items():
        if all(p is not None for p in parts):     # a field only where every scan has it
            out[key] = _to_uint16(np.concatenate(parts))
    if not all(k in out for k in ("red", "green", "blue")):
        for k in ("red", "green", "blue"):
            out.pop(k, None)
    xyz_out, origin = to_local(world, dtype, origin)
    return PointCloud(xyz=xyz_out, origin=origin, attributes=out, path=path)


def _name(header) -> str:
    try:
        return str(header["name"].value())
    except Exception:
        return "unnamed"
