"""The reference frame of a tunnel: one centreline that every epoch is cut and measured in.

A change between two epochs is the tunnel's only when both are measured in one frame: an axis
fitted to each epoch moves with a settlement and subtracts part of it. The reference is the first
inspected epoch's centreline, or an alignment the user gives: a ``centreline.json`` of an earlier
run, or a text file of centreline points (``x y z`` or ``chainage x y z`` per line, comma or
space separated, ``#`` comments; chainages in metres, increasing). A frame is named by its
``frame_id``, a hash of its content, which every sections table records.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from tunnelclean.errors import ConfigError, InputFileError
from tunnelclean.geometry.axis import Centreline

__all__ = ["frame_id", "load_alignment", "save_centreline", "check_on_reference",
           "read_reference", "write_reference", "add_reference_levels", "records_positions",
           "REFERENCE_DIR", "LEVELS"]

#: An alignment file larger than this is not a centreline (bytes).
_MAX_BYTES = 50_000_000


def frame_id(cl: Centreline) -> str:
    """A short content hash of a centreline (16 hex digits): equal frames, equal ids."""
    text = json.dumps(cl.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def save_centreline(cl: Centreline, path: Path) -> Path:
    """Write ``cl`` as ``centreline.json`` (atomically)."""
    from tunnelclean.io import atomic_path

    with atomic_path(Path(path)) as tmp:
        Path(tmp).write_text(json.dumps(cl.to_dict()))
    return Path(path)


def _from_json(path: Path, text: str) -> Centreline:
    try:
        d = json.loads(text)
    except ValueError as exc:
        raise InputFileError(path, f"is not JSON ({exc.msg} at line {exc.lineno})",
                             "give a centreline.json of an earlier run or a text file of "
                             "centreline points") from None
    if not isinstance(d, dict) or "centre" not in d:
        raise InputFileError(path, "is JSON but not a centreline (no 'centre' list)",
                             "give a centreline.json of an earlier run")
    try:
        centre = np.asarray(d["centre"], dtype=np.float64)
        s = np.asarray(d.get("s", []), dtype=np.float64)
        up = d.get("up")
        up = None if up is None else np.asarray(up, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputFileError(path, "holds centreline values that are not numbers") from None
    return _checked(path, centre, s if len(s) else None, bool(d.get("curved", len(centre) > 2)),
                    up)


def _from_text(path: Path, text: str) -> Centreline:
    rows = []
    for k, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").replace(";", " ").split()
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            if not rows:             # a header line
                continue
            raise InputFileError(path, f"line {k} is not numbers",
                                 "give 'x y z' or 'chainage x y z' per line") from None
        if len(vals) not in (3, 4):
            raise InputFileError(path, f"line {k} has {len(vals)} values",
                                 "give 'x y z' or 'chainage x y z' per line")
        rows.append(vals)
    if not rows or len({len(r) for r in rows}) != 1:
        raise InputFileError(path, "holds no centreline points (or lines of different lengths)",
                             "give 'x y z' or 'chainage x y z' per line")
    a = np.asarray(rows, dtype=np.float64)
    s = a[:, 0] if a.shape[1] == 4 else None
    return _checked(path, a[:, -3:], s, len(a) > 2, None)


def _checked(path: Path, centre: np.ndarray, s: np.ndarray | None, curved: bool,
             up: np.ndarray | None) -> Centreline:
    if centre.ndim != 2 or centre.shape[1] != 3 or len(centre) < 2:
        raise InputFileError(path, "needs at least two 3D centreline points")
    if not np.isfinite(centre).all() or (s is not None and not np.isfinite(s).all()):
        raise InputFileError(path, "holds a centreline value that is NaN or infinite")
    step = np.linalg.norm(np.diff(centre, axis=0), axis=1)
    if (step <= 1e-6).any():
        raise InputFileError(path, "repeats a centreline point (two points closer than 1 um)")
    if s is not None:
        if len(s) != len(centre) or (np.diff(s) <= 0).any():
            raise InputFileError(path, "has chainages that do not increase point by point")
        gap = np.abs(np.diff(s) - step) / step
        if gap.max() > 0.05:
            raise InputFileError(path, f"has chainages that differ from the points' spacing by "
                                 f"{100 * gap.max():.0f} %", "give chainages along the points")
    if up is not None and (up.shape != (3,) or not np.isfinite(up).all()
                           or np.linalg.norm(up) == 0):
        raise InputFileError(path, "has an 'up' that is not a 3D direction")
    if up is not None:
        up = up / np.linalg.norm(up)
    curved = curved and _bends(centre)
    cl = Centreline.from_points(centre, curved, up)
    if s is not None:
        cl.s = s.copy()
    return cl


def _bends(centre: np.ndarray, tol: float = 1e-3) -> bool:
    """Whether points leave the chord between the ends by more than ``tol`` m."""
    d = centre[-1] - centre[0]
    d = d / np.linalg.norm(d)
    rel = centre - centre[0]
    off = rel - (rel @ d)[:, None] * d
    return bool(np.linalg.norm(off, axis=1).max() > tol)


def load_alignment(path) -> Centreline:
    """The centreline of an alignment file (centreline.json or a text file of points), or a
    one-line :class:`InputFileError` that names the file and what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "does not exist" if not path.exists() else "is not a file")
    if path.stat().st_size > _MAX_BYTES:
        raise InputFileError(path, f"is {path.stat().st_size / 1e6:.0f} MB; an alignment is a "
                             "list of centreline points")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise InputFileError(path, "is not a text file",
                             "give a centreline.json or a text file of points") from None
    head = text.lstrip()[:1]
    return _from_json(path, text) if head in ("{", "[") else _from_text(path, text)


