"""Design profiles as curves, and how far measured sections lie from them.

A design (:class:`tunnelclean_schemas.design.DesignProfile`) becomes a dense polyline in the
section frame with a pole (its ``centre``). Deviation is radial about the pole: for each section
and each degree of angle, the median over the points in that degree of (point's distance from the
pole - the design's distance along the same ray), + outward, with the points behind it and the
standard error of that median. Without a design the reference is the run's median section:
per degree, the median over stations of each station's median radius. A clearance envelope
(a closed chain) counts the lining points inside it and the least clearance per section.
"""
from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd

from tunnelclean.errors import ConfigError

__all__ = ["DesignCurve", "design_curve", "deviations", "clearance", "align_design",
           "ANGLES_DEG", "MIN_BIN_POINTS", "polygon_inside", "MAX_VERTICES"]

log = logging.getLogger(__name__)

#: Deviation angles (degrees about the pole, counter-clockwise from the +x axis), one per bin
#: of width 1 degree centred on each.
ANGLES_DEG = np.arange(-180, 180)
#: A degree with fewer points than this has no deviation value.
MIN_BIN_POINTS = 3
_STEP = 0.002     # m between polyline vertices
#: Most polyline vertices of one design curve (2,000 m of curve at 2 mm): the schema's bounds
#: (tunnelclean_schemas.design) keep a design far below; a design built around them is refused
#: here instead of allocating billions of vertices.
MAX_VERTICES = 1_000_000


def _vertices(n: float, name: str) -> int:
    """A vertex count within MAX_VERTICES (ConfigError naming the design otherwise)."""
    if not n <= MAX_VERTICES:           # also NaN
        raise ConfigError(f"design profile {name!r}: its curve would need {n:,.0f} vertices "
                          f"at {1000 * _STEP:g} mm (at most {MAX_VERTICES:,}); check the radii, "
                          "angles and line ends")
    return int(n)


@dataclass
class DesignCurve:
    """A design profile as a polyline ``xy`` (m, 2) with its pole (2,)."""

    name: str
    xy: np.ndarray
    pole: np.ndarray
    circle: float | None = None
    envelope: np.ndarray | None = None    # closed polyline of the clearance envelope
    align: bool = False                   # shift onto the run's points (align_design)
    shift: tuple[float, float] = (0.0, 0.0)   # the shift applied (m)

    def __post_init__(self):
        d = self.xy - self.pole
        th = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        if th[-1] < th[0]:
            self.xy, th = self.xy[::-1], th[::-1]
        steps = np.diff(th)
        if (steps < -1e-9).any():
            raise ConfigError(f"design profile {self.name!r}: a ray from its centre "
                              f"{tuple(self.pole)} crosses it twice; move 'centre' inside the "
                              "profile")
        self._theta, self._rho = th, np.hypot(d[:, 0], d[:, 1])

    def radius_at(self, ang: np.ndarray) -> np.ndarray:
        """Distance from the pole to the design along rays at angles ``ang`` (rad); NaN where
        the design has no element (an open chain's gap)."""
        ang = np.asarray(ang, float)
        t0, t1 = self._theta[0], self._theta[-1]
        a = t0 + np.mod(ang - t0, 2 * np.pi)
        full = t1 - t0 >= 2 * np.pi - 1e-6
        r = np.interp(a, self._theta, self._rho)
        return r if full else np.where(a <= t1, r, np.nan)

    @property
    def span(self) -> float:
        return float(np.ptp(self.xy[:, 0]))

    @property
    def crown(self) -> float:
        return float(self.xy[:, 1].max())


def _chain(elements, tol: float, what: str, name: str) -> np.ndarray:
    def count(el) -> float:
        if el.arc is not None:
            return abs(np.radians(el.arc.end_deg - el.arc.start_deg)) * el.arc.radius / _STEP
        return float(np.hypot(el.line.x1 - el.line.x0, el.line.y1 - el.line.y0)) / _STEP

    _vertices(sum(count(el) + 2 for el in elements), name)
    parts = []
    for i, el in enumerate(elements):
        if el.arc is not None:
            a = el.arc
            t0, t1 = np.radians(a.start_deg), np.radians(a.end_deg)
            n = max(2, int(np.ceil(count(el))) + 1)
            t = np.linspace(t0, t1, n)
            seg = np.stack([a.cx + a.radius * np.cos(t), a.cy + a.radius * np.sin(t)], 1)
        else:
            ln = el.line
            n = max(2, int(np.ceil(count(el))) + 1)
            t = np.linspace(0.0, 1.0, n)[:, None]
            seg = np.array([ln.x0, ln.y0]) + t * np.array([ln.x1 - ln.x0, ln.y1 - ln.y0])
        if parts:
            gap = float(np.hypot(*(seg[0] - parts[-1][-1])))
            if gap > tol:
                raise ConfigError(
                    f"design profile {name!r}: {what} element {i + 1} starts {1000 * gap:.1f} mm "
                    f"from where element {i} ends (at most {1000 * tol:.1f} mm, "
                    "'join_tolerance'); list the elements in order, each starting at the "
                    "previous one's end")
            seg = seg[1:]
        parts.append(seg)
    return np.concatenate(parts)


