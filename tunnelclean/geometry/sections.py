"""Cross-sections along the tunnel axis: stations, slabs, projection, fits, one row per fit.

Stations are chainages on the centreline: regular spacing, explicit values, or one per ring
(``point_source_id`` or any integer attribute; the station is the ring's median chainage and
the slab is the ring itself). Slab points are projected onto the cross-section plane at the
station (left / up axes of the centreline frame) before fitting.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from tunnelclean.errors import ConfigError
from tunnelclean.geometry.arcs import fit_arcs, one_blas_thread
from tunnelclean.geometry.axis import Centreline
from tunnelclean.geometry.extremes import measure_span_crown
from tunnelclean.geometry.fitting import fit_circle, fit_ellipse

__all__ = ["Section", "stations_regular", "slice_sections", "fit_sections", "angle_mask",
           "choose_fit", "opening_note"]

log = logging.getLogger(__name__)


@dataclass
class Section:
    station: float
    ring: int | None
    xy: np.ndarray            # (m, 2) projected points in the section plane (x left, y up)
    origin: np.ndarray        # frame origin (world)
    left: np.ndarray
    up: np.ndarray
    thickness: float
    #: where span and crown are measured (crown across-position, left and right walls' heights,
    #: m; a reference epoch's), or None: at this section's own extremes (geometry.extremes)
    at: tuple[float, float, float] | None = None


def stations_regular(cl: Centreline, spacing: float, s_min: float, s_max: float,
                     max_count: int | None = None) -> np.ndarray:
    """Chainages every ``spacing`` m over [s_min, s_max]; more than ``max_count`` is refused
    before any is made (a spacing of 1e-7 m would plan hundreds of millions)."""
    first = np.ceil(s_min / spacing) * spacing
    count = int(np.floor((s_max + 1e-9 - first) / spacing)) + 1
    if max_count is not None and count > max_count:
        span = s_max - s_min
        raise ConfigError(
            f"station spacing {spacing:g} m plans {count:,} sections on {span:.1f} m of tunnel, "
            f"more than its points can fill (at most {max_count:,}); use a spacing of at least "
            f"{span / max_count:.3g} m (default 1)")
    return np.arange(first, s_max + 1e-9, spacing)


def angle_mask(xy: np.ndarray, exclude: list[tuple[float, float]] | None) -> np.ndarray:
    """Keep points outside the excluded angle windows (degrees, measured about the frame origin
    from the left axis, counter-clockwise; e.g. (-135, -45) drops the invert; a window with
    lo > hi wraps round 180 degrees: (100, -100) drops the right-hand side 100..180..-100)."""
    keep = np.ones(len(xy), bool)
    if not exclude:
        return keep
    ang = np.degrees(np.arctan2(xy[:, 1], xy[:, 0]))
    for lo, hi in exclude:
        inside = (ang >= lo) & (ang <= hi) if lo <= hi else (ang >= lo) | (ang <= hi)
        keep &= ~inside
    return keep


def slice_sections(xyz: np.ndarray, cl: Centreline, local: np.ndarray | None = None,
                   spacing: float | None = 1.0, chainages=None, rings: np.ndarray | None = None,
                   thickness: float = 0.1, min_points: int = 20) -> list[Section]:
    """Sections of world points ``xyz``. Exactly one of ``spacing``, ``chainages``, ``rings``;
    regular stations are at most one per ``min_points`` points (a fit needs that many)."""
    if local is None:
        local = cl.to_local(xyz)
    s = local[:, 0]
    order = np.argsort(s, kind="stable")
    s_sorted = s[order]
    out = []

    def section(st, idx, ring):
        c, _, left, up = cl.frame_at(np.array([st]))
        rel = xyz[idx].astype(np.float64) - c[0]
        xy = np.stack([rel @ left[0], rel @ up[0]], 1)
        return Section(float(st), ring, xy, c[0], left[0], up[0], thickness)

    if rings is not None:
        rings = np.asarray(rings)
        for r in np.unique(rings):
            idx = np.flatnonzero(rings == r)
            out.append(section(float(np.median(s[idx])), idx, int(r)))
            out[-1].thickness = float(np.ptp(s[idx]))
        return out
    st = np.asarray(chainages, float) if chainages is not None else \
        stations_regular(cl, spacing, s.min(), s.max(),
                         max_count=max(1, len(xyz) // max(1, min_points)))
    for v in st:
        a = np.searchsorted(s_sorted, v - thickness / 2)
        b = np.searchsorted(s_sorted, v + thickness / 2)
        out.append(section(v, order[a:b], None))
    return out


def fit_sections(sections: list[Section], fit: str = "circle", robust: str | None = None,
                 design_radius: float | None = None, mask_fn=None, min_points: int = 20,
                 poor_rmse: float = 0.02, n_arcs: int | None = None,
                 invert: bool = False) -> list[dict]:
    """One row per section (see :data:`tunnelclean_schemas.tables.SECTIONS`). A fit whose RMSE
    exceeds ``poor_rmse`` (m) keeps its numbers but is flagged ``poor_fit``: the shape is not a
    circle (or ellipse, or chain of ``n_arcs`` arcs), or clutter remains."""
    if mask_fn is not None:          # masked once here: the fits see only the kept points
        sections = [replace(sec, xy=sec.xy[mask_fn(sec)]) for sec in sections]
    from tunnelclean.progress import report

    args = (fit, robust, design_radius, None, min_points, poor_rmse, n_arcs, invert)
    n = _fit_workers(fit, len(sections))
    total = len(sections)
    if n > 1:
        import concurrent.futures as cf

        from tunnelclean.processes import spawn_pool, stopped_on_error

        # batches of consecutive stations, a few per worker, so the progress moves as they end
        size = max(1, min(8, total // (4 * n)))
        starts = range(0, total, size)
        rows = [None] * total
        # spawn, not fork: the caller may hold threads (a Prefect flow, a Dask client)
        with stopped_on_error(spawn_pool(n)) as pool:
            jobs = {pool.submit(_fit_rows, sections[a:a + size], args): a for a in starts}
            done = 0
            for job in cf.as_completed(jobs):
                part = job.result()
                rows[jobs[job]:jobs[job] + len(part)] = part
                done += len(part)
                report(done, total)
        return rows
    with one_blas_thread():
        out = []
        for sec in sections:
            out.append(_fit_row(sec, *args))
            report(len(out), total)
        return out


def _fit_rows(sections: list[Section], args: tuple) -> list[dict]:
    with one_blas_thread():
        return [_fit_row(sec, *args) for sec in sections]


def _fit_workers(fit: str, n_sections: int) -> int:
    """Processes for the fits: chains of arcs take seconds each on a rough lining, so many of
    them go to the machine's cores (``TUNNELCLEAN_FIT_WORKERS`` caps it; 1: in this process);
    circles and ellipses take milliseconds and stay here."""
    import os

    if fit != "arcs" or n_sections < 24:
        return 1
    cap = int(os.environ.get("TUNNELCLEAN_FIT_WORKERS", "4") or 1)
    return max(1, min(cap, os.cpu_count() or 1, n_sections // 12))


def choose_fit(sections: list[Section], mask_fn=None, min_points: int = 20, sample: int = 9,
               tolerance: float = 0.01) -> tuple[str, str]:
    """The fit a tunnel's sections call for, and why. A robust circle is fitted to each of a
    sample of them, and the lining's distance from its centre is taken in 3 degree sectors (the
    median of each: clutter a raw cloud still holds moves neither the robust fit nor a median):
    ``circle`` where the sectors lie within ``tolerance`` m of the circle (90th percentile),
    ``arcs`` where the shape is not a circle (horseshoe, NATM, box, an ovalised ring)."""
    usable = [xy for xy in (sec.xy if mask_fn is None else sec.xy[mask_fn(sec)]
                            for sec in sections) if len(xy) >= min_points]
    if not usable:
        return "circle", "no section has enough points to judge the shape; circle"
    pick = [usable[i] for i in np.unique(np.linspace(0, len(usable) - 1, sample).astype(int))]
    spread = []
    with one_blas_thread():
        for xy in pick:
            f = fit_circle(xy, robust="soft_l1", min_points=min_points)
            if f.status != "ok":
                continue
            d = xy - np.array([f.x_c, f.y_c])
            sector = np.floor(np.degrees(np.arctan2(d[:, 1], d[:, 0])) / 3.0).astype(int)
            rad = np.hypot(d[:, 0], d[:, 1])
            med = [np.median(rad[sector == k]) for k in np.unique(sector)
                   if (sector == k).sum() >= 3]
            if len(med) >= 10:
                spread.append(float(np.percentile(np.abs(np.asarray(med) - f.r), 90)))
    if not spread:
        return "arcs", f"no robust circle fits the {len(pick)} sampled sections; arcs"
    off = float(np.median(spread))
    said = (f"the lining lies within {1000 * off:.1f} mm of a circle (90 % of 3-degree sectors, "
            f"median of {len(spread)} sampled sections; limit {1000 * tolerance:.0f} mm)")
    return ("circle", f"{said}; circle") if off <= tolerance else ("arcs", f"{said}; arcs")


#: A section "opens" where its outline leaves this many degrees empty (5-degree bins with under
#: 2 points; a lining-only cloud is open at its invert, where the pavement or track bed was,
#: and a scan may miss its crown); a section is judged only with this many points per bin on
#: average (a sparse closed ring shows random gaps); and a cloud is judged by its openings when
#: at least this share of its judged sections (and 3 or more) open ...
OPENING_MIN_DEG, OPENING_POINTS_PER_BIN, OPENING_SHARE = 60.0, 8, 0.5
#: ... sideways: within this many degrees of across (0 or 180), not of down or up.
OPENING_SIDEWAYS_DEG = 30.0
_OPENING_BIN_DEG = 5.0


def opening(xy: np.ndarray, bin_deg: float = _OPENING_BIN_DEG) -> tuple[float, float]:
    """The widest empty arc of a section's outline, seen from the middle of its extent: its
    width and the direction of its middle (degrees; -90 = down). Width 0 where none; NaN (not
    judged) where the section holds under OPENING_POINTS_PER_BIN points per bin."""
    nb = int(round(360 / bin_deg))
    if len(xy) < OPENING_POINTS_PER_BIN * nb:
        return float("nan"), float("nan")
    mid = 0.5 * (np.percentile(xy, 1, axis=0) + np.percentile(xy, 99, axis=0))
    ang = np.degrees(np.arctan2(xy[:, 1] - mid[1], xy[:, 0] - mid[0]))
    empty = np.bincount(((ang + 180.0) // bin_deg).astype(int) % nb, minlength=nb) < 2
    if not empty.any():
        return 0.0, float("nan")
    start = int(np.argmin(empty))            # a filled bin: runs do not wrap past it
    run, best, end = 0, 0, 0
    for i in range(start, start + nb):
        run = run + 1 if empty[i % nb] else 0
        if run > best:
            best, end = run, i
    centre = (end - (best - 1) / 2.0 + 0.5) * bin_deg - 180.0
    return best * bin_deg, float((centre + 180.0) % 360.0 - 180.0)


def opening_note(sections: list[Section], up: str = "z") -> str | None:
    """A warning when most sections open sideways: a lining-only cloud opens at its invert and
    a scan may miss its crown, so a wide opening that faces across says the cloud's up is not
    the tunnel's (a y-up scan read as z-up along a level axis, which the axis's climb does not
    show), and every angle, crown and span would be measured on a section lying on its side.
    None otherwise, and where too few sections are dense enough to tell."""
    found = [opening(sec.xy) for sec in sections]
    judged = [(w, d) for w, d in found if np.isfinite(w)]
    dirs = np.array([d for w, d in judged if w >= OPENING_MIN_DEG])
    across = np.minimum(np.abs(dirs), 180.0 - np.abs(dirs))      # 0: faces across
    side = dirs[across <= OPENING_SIDEWAYS_DEG]
    if len(judged) < 3 or len(side) < OPENING_SHARE * len(judged):
        return None
    face = "left" if np.mean(np.abs(side) < 90.0) >= 0.5 else "right"    # +x is left
    return (f"{len(side)} of {len(judged)} sections open sideways, to the {face} (a lining-only "
            f"cloud opens at its invert, below): if the cloud's up is not {up}, give it with "
            "--up (the sections' angles, crown and span follow the up)")


def _fit_row(sec, fit, robust, design_radius, mask_fn, min_points, poor_rmse, n_arcs, invert):
    """One sections row: the fit of one section's (masked) points and its frame."""
    xy = sec.xy if mask_fn is None else sec.xy[mask_fn(sec)]
    if fit == "arcs":
        f = fit_arcs(xy, n_arcs=n_arcs, invert=invert, robust=robust, min_points=min_points)
    elif fit == "circle":
        f = fit_circle(xy, robust=robust, min_points=min_points)
    else:
        f = fit_ellipse(xy, robust=robust, min_points=min_points)
    row = f.to_row()
    # span and crown measured where they are, whatever the global fit (see geometry.extremes)
    row.update(measure_span_crown(xy, at=sec.at).to_row())
    if row["status"] == "ok" and row["rmse"] > poor_rmse:
        row["status"] = "poor_fit"
    if fit in ("circle", "arcs"):
        row.update(a=np.nan, b=np.nan, se_a=np.nan, se_b=np.nan, angle_deg=np.nan,
                   se_angle_deg=np.nan, ovalisation=np.nan)
    centre = sec.origin + row["x_c"] * sec.left + row["y_c"] * sec.up
    row.update(station=sec.station, ring=sec.ring, cx=centre[0], cy=centre[1], cz=centre[2],
               frame_ox=sec.origin[0], frame_oy=sec.origin[1], frame_oz=sec.origin[2],
               frame_lx=sec.left[0], frame_ly=sec.left[1], frame_lz=sec.left[2],
               frame_ux=sec.up[0], frame_uy=sec.up[1], frame_uz=sec.up[2],
               thickness=sec.thickness)
    if design_radius is not None and fit != "arcs":   # arcs: see the deviation table
        row.update(design_radius=design_radius, dr_design=row["r"] - design_radius,
                   se_dr_design=row["se_r"])
    else:
        row.update(design_radius=np.nan, dr_design=np.nan, se_dr_design=np.nan)
    return row