#: What a user does about a scan off the tunnel's reference (inspect's options).
OFF_REFERENCE_REMEDY = ("register the scan to the first epoch's coordinates, give the alignment "
                        "it is in (--alignment), or inspect it under another --tunnel name")


def check_on_reference(reference: Centreline, own: Centreline, where: str,
                       tolerance: float = 1.0, max_angle_deg: float = 5.0,
                       remedy: str = OFF_REFERENCE_REMEDY) -> None:
    """Refuse a cloud whose own axis lies off the reference: a scan in another coordinate
    system (not registered to the first epoch) would be cut across, not along, the tunnel."""
    local = reference.to_local(own.centre)
    off = float(np.hypot(local[:, 1], local[:, 2]).max())
    t_ref = reference.frame_at(np.clip(local[:, 0], reference.s[0], reference.s[-1]))[1]
    cos = np.abs(np.einsum("ij,ij->i", t_ref, own.tangent))
    angle = float(np.degrees(np.arccos(np.clip(cos.min(), -1.0, 1.0))))
    if off > tolerance or angle > max_angle_deg:
        raise ConfigError(
            f"{where}: the scan's axis lies {off:.2f} m and {angle:.1f} degrees off the tunnel's "
            f"reference centreline (allowed {tolerance:g} m, {max_angle_deg:g} degrees); {remedy}")


#: The reference frame's folder under ``runs/<tunnel>/``: ``centreline.json``,
#: ``reference.json`` (where it came from, its frame id, the sections fit of the tunnel) and
#: ``sections.parquet`` (the first epoch's sections: where later epochs measure span and crown).
REFERENCE_DIR = "reference"
LEVELS = "sections.parquet"


def read_reference(tunnel_dir) -> dict | None:
    """The tunnel's reference record (with ``centreline``: the path of its centreline.json),
    or None where the tunnel has none yet."""
    ref = Path(tunnel_dir) / REFERENCE_DIR
    rec_path, cl_path = ref / "reference.json", ref / "centreline.json"
    if not rec_path.is_file() or not cl_path.is_file():
        return None
    try:
        rec = json.loads(rec_path.read_text())
    except ValueError:
        raise InputFileError(rec_path, "is not a readable reference record",
                             f"remove {ref} to let the next inspection make a new one") from None
    cl = load_alignment(cl_path)
    if rec.get("frame_id") != frame_id(cl):
        raise InputFileError(cl_path, "does not match its reference.json (edited in place?)",
                             f"restore it, or remove {ref} to make a new reference")
    levels = ref / LEVELS
    if levels.is_file() and not _readable_table(levels):
        raise InputFileError(levels, "is not a readable sections table (damaged?); later epochs "
                             "measure span and crown where it says",
                             f"restore it, or remove it to let the next inspection give the "
                             f"reference new positions (or remove {ref} to make a new reference)")
    # a readable table of an older version, without positions: none (the next run adds them)
    return {**rec, "centreline": str(cl_path),
            "levels": str(levels) if levels.is_file() and records_positions(levels) else None}


def _readable_table(path) -> bool:
    """Whether a file reads as a Parquet table (its schema and row groups' metadata)."""
    import pyarrow.parquet as pq

    try:
        pq.ParquetFile(path).metadata
    except (OSError, ValueError):
        return False
    return True


def write_reference(tunnel_dir, cl: Centreline, made_from: dict, levels=None) -> dict:
    """Make ``cl`` the tunnel's reference unless another run made one first (then that one is
    returned: the first to publish wins, atomically). ``made_from`` says where it came from;
    ``levels``: the sections.parquet whose span and crown positions later epochs measure at."""
    import os
    import tempfile

    ref = Path(tunnel_dir) / REFERENCE_DIR
    existing = read_reference(tunnel_dir)
    if existing is not None:
        return existing
    tmp = Path(tempfile.mkdtemp(prefix=".reference-", dir=Path(tunnel_dir)))
    try:
        save_centreline(cl, tmp / "centreline.json")
        rec = {"frame_id": frame_id(cl), **made_from}
        (tmp / "reference.json").write_text(json.dumps(rec, indent=1))
        if levels is not None and records_positions(levels):
            import shutil

            shutil.copyfile(levels, tmp / LEVELS)
        try:
            os.rename(tmp, ref)            # fails where another run published first
        except OSError:
            pass
    finally:
        if tmp.exists():
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)
    return read_reference(tunnel_dir)


def records_positions(sections) -> bool:
    """Whether a sections.parquet records where span and crown were measured (a table of an
    older version does not: a reference must not adopt it, or every later epoch is refused)."""
    import pyarrow.parquet as pq

    from tunnelclean.geometry.extremes import POSITIONS

    try:
        names = set(pq.read_schema(sections).names)
    except (OSError, ValueError):
        return False
    return set(POSITIONS) <= names


def add_reference_levels(tunnel_dir, levels) -> bool:
    """Give a reference made without them (by an older version, or holding an older table
    without them) the span and crown positions of ``levels`` (a sections.parquet cut in its
    frame); False where it already has some."""
    from tunnelclean.io import atomic_path

    dst = Path(tunnel_dir) / REFERENCE_DIR / LEVELS
    if (dst.exists() and records_positions(dst)) or not records_positions(levels):
        return False
    with atomic_path(dst) as tmp:
        tmp.write_bytes(Path(levels).read_bytes())
    return True