def design_curve(d) -> DesignCurve:
    """The polyline of a :class:`tunnelclean_schemas.design.DesignProfile`."""
    pole = np.asarray(d.centre, float)
    if not np.isfinite(pole).all():
        raise ConfigError(f"design profile {d.name!r}: its centre {tuple(d.centre)} is not a "
                          "point (give two finite numbers)")
    if d.circle is not None:
        t = np.linspace(-np.pi, np.pi, max(64, _vertices(2 * np.pi * d.circle / _STEP,
                                                         d.name)) + 1)
        xy = pole + d.circle * np.stack([np.cos(t), np.sin(t)], 1)
    else:
        xy = _chain(d.profile, d.join_tolerance, "profile", d.name)
    env = None
    if d.envelope:
        env = _chain(d.envelope, d.join_tolerance, "envelope", d.name)
        if np.hypot(*(env[0] - env[-1])) > d.join_tolerance:
            env = np.vstack([env, env[:1]])     # close it
    return DesignCurve(name=d.name, xy=xy, pole=pole, circle=d.circle, envelope=env,
                       align=d.align)


def align_design(design: DesignCurve, sections, mask_fn=None, iterations: int = 6,
                 max_points: int = 200_000) -> DesignCurve:
    """The design shifted (x, y) to fit the sections' points best: Gauss-Newton on the normal
    distances to the design, points beyond 3 robust sigma left out."""
    from scipy.spatial import cKDTree

    pts = []
    per = max(1, max_points // max(1, len(sections)))
    for sec in sections:
        xy = sec.xy if mask_fn is None else sec.xy[mask_fn(sec)]
        pts.append(xy[:: max(1, len(xy) // per)])
    pts = np.concatenate(pts) if pts else np.zeros((0, 2))
    if len(pts) < 10:
        return design
    tan = np.gradient(design.xy, axis=0)
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
    nrm = np.stack([tan[:, 1], -tan[:, 0]], 1)
    tree = cKDTree(design.xy)
    t = np.zeros(2)
    for _ in range(iterations):
        _, i = tree.query(pts - t)
        r = np.einsum("ij,ij->i", pts - t - design.xy[i], nrm[i])
        med = np.median(r)
        keep = np.abs(r - med) < 3 * 1.4826 * max(np.median(np.abs(r - med)), 1e-4)
        step = np.linalg.lstsq(nrm[i][keep], r[keep], rcond=None)[0]
        t = t + step
        if np.hypot(*step) < 1e-5:
            break
    log.info("design %r shifted by (%.4f, %.4f) m onto the points", design.name, *t)
    return DesignCurve(name=design.name, xy=design.xy + t, pole=design.pole + t,
                       circle=design.circle,
                       envelope=None if design.envelope is None else design.envelope + t,
                       align=True, shift=(float(t[0]), float(t[1])))


def _polar(xy, pole):
    d = xy - pole
    ang = np.arctan2(d[:, 1], d[:, 0])
    b = (np.floor(np.degrees(ang) + 0.5).astype(int) + 180) % 360   # bin index of ANGLES_DEG
    return ang, np.hypot(d[:, 0], d[:, 1]), b


def _bin_medians(b, v, nbins=360):
    """Per bin: median, count and standard error of the median; NaN where a bin holds fewer
    than MIN_BIN_POINTS. The SE is the larger of the normal one (1.2533 * 1.4826 MAD / sqrt n)
    and the distribution-free one (the order statistics n/2 -+ 0.98 sqrt n, the median's 95 %
    interval, over 2 x 1.96): a bin that straddles two surfaces (a step of a rough lining, a
    cable on it) has a median that jumps between them, and a small MAD where most of its
    points lie on one."""
    med, se = np.full(nbins, np.nan), np.full(nbins, np.nan)
    cnt = np.bincount(b, minlength=nbins)
    if len(v) == 0:
        return med, cnt, se
    g = pd.Series(v).groupby(b)
    m = g.median()
    mad = (pd.Series(v) - m.reindex(b).to_numpy()).abs().groupby(b).median()
    idx = m.index.to_numpy()
    keep = cnt[idx] >= MIN_BIN_POINTS
    med[idx[keep]] = m.to_numpy()[keep]
    se[idx[keep]] = 1.2533 * 1.4826 * mad.to_numpy()[keep] / np.sqrt(cnt[idx[keep]])
    se = np.fmax(se, _order_se(b, v, cnt))
    return med, cnt, se


def _order_se(b, v, cnt, z=1.96):
    """Per bin: the distribution-free standard error of the median, from the order statistics
    that bound its ``z`` interval (ranks n/2 -+ z sqrt(n) / 2); NaN under MIN_BIN_POINTS."""
    order = np.lexsort((v, b))
    vs = np.asarray(v, dtype=np.float64)[order]
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    ok = cnt >= MIN_BIN_POINTS
    half = z * np.sqrt(cnt[ok]) / 2.0
    lo = np.maximum(np.floor(cnt[ok] / 2.0 - half).astype(int), 0)
    hi = np.minimum(np.ceil(cnt[ok] / 2.0 + half).astype(int) - 1, cnt[ok] - 1)
    se = np.full(len(cnt), np.nan)
    se[ok] = (vs[start[ok] + hi] - vs[start[ok] + lo]) / (2.0 * z)
    return se


def _periodic(ref_bins: np.ndarray):
    """Reference radius at any angle from per-degree values: linear between neighbouring valid
    degrees, the degree's own value next to a gap."""
    centres = np.radians(ANGLES_DEG.astype(float))

    def fn(ang):
        x = (np.degrees(ang) + 180.0) % 360.0          # 0 .. 360, bin k centred at k
        k0 = np.floor(x).astype(int) % 360
        k1 = (k0 + 1) % 360
        w = x - np.floor(x)
        r0, r1 = ref_bins[k0], ref_bins[k1]
        lin = (1 - w) * r0 + w * r1
        own = ref_bins[np.rint(x).astype(int) % 360]
        return np.where(np.isfinite(lin), lin, own)

    fn.centres = centres
    return fn


def deviations(sections, design: DesignCurve | None = None, source: str = "raw",
               mask_fn=None) -> tuple[pd.DataFrame, str]:
    """One row per (section, degree) with points: radius about the pole, the reference radius,
    deviation (+ outward), its standard error and the point count; and the reference's name."""
    pole = design.pole if design is not None else np.zeros(2)
    polars = []
    for sec in sections:
        xy = sec.xy if mask_fn is None else sec.xy[mask_fn(sec)]
        polars.append(_polar(xy, pole))
    centres = np.radians(ANGLES_DEG.astype(float))
    if design is not None:
        ref_fn, ref_bins, ref_name = design.radius_at, design.radius_at(centres), design.name
    else:
        per = np.array([_bin_medians(b, rho)[0] for _, rho, b in polars]) if polars \
            else np.full((0, 360), np.nan)
        with warnings.catch_warnings():      # a degree no station reaches: All-NaN slice
            warnings.simplefilter("ignore", RuntimeWarning)
            ref_bins = np.nanmedian(per, axis=0) if len(per) else np.full(360, np.nan)
        ref_fn, ref_name = _periodic(ref_bins), "median section"
    frames = []
    for sec, (ang, rho, b) in zip(sections, polars):
        if len(rho) == 0:
            continue
        dev, cnt, se = _bin_medians(b, rho - ref_fn(ang))
        ok = np.isfinite(dev)
        if not ok.any():
            continue
        frames.append(pd.DataFrame({
            "station": sec.station, "ring": sec.ring, "source": source,
            "angle_deg": ANGLES_DEG[ok].astype(float), "radius": ref_bins[ok] + dev[ok],
            "reference": ref_bins[ok], "deviation": dev[ok], "se_deviation": se[ok],
            "n_points": cnt[ok], "pole_x": pole[0], "pole_y": pole[1]}))
    df = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        columns=["station", "ring", "source", "angle_deg", "radius", "reference", "deviation",
                 "se_deviation", "n_points", "pole_x", "pole_y"])
    df["reference_name"] = ref_name
    return df, ref_name


def polygon_inside(poly: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Whether points lie inside a closed polygon."""
    from matplotlib.path import Path as MplPath

    return MplPath(poly, closed=True).contains_points(xy) if len(xy) else np.zeros(0, bool)


def clearance(sections, design: DesignCurve, source: str = "raw", mask_fn=None) -> pd.DataFrame:
    """Per section: the points inside the clearance envelope and the least clearance (m, the
    distance from the envelope to the nearest point; negative when a point is inside)."""
    from scipy.spatial import cKDTree

    env = design.envelope
    tree = cKDTree(env)
    rows = []
    for sec in sections:
        xy = sec.xy if mask_fn is None else sec.xy[mask_fn(sec)]
        if len(xy) == 0:
            rows.append({"station": sec.station, "ring": sec.ring, "source": source,
                         "n_points": 0, "n_inside": 0, "min_clearance": np.nan,
                         "angle_min_deg": np.nan})
            continue
        inside = polygon_inside(env, xy)
        dist = tree.query(xy)[0]
        signed = np.where(inside, -dist, dist)
        i = int(np.argmin(signed))
        d = xy[i] - design.pole
        rows.append({"station": sec.station, "ring": sec.ring, "source": source,
                     "n_points": int(len(xy)), "n_inside": int(inside.sum()),
                     "min_clearance": float(signed[i]),
                     "angle_min_deg": float(np.degrees(np.arctan2(d[1], d[0])))})
    return pd.DataFrame(rows)
