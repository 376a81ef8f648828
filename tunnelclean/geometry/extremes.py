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

Between epochs: where a wall is nearly straight its outermost level is ill-defined, and two
epochs measured at their own extremes may take the span metres apart (the change would be the
levels', not the tunnel's). Given the reference epoch's positions (``at``), a later epoch whose own
extreme lies more than ``MEASURE_TOLERANCE`` (0.25 m) from the reference's is measured at the
reference's position instead (the same local fit, evaluated there), as a convergence target
would be; any two epochs so measured lie within ``POSITION_TOLERANCE`` (0.5 m) of each other,
the distance beyond which ``compare`` does not difference them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SpanCrown", "measure_span_crown", "local_extreme", "local_value",
           "POSITION_TOLERANCE", "MEASURE_TOLERANCE", "POSITIONS", "SE_BOOTSTRAP"]

#: Fewest points a local fit takes, and the huber constant of its reweighting (in robust sigma).
_MIN_POINTS = 12
_HUBER = 1.345
WALL_DEGREE = 3
#: A fitted curve that rises less than this across its window (m) is straight there.
_STRAIGHT = 0.002
#: Two epochs' values measured at positions further apart than this (m) are not compared
#: (``section_tables.compare_epochs``): they would be different chords.
POSITION_TOLERANCE = 0.5
#: A later epoch's own extreme further than this (m) from the reference epoch's position is
#: measured at the reference's (``measure_span_crown(at=...)``). Half the above: any two later
#: epochs measured against one reference then lie within POSITION_TOLERANCE of each other.
MEASURE_TOLERANCE = 0.5 * POSITION_TOLERANCE
#: Resamplings (with replacement) of a section's points whose spread bounds the standard errors
#: of span and crown from below (a robust spread: the interquartile range / 1.349). A local
#: fit's own SE assumes independent residuals; on a rough lining (steps, bumps a few cm wide)
#: they are not, and which bump is the extreme changes with the points a scan happens to hold:
#: on a box lining rough by 2 cm the fits' SEs were 4.6x (crown) and 3.6x (span) below the
#: scatter of repeated scans, the larger of both 0.95x and 0.81x (tests/test_epoch_frame.py).
SE_BOOTSTRAP = 12
#: The sections table's columns of where span and crown were measured (``SpanCrown.to_row``),
#: in the order of ``measure_span_crown(at=...)``.
POSITIONS = ("crown_x", "span_y_left", "span_y_right")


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

    #: True where a value was measured at the given reference's position (``at``): this
    #: section's own extreme lay more than MEASURE_TOLERANCE from it, or could not be found
    at_reference: bool = False

    def to_row(self) -> dict:
        return {"span": self.span, "se_span": self.se_span, "crown": self.crown,
                "se_crown": self.se_crown, "crown_x": self.crown_x,
                "span_y_left": self.span_y_left, "span_y_right": self.span_y_right,
                "extremes_at_reference": self.at_reference}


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


def _window(u, v, centre, half_width, near):
    """The points of a local fit: within ``half_width`` of ``centre`` (and, with ``near``,
    within ``near`` of the window's top value), or None where fewer than the fit takes; and
    whether they reach both sides of the centre (else its value would be extrapolated)."""
    sel = np.abs(u - centre) <= half_width
    if near is not None and sel.any():
        sel &= v >= np.percentile(v[sel], 95) - near
    if sel.sum() < _MIN_POINTS:
        return None, False
    uu = u[sel] - centre
    return sel, bool(uu.min() <= -0.25 * half_width and uu.max() >= 0.25 * half_width)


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
        sel, two_sided = _window(u, v, centre, half_width, near)
        if sel is None:
            return None
        uu = u[sel] - centre
        if not two_sided:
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


def local_value(u: np.ndarray, v: np.ndarray, at: float, half_width: float,
                degree: int = 2, near: float | None = None):
    """The smooth curve v(u) at ``u = at``, from the points within ``half_width`` (and, with
    ``near``, within ``near`` of the window's top value, as in :func:`local_extreme`): a robust
    polynomial fit evaluated at the window's centre. None where the points do not reach both
    sides of ``at`` (never extrapolated) or are too few. Returns (value, se)."""
    sel, two_sided = _window(u, v, at, half_width, near)
    if sel is None or not two_sided:
        return None
    fit = _polyfit(u[sel] - at, v[sel], degree)
    if fit is None:
        return None
    coef, cov = fit
    return float(coef[0]), float(np.sqrt(max(cov[0, 0], 0.0)))


