"""LAS/LAZ reading and writing with laspy (lazrs backend), bit-exact round trips and chunked reads."""
from __future__ import annotations

import copy
import logging
import os
import threading
from collections import OrderedDict
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from tunnelclean.errors import CorruptFileError, EmptyCloudError
from tunnelclean.io.cloud import PointCloud
from tunnelclean.io.common import (MAX_COORDINATE, atomic_path, check_coordinates, float32_origin,
                                   to_local)

__all__ = ["read_las", "write_las", "iter_las_chunks", "las_header_for", "read_header", "check_header",
           "salvage_las",
           "LEGACY_TO_MODERN_FORMAT", "SCAN_ANGLE_UNIT", "to_modern_format",
           "CLASS_NAMES", "class_lookup_vlr", "add_class_lookup", "read_class_lookup"]

log = logging.getLogger(__name__)

_COORDS = ("X", "Y", "Z")

#: LAS 1.4 legacy point formats store classification in 5 bits (0..31); the class codes 64/65
#: need formats 6..10. Each legacy format maps to the modern one that holds all its fields.
LEGACY_TO_MODERN_FORMAT = {0: 6, 1: 6, 2: 7, 3: 7, 4: 9, 5: 10}


def _laz_backend():
    import laspy

    avail = laspy.LazBackend.detect_available()
    return avail[0] if avail else None


def _open_error(path: Path, exc: Exception) -> CorruptFileError:
    return CorruptFileError(
        path, f"cannot decode LAS/LAZ ({type(exc).__name__}: {exc})",
        "the file is truncated or corrupt; re-export it from the scanner software",
    )


def _attributes_of(las):
    from tunnelclean.io.cloud import LasAttributes

    return LasAttributes(las)


def _xyz_of(rec, header, dtype, origin):
    """Scaled coordinates from a point record, relative to ``origin`` (:func:`to_local`)."""
    xyz = np.empty((len(rec), 3), dtype=np.float64)
    for i, d in enumerate(_COORDS):
        xyz[:, i] = np.asarray(rec[d], dtype=np.float64) * header.scales[i] + header.offsets[i]
    return to_local(xyz, dtype, origin)[0]


def check_header(path: Path, header) -> None:
    """Refuse a header whose scales or offsets are not usable numbers, or whose point count is
    more than an uncompressed file holds (a truncated copy: laspy would log an error and return
    the points present), before any point is read."""
    _check_numbers(path, header)
    if getattr(header, "are_points_compressed", False):
        return            # LAZ: a truncated file fails to decompress (CorruptFileError)
    size = Path(path).stat().st_size
    record = header.point_format.size
    held = max(0, size - int(header.offset_to_point_data)) // record if record else 0
    if header.point_count > held:
        raise _truncated(path, header.point_count, held)


def _check_numbers(path: Path, header) -> None:
    scales = np.asarray(header.scales, dtype=np.float64)
    offsets = np.asarray(header.offsets, dtype=np.float64)
    if not (np.isfinite(scales).all() and (scales > 0).all() and (scales <= 1e3).all()):
        raise CorruptFileError(path, f"the header's scale factors {scales.tolist()} are not "
                               "positive numbers up to 1000 (typical: 0.001)",
                               "the header is damaged; re-export the file")
    if not (np.isfinite(offsets).all() and (np.abs(offsets) <= MAX_COORDINATE).all()):
        raise CorruptFileError(path, f"the header's offsets {offsets.tolist()} are not finite "
                               f"coordinates within {MAX_COORDINATE:g} m",
                               "the header is damaged; re-export the file")


