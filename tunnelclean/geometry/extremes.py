"""Span and crown of a cross-section, measured where they are.

The crown is the roof's height at its apex (up coordinate, m): its highest point where the roof
arches, its middle where it is flat or sags. The span is the greatest width across (m), from the
+x wall's outermost point to the -x wall's; where a wall is straight (a box) the outermost part is
a plateau, and the wall is measured at the plateau's middle. Each extreme comes from a robust
local polynomial fit to the lining points near it (the crown: height against across-position,
quadratic, in a window about the apex; each wall: across-position against height, cubic, in a
window about its outermost level), evaluated at the fitted extreme. A local fit follows any smooth
shape near its extreme, so a deformation that a global model (a circle, a chain of arcs) cannot
represent does not bias it; its standard error comes from the fit's covariance scaled by the
residual scatter.

Values are NaN (never extrapolated) where the points do not reach the extreme: an open crown, a
wall cut off by an excluded window, or too few points in the window.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SpanCrown", "measure_span_crown", "local_extreme"]

#: Fewest points a local fit takes, and the huber constant of its reweighting (in robust sigma).
_MIN_POINTS = 12
_HUBER = 1.345
WALL_DEGREE = 3
#: A fitted curve that rises less than this across its window (m) is straight there.
_STRAIGHT = 0.002


@dataclass
class SpanCrown:
    span: float = float("nan")
    se_span: float = float("nan")
    crown: float = float("nan")
    se_crown: float = float("nan")
    #: across-position of the crown and heights of the two walls' extremes (m, section frame)
    crown_x: float = float("nan")
    span_y_left: float = float("nan")
    span_y_right: float = float("nan")

    def to_row(self) -> dict:
        return {"span": self.span, "se_span": self.se_span, "crown": self.crown,
                "se_crown": self.se_crown}


def _polyfit(u: np.ndarray, v: np.ndarray, degree: int, iterations: int = 6):
    """Huber-reweighted least squares v = sum c_k u^k (k <= degree): coefficients and their
    covariance (residual variance times the inverse normal matrix); None when singular."""
    A = np.vander(u, degree + 1, increasing=True)
    w = np.ones_like(u)
    for _ in range(iterations):
        sw = np.sqrt(w)
        coef, *_ = np.linalg.lstsq(A * sw[:, None], v * sw, rcond=None)
        r = v - A @ coef
        scale = 1.4826 * np.median(np.abs(r - np.median(r)))
        if not np.isfinite(scale) or scale <= 0:
            break
        t = np.abs(r) / (_HUBER * scale)
        w = np.where(t <= 1.0, 1.0, 1.0 / np.maximum(t, 1e-12))
    r = v - A @ coef
    try:
        inv = np.linalg.inv((A * w[:, None]).T @ A)
    except np.linalg.LinAlgError:
        return None
    s2 = float(np.sum(w * r * r) / max(len(u) - degree - 1, 1))
    return coef, s2 * inv


def local_extreme(u: np.ndarray, v: np.ndarray, centre: float, half_width: float,
                  degree: int = 2, near: float | None = None, moves: int = 3):
    """The largest value of a smooth curve v(u) near ``centre`` from the points within
    ``half_width`` (and, with ``near``, within ``near`` of the window's top value: the curve
    itself, not another part of the section that enters the window): a robust polynomial fit,
    its window moved (at most ``moves`` times) onto its maximum, evaluated there. Where the
    fitted curve is flat, straight or sagging across the window (a box's wall or roof), the
    value at the window centre; where it keeps rising to the end of the points (the extreme
    lies where nothing was measured), None. Returns (value, se, position) or None.

    The standard error follows from the coefficients' covariance: at an interior maximum the
    value's gradient is (1, u*, u*^2, ...) (the maximum does not move to first order)."""
    for attempt in range(moves + 1):
        sel = np.abs(u - centre) <= half_width
        if near is not None and sel.any():
            sel &= v >= np.percentile(v[sel], 95) - near
        if sel.sum() < _MIN_POINTS:
            return None
        uu = u[sel] - centre
        # the window needs points on both sides of its centre, or the extreme is extrapolated
        if uu.min() > -0.25 * half_width or uu.max() < 0.25 * half_width:
            if attempt == 0:
                centre = float(np.median(u[sel]))
                continue
            return None
        fit = _polyfit(uu, v[sel], degree)
        if fit is None:
            return None
        coef, cov = fit
        grid = np.linspace(uu.min(), uu.max(), 401)
        vals = np.polynomial.polynomial.polyval(grid, coef)
        k, k_min = int(np.argmax(vals)), int(np.argmin(vals))
        last = len(grid) - 1
        if 0 < k < last:
            at = float(grid[k])
            if abs(at) > 0.1 * half_width and attempt < moves:
                centre += at                   # move the window onto the extreme
                continue
        else:
            # a maximum at an end: beyond the window where the curve rises all the way across
            rise = vals[k] - vals[k_min]
            ends = np.stack([grid[[k, k_min]] ** j for j in range(degree + 1)], 1)
            diff = ends[0] - ends[1]
            se_rise = float(np.sqrt(max(diff @ cov @ diff, 0.0)))
            if k_min in (0, last) and k_min != k and rise > max(_STRAIGHT, 5 * se_rise):
                if attempt < moves:
                    centre += float(grid[k])
                    continue
                return None
            at = 0.0
        g = at ** np.arange(degree + 1)
        value = float(np.polynomial.polynomial.polyval(at, coef))
        return value, float(np.sqrt(max(g @ cov @ g, 0.0))), centre + at
    return None


def _outermost_level(y: np.ndarray, x: np.ndarray, bin_m: float,
                     plateau: float = 0.003) -> float | None:
    """Height of the wall's outermost part: the bins (``bin_m`` tall) whose outermost (95th
    percentile) across-position is within ``plateau`` m of the largest, the contiguous run of them
    about the largest, and its middle (a straight wall's middle, far from its corners)."""
    if len(y) < _MIN_POINTS:
        return None
    b = np.floor((y - y.min()) / bin_m).astype(np.int64)
    order = np.argsort(b, kind="stable")
    b, xs, ys = b[order], x[order], y[order]
    starts = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])
    ends = np.r_[starts[1:], len(b)]
    full = [(s, e) for s, e in zip(starts, ends) if e - s >= 3]
    if not full:
        return None
    q = np.array([np.percentile(xs[s:e], 95) for s, e in full])
    ids = np.array([b[s] for s, _ in full])
    best = int(np.argmax(q))
    lo = hi = best
    while lo > 0 and ids[lo - 1] == ids[lo] - 1 and q[lo - 1] >= q[best] - plateau:
        lo -= 1
    while hi < len(q) - 1 and ids[hi + 1] == ids[hi] + 1 and q[hi + 1] >= q[best] - plateau:
        hi += 1
    return float(0.5 * (np.median(ys[full[lo][0]:full[lo][1]]) +
                        np.median(ys[full[hi][0]:full[hi][1]])))