def _outermost_level(y: np.ndarray, x: np.ndarray, bin_m: float,
                     plateau: float = 0.003) -> float | None:
    """Height of the wall's outermost part: the bins (``bin_m`` tall) whose outermost (95th
    percentile) across-position is within ``plateau`` m of the largest, the contiguous run of them
    about the largest, and its middle (a straight wall's middle, far from its corners)."""
    if len(y) < _MIN_POINTS:
        return None
    b = np.floor((y - y.min()) / bin_m).astype(np.int64)
    order = np.lexsort((x, b))              # by bin, and across-position within each bin
    b, xs, ys = b[order], x[order], y[order]
    starts = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])
    ends = np.r_[starts[1:], len(b)]
    full = [(s, e) for s, e in zip(starts, ends) if e - s >= 3]
    if not full:
        return None
    # each bin's 95th percentile of x (numpy's linear rule) from the sorted values at once
    st, en = np.array(full).T
    pos = st + 0.95 * (en - st - 1)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, en - 1)
    q = xs[lo] + (pos - lo) * (xs[hi] - xs[lo])
    ids = np.array([b[s] for s, _ in full])
    best = int(np.argmax(q))
    lo = hi = best
    while lo > 0 and ids[lo - 1] == ids[lo] - 1 and q[lo - 1] >= q[best] - plateau:
        lo -= 1
    while hi < len(q) - 1 and ids[hi + 1] == ids[hi] + 1 and q[hi + 1] >= q[best] - plateau:
        hi += 1
    return float(0.5 * (np.median(ys[full[lo][0]:full[lo][1]]) +
                        np.median(ys[full[hi][0]:full[hi][1]])))


def measure_span_crown(xy: np.ndarray, window: float | None = None,
                       at: tuple[float, float, float] | None = None,
                       bootstrap: int | None = None) -> SpanCrown:
    """Span and crown of one section's lining points, with standard errors that hold on a
    rough lining: the larger of each local fit's own SE and the spread of the same measurement
    over ``bootstrap`` resamplings of the points (default :data:`SE_BOOTSTRAP`; 0: the fits'
    SEs alone). See :func:`_measure` for the measurement."""
    out = _measure(xy, window, at)
    k = SE_BOOTSTRAP if bootstrap is None else bootstrap
    xy = np.asarray(xy, dtype=np.float64)
    if k < 4 or not (np.isfinite(out.span) or np.isfinite(out.crown)):
        return out
    rng = np.random.default_rng([len(xy), 2026])       # the same points, the same SEs
    reps = np.array([(m.span, m.crown) for m in
                     (_measure(xy[rng.integers(0, len(xy), len(xy))], window, at)
                      for _ in range(k))])
    for j, (value, se) in enumerate((("span", "se_span"), ("crown", "se_crown"))):
        got = reps[:, j][np.isfinite(reps[:, j])]
        if np.isfinite(getattr(out, value)) and len(got) >= k // 2:
            q75, q25 = np.percentile(got, [75, 25])
            setattr(out, se, float(np.fmax(getattr(out, se), (q75 - q25) / 1.349)))
    return out


def _measure(xy: np.ndarray, window: float | None = None,
             at: tuple[float, float, float] | None = None) -> SpanCrown:
    """Span and crown of the lining points ``xy`` (m, 2) of one section (x across, y up).

    ``window``: half-width (m) of the local fits; default 8 % of the section's width, within
    0.25-0.75 m (long enough to average the noise, short enough that a quadratic follows the
    lining). ``at``: a reference epoch's positions (the crown's across-position, the left (-x)
    and right (+x) walls' heights, m, section frame; NaN: none): each value is still measured at
    this section's own extreme where that lies within MEASURE_TOLERANCE of the reference's
    (at an extreme the value is insensitive to the exact position: on ringo, own extremes
    scatter several times less between epochs than fixed positions, see
    benchmarks/bench_epochs_real.py), and at the reference's
    position where it lies further (the other end of a nearly straight wall) or is not found."""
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
    given = [float(v) if at is not None and np.isfinite(v) else None
             for v in (at if at is not None else (np.nan,) * 3)]

    def settle(own, ref, at_ref):
        """This section's own extreme, unless the reference's position is given and the own one
        lies more than MEASURE_TOLERANCE from it or cannot be found: then at the reference's."""
        if ref is None or (own is not None and abs(own[2] - ref) <= MEASURE_TOLERANCE):
            return own
        found = at_ref(ref)
        if found is None:
            return None
        out.at_reference = True
        return (*found, ref)

    # crown: the roof above mid-height, about the across-position of its highest points
    roof = y > mid_y
    if roof.sum() >= _MIN_POINTS:
        found = settle(local_extreme(x[roof], y[roof], mid_x, w, near=0.5 * w), given[0],
                       lambda c: local_value(x[roof], y[roof], c, w, near=0.5 * w))
        if found is not None:
            out.crown, out.se_crown, out.crown_x = found
    # span: each wall (the outer half on its side) about its widest level
    ends = []
    for sign, ref in ((1.0, given[2]), (-1.0, given[1])):
        side = sign * (x - mid_x) > 0.5 * 0.5 * width
        u, v = y[side], sign * x[side]
        level = _outermost_level(u, v, bin_m=max(0.02, w / 10))
        own = None if level is None else \
            local_extreme(u, v, level, w, degree=WALL_DEGREE, near=0.5 * w)
        ends.append(settle(own, ref, lambda lv, u=u, v=v: local_value(
            u, v, lv, w, degree=WALL_DEGREE, near=0.5 * w)))
    # each wall's height where it was found (a later epoch keeps it, also where the other wall
    # was cut off), the span where both were
    if ends[0] is not None:
        out.span_y_right = ends[0][2]
    if ends[1] is not None:
        out.span_y_left = ends[1][2]
    if ends[0] is not None and ends[1] is not None:
        (r, se_r, _), (l_neg, se_l, _) = ends
        out.span, out.se_span = r + l_neg, float(np.hypot(se_r, se_l))
    return out