def read_header(path: Path):
    """The LAS/LAZ header alone (no points read); a damaged file raises CorruptFileError.

    A run asks for its input's header at several stages: the file is opened once per version of
    it (resolved path, inode, size, modification time), and each caller gets its own copy."""
    try:
        st = Path(path).stat()
        key = (str(Path(path).resolve()), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    except OSError:
        return _open_header(path)         # no such file: the reader's error names it
    with _HEADERS_LOCK:
        header = _HEADERS.get(key)
        if header is not None:
            _HEADERS.move_to_end(key)
    if header is None:
        header = _open_header(path)
        with _HEADERS_LOCK:
            _HEADERS[key] = header
            while len(_HEADERS) > _HEADERS_KEPT:
                _HEADERS.popitem(last=False)
    return copy.deepcopy(header)


#: The headers :func:`read_header` has read, by file version, the most recent last.
_HEADERS: OrderedDict = OrderedDict()
_HEADERS_KEPT = 32
_HEADERS_LOCK = threading.Lock()


def _open_header(path):
    import laspy

    try:
        with laspy.open(path) as r:
            return r.header
    except Exception as exc:
        raise _open_error(Path(path), exc) from exc


def default_origin(header) -> np.ndarray:
    """A local origin for float32 coordinates, known before any point is read: the header's
    bounding-box minimum (its offsets where that is not finite), :func:`float32_origin`."""
    mins = np.asarray(header.mins, dtype=np.float64)
    if not np.all(np.isfinite(mins)):
        mins = np.asarray(header.offsets, dtype=np.float64)
    return float32_origin(mins)


def _origin_for(header, dtype, origin) -> np.ndarray:
    """The origin a read of this file is relative to: ``origin`` when given, else the header's
    :func:`default_origin` for float32 and zero for float64."""
    if origin is not None:
        return np.asarray(origin, dtype=np.float64)
    return default_origin(header) if np.dtype(dtype) == np.float32 else np.zeros(3)


def read_las(path: Path, dtype=np.float64, origin: np.ndarray | None = None) -> PointCloud:
    """Read a whole LAS/LAZ file. float32 coordinates are relative to ``origin`` (default: bbox min)."""
    import laspy

    check_header(path, read_header(path))
    try:
        las = laspy.read(path, laz_backend=_laz_backend())
    except Exception as exc:  # laspy/lazrs raise many unrelated types for damaged files
        raise _open_error(path, exc) from exc
    if las.header.point_count == 0 or len(las.points) == 0:
        raise EmptyCloudError(path, "the file holds zero points")
    if len(las.points) < las.header.point_count:
        raise _truncated(path, las.header.point_count, len(las.points))
    origin = _origin_for(las.header, dtype, origin)
    xyz = _xyz_of(las.points, las.header, dtype, origin)
    check_coordinates(path, xyz, origin)
    return PointCloud(xyz=xyz, origin=origin, attributes=_attributes_of(las), path=Path(path), las=las)


def iter_las_chunks(path: Path, chunk_size: int = 2_000_000, dtype=np.float64,
                    origin: np.ndarray | None = None) -> Iterator[PointCloud]:
    """Stream a LAS/LAZ file in chunks of at most ``chunk_size`` points (bounded memory)."""
    import laspy

    try:
        reader = laspy.open(path, laz_backend=_laz_backend())
    except Exception as exc:
        raise _open_error(path, exc) from exc
    with reader:
        header = reader.header
        if header.point_count == 0:
            raise EmptyCloudError(path, "the file holds zero points")
        check_header(path, header)
        origin = _origin_for(header, dtype, origin)     # one origin for every chunk
        seen = 0
        try:
            for rec in reader.chunk_iterator(chunk_size):
                seen += len(rec)
                if not len(rec):
                    break
                xyz = _xyz_of(rec, header, dtype, origin)
                check_coordinates(path, xyz, origin)
                las = laspy.LasData(header=copy.deepcopy(header), points=rec)
                yield PointCloud(xyz=xyz, origin=origin, attributes=_attributes_of(las),
                                 path=Path(path), las=las)
        except (CorruptFileError, EmptyCloudError):
            raise
        except Exception as exc:
            raise _open_error(path, exc) from exc
        if seen < header.point_count:
            raise _truncated(path, header.point_count, seen)


def _truncated(path: Path, claimed: int, held: int) -> CorruptFileError:
    return CorruptFileError(
        path, f"truncated: the header says {claimed:,} points, the file holds {held:,} "
        f"({claimed - held:,} missing)",
        "copy or export the file again; to go on with the points it holds, write them to a "
        f"new file first: tunnelclean salvage {path} --out SALVAGED{Path(path).suffix}")


def salvage_las(src: Path, dst: Path, overwrite: bool = False) -> dict:
    """Write the whole point records a truncated LAS / LAZ file holds into ``dst``, a new file
    whose header counts and bounds are those of the points present, and a record of what was
    lost beside it (``<dst name>.salvage.json``). Both are written atomically.

    A LAS file's whole records are read straight from its bytes, up to the last record the file
    holds in full (a cut inside a record loses only that record); a LAZ file is decoded chunk by
    chunk until it stops (a LAZ file cut short has lost its chunk table, at its end, and lazrs
    decodes none of it: CorruptFileError). Extended VLRs, written after the points, are lost with
    the end of the file and are not copied. Returns the record: ``claimed`` (the header's count),
    ``held``, ``lost``, ``evlrs_lost``; nothing is written when the file is whole (``lost`` 0) or
    holds no point.
    """
    import json

    import laspy

    from tunnelclean._version import code_version
    from tunnelclean.errors import ConfigError
    from tunnelclean.io.common import check_input_file, file_hash

    src, dst = Path(src), Path(dst)
    check_input_file(src)
    if dst.suffix.lower() not in (".las", ".laz"):
        raise ConfigError(f"{dst}: the salvaged copy must be a .las or .laz file")
    if dst.resolve() == src.resolve():
        raise ConfigError(f"{dst}: is the damaged input itself; write the salvaged copy to a "
                          "new file")
    side = dst.with_name(f"{dst.name}.salvage.json")
    if not overwrite and (dst.exists() or side.exists()):
        raise ConfigError(f"{dst if dst.exists() else side}: exists; pass --overwrite to replace "
                          "it")
    header = read_header(src)
    _check_numbers(src, header)
    compressed = bool(getattr(header, "are_points_compressed", False))
    array, stopped = (_laz_records(src) if compressed else (_las_records(src, header), None))
    held = len(array)
    size = src.stat().st_size
    record = {"source": str(src), "source_bytes": size, "source_sha256": file_hash(src),
              "claimed": int(header.point_count), "held": held,
              "lost": int(header.point_count) - held, "decoding_stopped": stopped,
              "salvaged": str(dst), "code_version": code_version()}
    if held == 0 and compressed:
        raise CorruptFileError(src, f"no point decodes ({stopped})",
                               "a LAZ file cut short has lost its chunk table (written at its "
                               "end), without which the decoder reads nothing; copy or export "
                               "the file again")
    if held == 0:
        raise EmptyCloudError(src, "no whole point record survives; nothing to salvage")
    if record["lost"] <= 0:
        return record
    points = laspy.ScaleAwarePointRecord(array, header.point_format, header.scales,
                                         header.offsets)
    check_coordinates(src, _xyz_of(points, header, np.float64, np.zeros(3)), np.zeros(3))
    out_header = copy.deepcopy(header)
    record["evlrs_lost"] = int(getattr(header, "number_of_evlrs", 0) or 0)
    out_header.evlrs = None
    record["lost_share"] = record["lost"] / record["claimed"]
    las = laspy.LasData(header=out_header, points=points)
    # the copy whole before its record is written, an earlier salvage's record gone before the
    # new copy lands: a salvaged file never stands beside another salvage's record
    side_tmp = side.with_name(f".{side.name}.partial")
    try:
        with atomic_path(dst) as tmp:
            las.write(tmp, do_compress=dst.suffix.lower() == ".laz", laz_backend=_laz_backend())
            side_tmp.write_text(json.dumps(record, indent=1))
            side.unlink(missing_ok=True)
        os.replace(side_tmp, side)
    finally:
        side_tmp.unlink(missing_ok=True)
    return record


def _las_records(src: Path, header) -> np.ndarray:
    """The whole point records of an uncompressed LAS, straight from its bytes: as many as the
    file holds in full, at most the header's count."""
    size = header.point_format.size
    start = int(header.offset_to_point_data)
    n = min(int(header.point_count), max(0, src.stat().st_size - start) // size) if size else 0
    with open(src, "rb") as f:
        f.seek(start)
        buf = f.read(n * size)
    return np.frombuffer(buf, dtype=header.point_format.dtype(), count=n).copy()


def _laz_records(src: Path) -> tuple[np.ndarray, str | None]:
    """The point records a LAZ decodes, chunk by chunk until it stops, and why it stopped."""
    import laspy

    parts, stopped, dtype = [], None, None
    quiet = logging.getLogger("laspy.lasreader")       # "could only read N of M": said by salvage
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    try:
        with laspy.open(src, laz_backend=_laz_backend()) as reader:
            dtype = reader.header.point_format.dtype()
            for rec in reader.chunk_iterator(50_000):
                if not len(rec):
                    break
                parts.append(rec.array.copy())
    except Exception as exc:             # the chunk that fails to decompress ends it
        stopped = f"{type(exc).__name__}: {exc}"
    finally:
        quiet.setLevel(level)
    if not parts:
        return np.zeros(0, dtype=dtype or np.uint8), stopped
    return np.concatenate(parts), stopped


def las_header_for(xyz_world: np.ndarray, point_format: int = 6, scale: float = 0.001):
    """A fresh LAS 1.4 header for world coordinates: given scale, offset at the rounded minimum."""
    import laspy

    header = laspy.LasHeader(point_format=point_format, version="1.4")
    header.scales = np.full(3, scale)
    lo = np.floor(np.nanmin(xyz_world, axis=0)) if len(xyz_world) else np.zeros(3)
    header.offsets = lo
    return header


#: The LAS 1.4 Classification Lookup VLR: user id "LASF_Spec", record id 0, 256 entries of
#: (class number uint8, description char[15]).
CLASS_LOOKUP_USER_ID, CLASS_LOOKUP_RECORD_ID = "LASF_Spec", 0
_LOOKUP_ENTRY = np.dtype([("code", "u1"), ("description", "S15")])

#: What each LAS code tunnelclean writes means, as the Classification Lookup VLR names it (15
#: characters at most): written into every labelled LAS/LAZ so viewers show names, not numbers.
#: Letters and spaces only: laspy's parser of this VLR drops every other character. The class
#: table (tunnelclean_schemas.classes) shows it as its CLASS_NAMES; it lives with the writer
#: because the schemas build on tunnelclean.io, never the reverse.
CLASS_NAMES = {64: "lining", 65: "ancillary", 2: "pavement track", 7: "noise"}


def class_lookup_vlr(names: dict[int, str] | None = None):
    """The Classification Lookup VLR naming ``names`` (code -> text of at most 15 ASCII
    characters; default: the tunnelclean codes, :data:`CLASS_NAMES`); unused entries carry
    their code and an empty description."""
    import laspy

    if names is None:
        names = CLASS_NAMES
    table = np.zeros(256, dtype=_LOOKUP_ENTRY)
    table["code"] = np.arange(256)
    for code, text in names.items():
        raw = text.encode("ascii")
        if len(raw) > 15:
            raise ValueError(f"class {code} description {text!r} is longer than 15 characters")
        table["description"][int(code)] = raw
    return laspy.VLR(user_id=CLASS_LOOKUP_USER_ID, record_id=CLASS_LOOKUP_RECORD_ID,
                     description="Classification Lookup", record_data=table.tobytes())


def _is_class_lookup(vlr) -> bool:
    return (getattr(vlr, "user_id", "").rstrip("\0") == CLASS_LOOKUP_USER_ID
            and getattr(vlr, "record_id", None) == CLASS_LOOKUP_RECORD_ID)


def add_class_lookup(header, names: dict[int, str] | None = None) -> None:
    """Put the Classification Lookup VLR in ``header`` (replacing one the input carried)."""
    header.vlrs[:] = [v for v in header.vlrs if not _is_class_lookup(v)]
    header.vlrs.append(class_lookup_vlr(names))


def read_class_lookup(header) -> dict[int, str]:
    """The named entries of a header's Classification Lookup VLR ({} when it has none)."""
    for vlr in header.vlrs:
        if not _is_class_lookup(vlr):
            continue
        if hasattr(vlr, "lookups"):        # laspy parsed it (laspy.vlrs.known)
            return {int(c): d for c, d in vlr.lookups.items() if d}
        data = bytes(vlr.record_data)
        n = len(data) // _LOOKUP_ENTRY.itemsize
        table = np.frombuffer(data[:n * _LOOKUP_ENTRY.itemsize], dtype=_LOOKUP_ENTRY)
        return {int(c): d.decode("ascii", "replace") for c, d in
                zip(table["code"], table["description"]) if d}
    return {}


#: formats 6..10 store the scan angle in units of 0.006 degree (int16); 0..5 in whole degrees
SCAN_ANGLE_UNIT = 0.006


def to_modern_format(las):
    """A LasData whose point format can hold classification codes above 31 (6..10, LAS 1.4).

    Every legacy field carries over; the scan angle is the one laspy drops, since it changes name
    and unit (``scan_angle_rank`` in degrees becomes ``scan_angle`` in 0.006 degree steps).
    """
    import laspy

    fmt = las.header.point_format.id
    if fmt not in LEGACY_TO_MODERN_FORMAT:
        return las
    log.info("converting LAS point format %d to %d to store class codes > 31",
             fmt, LEGACY_TO_MODERN_FORMAT[fmt])
    out = laspy.convert(las, point_format_id=LEGACY_TO_MODERN_FORMAT[fmt], file_version="1.4")
    rank = np.asarray(las.points["scan_angle_rank"], dtype=np.float64)
    out.points["scan_angle"] = np.round(rank / SCAN_ANGLE_UNIT).astype(np.int16)
    return out


def write_las(path: Path, cloud: PointCloud, classification: np.ndarray | None = None,
              extra: dict[str, np.ndarray] | None = None, *, scale: float = 0.001,
              creation_date=None, descriptions: dict[str, str] | None = None) -> Path:
    """Write ``cloud`` to LAS/LAZ atomically (temporary name, then rename).

    A cloud read from LAS keeps its header (scales, offsets, VLRs, point format) and raw records;
    only ``classification`` (when given) and the ``extra`` dimensions change. Legacy point formats
    are converted to 6..10 when a class code above 31 must be stored. A written classification
    brings the Classification Lookup VLR (:func:`class_lookup_vlr`); ``descriptions`` gives an
    extra dimension's extra-bytes description (32 characters at most).
    """
    import laspy

    path = Path(path)
    extra = extra or {}
    if cloud.las is not None:
        las = laspy.LasData(header=copy.deepcopy(cloud.las.header), points=cloud.las.points.copy())
        if classification is not None and int(np.max(classification, initial=0)) > 31:
            las = to_modern_format(las)
    else:
        las = _las_from_arrays(cloud, scale=scale,
                               need_modern=classification is not None)
    if classification is not None:
        las.classification = np.asarray(classification, dtype=np.uint8)
    for name, values in extra.items():
        values = np.asarray(values)
        if name not in las.point_format.dimension_names:
            las.add_extra_dim(laspy.ExtraBytesParams(
                name=name, type=values.dtype, description=(descriptions or {}).get(name, "")))
        las[name] = values
    if classification is not None:
        add_class_lookup(las.header)
    if creation_date is not None:
        las.header.creation_date = creation_date
    with atomic_path(path) as tmp:
        las.write(tmp, do_compress=path.suffix.lower() == ".laz", laz_backend=_laz_backend())
    return path


_STANDARD_FROM_ATTR = {
    "intensity": "intensity", "classification": "classification", "point_source_id": "point_source_id",
    "gps_time": "gps_time", "return_number": "return_number", "number_of_returns": "number_of_returns",
    "user_data": "user_data", "scan_angle": "scan_angle", "red": "red", "green": "green", "blue": "blue",
}


def _las_from_arrays(cloud: PointCloud, scale: float, need_modern: bool):
    """A LasData built from a non-LAS cloud: standard dimensions mapped, the rest as extra bytes."""
    import laspy

    attrs = cloud.attributes
    has_rgb = all(c in attrs for c in ("red", "green", "blue"))
    fmt = 7 if has_rgb else 6
    world = cloud.world
    header = las_header_for(world, point_format=fmt, scale=scale)
    for name, values in attrs.items():
        if name in _STANDARD_FROM_ATTR or np.ndim(values) != 1:
            continue
        dt = np.asarray(values).dtype
        if dt.kind not in "iuf" or dt.itemsize > 8:
            continue
        header.add_extra_dim(laspy.ExtraBytesParams(name=name, type=dt))
    las = laspy.LasData(header=header)
    las.x, las.y, las.z = world[:, 0], world[:, 1], world[:, 2]
    dims = set(las.point_format.dimension_names)
    for name, values in attrs.items():
        if np.ndim(values) != 1:
            continue
        target = _STANDARD_FROM_ATTR.get(name, name)
        if target not in dims:
            continue
        values = np.asarray(values)
        if target in ("red", "green", "blue") and values.dtype.kind == "f":
            values = np.clip(values * (65535 if values.max(initial=0) <= 1 else 1), 0, 65535)
        las[target] = values
    return las