def measure_span_crown(xy: np.ndarray, window: float | None = None) -> SpanCrown:
    """Span and crown of the lining points ``xy`` (m, 2) of one section (x across, y up).

    ``window``: half-width (m) of the local fits; default 8 % of the section's width, within
    0.25-0.75 m (long enough to average the noise, short enough that a quadratic follows the
    lining)."""
    out = SpanCrown()
    xy = np.asarray(xy, dtype=np.float64)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if len(xy) < 3 * _MIN_POINTS:
        return out
    x, y = xy[:, 0], xy[:, 1]
    x_lo, x_hi = np.percentile(x, [1, 99])
    y_lo, y_hi = np.percentile(y, [1, 99])
    width, height = x_hi - x_lo, y_hi - y_lo
    if width <= 0 or height <= 0:
        return out
    w = window if window is not None else float(np.clip(0.08 * width, 0.25, 0.75))
    mid_x, mid_y = 0.5 * (x_lo + x_hi), 0.5 * (y_lo + y_hi)
    # crown: the roof above mid-height, about the across-position of its highest points
    roof = y > mid_y
    if roof.sum() >= _MIN_POINTS:
        found = local_extreme(x[roof], y[roof], mid_x, w, near=0.5 * w)
        if found is not None:
            out.crown, out.se_crown, out.crown_x = found
    # span: each wall (the outer half on its side) about its widest level
    ends = []
    for sign in (1.0, -1.0):
        side = sign * (x - mid_x) > 0.5 * 0.5 * width
        level = _outermost_level(y[side], sign * x[side], bin_m=max(0.02, w / 10))
        found = None if level is None else \
            local_extreme(y[side], sign * x[side], level, w, degree=WALL_DEGREE, near=0.5 * w)
        ends.append(found)
    if ends[0] is not None and ends[1] is not None:
        (r, se_r, yr), (l_neg, se_l, yl) = ends
        out.span, out.se_span = r + l_neg, float(np.hypot(se_r, se_l))
        out.span_y_right, out.span_y_left = yr, yl
    return out
