"""Tangent-continuous multi-arc fits of cross-sections (horseshoe, NATM multi-centre, box...).

A profile is a chain of elements of constant curvature (circular arcs; a straight line is an arc
of curvature 0), run counter-clockwise from the +x wall over the crown to the -x wall (x across,
y up, metres), each tangent to the next. In this intrinsic form (start point, heading, curvature,
length) a box's walls and roof are as easy as a horseshoe's arcs. Parameters: the first joint
(x, y) and the heading there, every element's curvature, and the lengths of the inner elements;
the end elements run on past the data, so pavement or track points never fall into a gap. An
optional invert arc closes the chain below the walls, tangent to both (one more parameter: its
curvature). The crown element is the middle one of 3 or 5.

The fit is geometric least squares on the orthogonal distance to the chain (each point measured
to the element whose extent holds its foot), with the robust losses and the same statistics as
the circle fit: chi2_red, R^2, RMSE, coverage, standard errors from the Jacobian covariance, for
derived values (centres, radii, joint angles, span, crown) by first-order propagation. With
``n_arcs=None`` the data choose 3 or 5 elements by BIC. Starts come from a segmentation of the
section's heading-versus-arc-length curve into pieces of constant curvature.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tunnelclean.geometry.fitting import (MIN_POINTS, _Common, _stats, angular_coverage,
                                          taubin_circle)

__all__ = ["ArcChain", "ArcsFit", "fit_arcs", "chain_from_row", "EXTREME_WINDOW_DEG",
           "one_blas_thread"]

TWO_PI = 2.0 * np.pi
#: Span and crown count as measured only where the fitted lining, over the extent the points
#: cover, turns within this many degrees of vertical (span) or horizontal (crown); otherwise
#: they are NaN, never an extrapolation.
EXTREME_WINDOW_DEG = 5.0


def one_blas_thread():
    """A context in which BLAS runs on one thread: the fits' tall, narrow least-squares
    problems gain nothing from more, and on busy cores (Dask workers, a training beside)
    oversubscribed BLAS threads make each decomposition tens of times slower."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _s1(phi):
    """sin(phi) / phi, stable at 0."""
    return np.sinc(phi / np.pi)


def _c1(phi):
    """(1 - cos(phi)) / phi, stable at 0."""
    return 0.5 * phi * _s1(0.5 * phi) ** 2


def _advance(start, heading, kappa, u):
    """Points at arc lengths ``u`` along an element (start (2,), heading, curvature)."""
    u = np.asarray(u, float)
    phi = kappa * u
    a, b = _s1(phi), _c1(phi)
    ch, sh = np.cos(heading), np.sin(heading)
    return np.stack([start[0] + u * (ch * a - sh * b), start[1] + u * (sh * a + ch * b)], -1)


@dataclass
class ArcChain:
    """Elements of constant curvature, in order: start points (k, 2), headings (k,) (rad, the
    direction of travel, counter-clockwise round the profile), curvatures (k,) (1/m, > 0 bends
    towards the inside) and lengths (k,) (m)."""

    start: np.ndarray
    heading: np.ndarray
    kappa: np.ndarray
    length: np.ndarray
    closed: bool = False      # an invert arc closes the chain; else the end elements run on

    def __len__(self) -> int:
        return len(self.kappa)

    def _local(self, xy):
        d = xy[:, None, :] - self.start[None]
        ch, sh = np.cos(self.heading)[None], np.sin(self.heading)[None]
        a = d[..., 0] * ch + d[..., 1] * sh           # along the start tangent
        b = -d[..., 0] * sh + d[..., 1] * ch          # towards the inside
        return a, b

    def _measure(self, a, b, kappa, length=None):
        """Signed outward distance to the element's full circle / line, and the foot's arc
        length, from the local coordinates (stable for any curvature, 0 included)."""
        q = np.sqrt((a * kappa) ** 2 + (1.0 - b * kappa) ** 2)
        num = (a * a + b * b) * kappa - 2.0 * b
        den = 1.0 + q
        phi = np.arctan2(a * kappa, 1.0 - b * kappa)
        curved = np.abs(kappa) > 1e-12
        safe = np.where(curved, kappa, 1.0)
        u = np.where(curved, phi / safe, a)
        if length is not None:   # of the circle's turns, the one nearest the element's middle
            period = TWO_PI / np.where(curved, np.abs(safe), 1.0)
            u = np.where(curved, u + np.round((0.5 * length - u) / period) * period, u)
        return num / den, u, (num, den, q)

    def distance(self, xy: np.ndarray):
        """Signed orthogonal distance of points to the chain (m, + outward), the element each is
        measured to, and the foot's arc length along that element."""
        a, b = self._local(np.asarray(xy, float))
        d, u, _ = self._measure(a, b, self.kappa[None], self.length[None])
        inside = (u >= 0) & (u <= self.length[None])
        score = np.where(inside, np.abs(d), np.inf)
        k = np.argmin(score, axis=1)
        rows = np.arange(len(a))
        none = ~np.isfinite(score[rows, k])
        if none.any():
            k[none] = np.argmin(np.abs(d[none]), axis=1)
        return d[rows, k], k, u[rows, k]

    def gradient(self, xy: np.ndarray, k: np.ndarray):
        """d(distance) / d(start x, start y, heading, curvature) of each point's element."""
        a, b = self._local(xy)
        rows = np.arange(len(xy))
        a, b = a[rows, k], b[rows, k]
        kap = self.kappa[k]
        _, _, (num, den, q) = self._measure(a, b, kap)
        q = np.maximum(q, 1e-300)
        dn_da, dn_db, dn_dk = 2 * a * kap, 2 * b * kap - 2.0, a * a + b * b
        dd_da, dd_db = a * kap * kap / q, -kap * (1.0 - b * kap) / q
        dd_dk = (a * a * kap - b * (1.0 - b * kap)) / q
        f_a = (dn_da * den - num * dd_da) / den ** 2
        f_b = (dn_db * den - num * dd_db) / den ** 2
        f_k = (dn_dk * den - num * dd_dk) / den ** 2
        ch, sh = np.cos(self.heading[k]), np.sin(self.heading[k])
        # a = (p - S) . t, b = (p - S) . n; da/dS = -t, db/dS = -n, da/dh = b, db/dh = -a
        gx = f_a * -ch + f_b * sh
        gy = f_a * -sh + f_b * -ch
        gh = f_a * b - f_b * a
        return np.stack([gx, gy, gh, f_k], axis=1)

    def ends(self):
        """End points (k, 2) and end headings (k,) of the elements."""
        e = np.stack([_advance(s, h, k, L) for s, h, k, L in
                      zip(self.start, self.heading, self.kappa, self.length)])
        return e, self.heading + self.kappa * self.length

    def points(self, step: float = 0.005) -> np.ndarray:
        """A polyline along the chain, every ``step`` metres, in chain order."""
        parts = []
        for s, h, k, L in zip(self.start, self.heading, self.kappa, self.length):
            u = np.linspace(0.0, L, max(2, int(np.ceil(L / step)) + 1))
            parts.append(_advance(s, h, k, u))
        return np.concatenate(parts)

    def _extreme(self, coord: int, sign: float, target: float):
        """Greatest ``sign * coordinate`` over the chain (stationary points and element ends),
        and whether the chain's heading comes within EXTREME_WINDOW_DEG of ``target`` there."""
        best, best_h = -np.inf, None
        for s, h, k, L in zip(self.start, self.heading, self.kappa, self.length):
            us = [0.0, L]
            if abs(k) > 1e-12:
                lo, hi = sorted((h, h + k * L))
                m0 = np.ceil((lo - target) / TWO_PI)
                for m in np.arange(m0, m0 + 3):
                    ang = target + m * TWO_PI
                    if lo <= ang <= hi:
                        us.append((ang - h) / k)
            for u in us:
                v = sign * _advance(s, h, k, u)[coord]
                if v > best:
                    best, best_h = v, h + k * u
        off = abs(np.mod(best_h - target + np.pi, TWO_PI) - np.pi)
        return sign * best, off <= np.radians(EXTREME_WINDOW_DEG)

    @property
    def crown(self) -> float:
        """Up coordinate of the highest point (m); NaN where the chain never runs level."""
        v, ok = self._extreme(1, 1.0, np.pi)
        return float(v) if ok else float("nan")

    @property
    def span(self) -> float:
        """Greatest width across (m): from the +x wall's outermost point (heading up) to the
        -x wall's (heading down); NaN where the chain does not turn vertical on both sides."""
        hi, ok1 = self._extreme(0, 1.0, np.pi / 2)
        lo, ok2 = self._extreme(0, -1.0, 1.5 * np.pi)
        return float(hi - lo) if ok1 and ok2 else float("nan")

    def centres(self) -> np.ndarray:
        """Centres of curvature (k, 2) (far away for nearly straight elements)."""
        n_in = np.stack([-np.sin(self.heading), np.cos(self.heading)], 1)
        with np.errstate(divide="ignore"):
            return self.start + n_in / self.kappa[:, None]

    def clipped(self, k: np.ndarray, u: np.ndarray) -> "ArcChain":
        """The chain with open end elements trimmed to the feet ``u`` of the points they hold."""
        if self.closed:
            return ArcChain(self.start.copy(), self.heading.copy(), self.kappa.copy(),
                            self.length.copy(), closed=True)
        start, heading, length = self.start.copy(), self.heading.copy(), self.length.copy()
        first, last = k == 0, k == len(self) - 1
        if first.any():
            u0 = float(np.clip(u[first].min(), 0.0, length[0]))
            start[0] = _advance(self.start[0], self.heading[0], self.kappa[0], u0)
            heading[0] = self.heading[0] + self.kappa[0] * u0
            length[0] -= u0
        if last.any():
            length[-1] = float(np.clip(u[last].max(), 0.0, length[-1]))
        return ArcChain(start, heading, self.kappa.copy(), length)


def _layout(p, n, invert):
    kappa = np.asarray(p[3:3 + n], float)
    inner = np.exp(np.asarray(p[3 + n:2 * n + 1], float))
    k_inv = float(p[2 * n + 1]) if invert else None
    return kappa, inner, k_inv


def _geometry(p: np.ndarray, n: int, invert: bool, ext: tuple[float, float]):
    """The chain of parameters ``p`` = [x, y, heading of the first joint, curvature of each
    element, log length of each inner element(, invert curvature)], the open ends running
    ``ext`` metres back and on; and whether it is valid (an invert tangent to both walls)."""
    kappa, inner, k_inv = _layout(p, n, invert)
    j0, h0 = np.asarray(p[0:2], float), float(p[2])
    starts, heads, lens = [None] * n, np.empty(n), np.empty(n)
    pos, h = j0, h0
    for i in range(1, n - 1):
        starts[i], heads[i], lens[i] = pos, h, inner[i - 1]
        pos = _advance(pos, h, kappa[i], inner[i - 1])
        h = h + kappa[i] * inner[i - 1]
    # the open ends share what is left of a full turn, half each, so the chain never covers
    # a part of the section twice (a point would pick the nearer of two layers)
    room = TWO_PI - (h - h0)
    e0, e1 = ext
    if kappa[0] > 0:
        e0 = min(e0, 0.5 * room / kappa[0])
    if kappa[-1] > 0:
        e1 = min(e1, 0.5 * room / kappa[-1])
    e0, e1 = max(e0, 0.0), max(e1, 0.0)
    starts[n - 1], heads[n - 1], lens[n - 1] = pos, h, e1
    heads[0] = h0 - kappa[0] * e0
    starts[0] = _advance(j0, h0, kappa[0], -e0)
    lens[0] = e0
    chain = ArcChain(np.stack(starts), heads, kappa.copy(), lens)
    if room <= 0:
        return chain, False
    if not invert:
        return chain, True
    return _close(chain, k_inv)


def _close(chain: ArcChain, k_inv: float):
    """Replace the open ends by an invert arc tangent to both end elements (which must bend
    inwards), found from the three circles' centres."""
    k0, k1 = chain.kappa[0], chain.kappa[-1]
    if not (k0 > 1e-9 and k1 > 1e-9 and k_inv > 1e-9):
        return chain, False
    e, he = chain.ends()
    j0, h0 = e[0], he[0]                         # the first joint, where element 0 ends
    s1, h1 = chain.start[-1], chain.heading[-1]  # where the last element starts
    ca = j0 + np.array([-np.sin(h0), np.cos(h0)]) / k0
    cb = s1 + np.array([-np.sin(h1), np.cos(h1)]) / k1
    ra, rb, ri = 1 / k0, 1 / k1, 1 / k_inv
    d0, d1 = abs(ri - ra), abs(ri - rb)
    v = cb - ca
    dist = max(float(np.hypot(*v)), 1e-12)
    v = v / dist
    along = (d0 ** 2 - d1 ** 2 + dist ** 2) / (2 * dist)
    h2 = d0 ** 2 - along ** 2
    ok = h2 >= 0
    hh = np.sqrt(max(h2, 0.0))
    perp = np.array([-v[1], v[0]])
    na1 = h1 - np.pi / 2                           # outward normal where the last element starts
    best = None
    for sgn in (1.0, -1.0):
        c = ca + along * v + sgn * hh * perp
        n0 = np.sign(ri - ra) * (ca - c)
        n1 = np.sign(ri - rb) * (cb - c)
        phi_a = na1 + np.mod(np.arctan2(n1[1], n1[0]) - na1, TWO_PI)   # last element ends
        phi_b = phi_a + np.mod(np.arctan2(n0[1], n0[0]) - phi_a, TWO_PI)  # element 0 starts
        score = -np.sin(0.5 * (phi_a + phi_b))        # the invert lies at the bottom
        if best is None or score > best[0]:
            best = (score, c, phi_a, phi_b)
    _, ci, phi_a, phi_b = best
    na0 = h0 - np.pi / 2                           # outward normal at the first joint
    len_last = rb * (phi_a - na1)
    len_first = ra * (na0 - (phi_b - TWO_PI))
    ok = ok and len_last > 0 and len_first > 0 and phi_b - phi_a > 0
    unit = lambda a: np.array([np.cos(a), np.sin(a)])  # noqa: E731
    start = chain.start.copy()
    heading, length = chain.heading.copy(), chain.length.copy()
    start[0] = ca + ra * unit(phi_b)
    heading[0] = phi_b - TWO_PI + np.pi / 2
    length[0] = len_first
    length[-1] = len_last
    inv_start = ci + ri * unit(phi_a)
    out = ArcChain(np.vstack([start, inv_start]), np.r_[heading, phi_a + np.pi / 2],
                   np.r_[chain.kappa, k_inv], np.r_[length, ri * (phi_b - phi_a)], closed=True)
    return out, bool(ok)


def _element_state(chain: ArcChain) -> np.ndarray:
    return np.r_[chain.start.ravel(), chain.heading, chain.kappa]


def _derived(chain: ArcChain, n: int) -> np.ndarray:
    """Everything reported besides the fit statistics: centres, radii, joint normal angles
    (deg), span, crown."""
    nj = len(chain) if chain.closed else len(chain) - 1
    joints = np.degrees(chain.ends()[1][:nj] - np.pi / 2)
    with np.errstate(divide="ignore"):
        radii = 1.0 / chain.kappa
    return np.r_[chain.centres().ravel(), radii, joints, chain.span, chain.crown]


def _jacobian(p, fn, h=1e-6):
    """Central differences of ``fn(p)`` (a vector): it only touches the chain, never the points."""
    cols = []
    for i in range(len(p)):
        dp = np.zeros_like(p)
        dp[i] = h * max(1.0, abs(p[i]))
        cols.append((fn(p + dp) - fn(p - dp)) / (2 * dp[i]))
    return np.stack(cols, axis=1)


class _Problem:
    """Residuals and Jacobian of one chain layout on one set of points."""

    def __init__(self, q: np.ndarray, n: int, invert: bool, ext: tuple[float, float]):
        self.q, self.n, self.invert, self.ext = q, n, invert, ext

    def chain(self, p):
        return _geometry(p, self.n, self.invert, self.ext)[0]

    def resid(self, p):
        return self.chain(p).distance(self.q)[0]

    def jac(self, p):
        chain = self.chain(p)
        _, k, _ = chain.distance(self.q)
        g = chain.gradient(self.q, k)                      # (m, 4) per point
        e = _jacobian(p, lambda pp: _element_state(self.chain(pp)))   # (5 na, P)
        na = len(chain)
        sx, sy = e[0:2 * na:2], e[1:2 * na:2]
        hd, kp = e[2 * na:3 * na], e[3 * na:4 * na]
        return (g[:, 0, None] * sx[k] + g[:, 1, None] * sy[k] + g[:, 2, None] * hd[k]
                + g[:, 3, None] * kp[k])


@dataclass
class ArcsFit(_Common):
    """A multi-arc fit; x_c, y_c, r (and SEs) are the crown element's, for the common columns."""

    fit: str = "arcs"
    r: float = float("nan")
    se_r: float = float("nan")
    n_arcs: int = 0
    invert: bool = False
    arc_x_c: list = field(default_factory=list)
    arc_y_c: list = field(default_factory=list)
    arc_r: list = field(default_factory=list)
    se_arc_x_c: list = field(default_factory=list)
    se_arc_y_c: list = field(default_factory=list)
    se_arc_r: list = field(default_factory=list)
    arc_start_deg: list = field(default_factory=list)
    arc_length: list = field(default_factory=list)
    joint_deg: list = field(default_factory=list)
    se_joint_deg: list = field(default_factory=list)
    arc_x0: float = float("nan")
    arc_y0: float = float("nan")
    span: float = float("nan")
    se_span: float = float("nan")
    crown: float = float("nan")
    se_crown: float = float("nan")
    bic: float = float("nan")
    chain: ArcChain | None = field(default=None, repr=False)

    def to_row(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k not in ("residuals", "chain", "bic")}
        return d


# --- starts -----------------------------------------------------------------------------------

def _binned(q, centre, bin_deg=1.0):
    """The section as a polyline: the median radius in each angle bin about ``centre``, in
    counter-clockwise order starting after the widest empty gap (the pavement side)."""
    d = q - centre
    ang = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360.0
    nb = int(round(360 / bin_deg))
    idx = np.minimum((ang / bin_deg).astype(int), nb - 1)
    rho = np.hypot(d[:, 0], d[:, 1])
    count = np.bincount(idx, minlength=nb)
    full = count > 0
    if full.all():
        cut = int(round(270 / bin_deg))
    else:   # the middle of the longest circular run of empty bins
        empty = np.r_[~full, ~full]
        best, run, best_end = 0, 0, 0
        for i, e in enumerate(empty):
            run = run + 1 if e else 0
            if run > best:
                best, best_end = run, i
        cut = (best_end - best // 2) % nb
    order = (np.arange(nb) + cut) % nb
    pts, amid = [], []
    srt = np.argsort(idx, kind="stable")
    bounds = np.r_[0, np.cumsum(count)]
    for b in order:
        if count[b] == 0:
            continue
        r = np.median(rho[srt[bounds[b]:bounds[b + 1]]])
        a = np.radians((b + 0.5) * bin_deg)
        pts.append(centre + r * np.array([np.cos(a), np.sin(a)]))
        amid.append(a)
    return np.asarray(pts)


def _segment(s, h, n, min_size=3):
    """Split heading ``h`` versus arc length ``s`` into ``n`` straight pieces (least squares,
    dynamic programming): the boundaries and each piece's (slope, intercept)."""
    m = len(s)
    cs = lambda v: np.r_[0.0, np.cumsum(v)]   # noqa: E731
    S1, S2, H1, H2, SH, N = cs(s), cs(s * s), cs(h), cs(h * h), cs(s * h), cs(np.ones(m))

    def cost(i, j):  # pieces [i, j)
        nn = N[j] - N[i]
        sx, sxx, sy = S1[j] - S1[i], S2[j] - S2[i], H1[j] - H1[i]
        syy, sxy = H2[j] - H2[i], SH[j] - SH[i]
        vx = sxx - sx * sx / nn
        vxy = sxy - sx * sy / nn
        vy = syy - sy * sy / nn
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(vx > 1e-15, vy - vxy * vxy / np.where(vx > 1e-15, vx, 1.0), vy)

    INF = np.inf
    best = np.full((n + 1, m + 1), INF)
    arg = np.zeros((n + 1, m + 1), int)
    best[0, 0] = 0.0
    for k in range(1, n + 1):
        for j in range(k * min_size, m + 1):
            i = np.arange((k - 1) * min_size, j - min_size + 1)
            if len(i) == 0:
                continue
            c = best[k - 1, i] + cost(i, np.full(len(i), j))
            t = int(np.argmin(c))
            best[k, j], arg[k, j] = c[t], i[t]
    if not np.isfinite(best[n, m]):
        return None
    cuts, j = [m], m
    for k in range(n, 0, -1):
        j = arg[k, j]
        cuts.append(j)
    cuts = cuts[::-1]
    fits = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        A = np.stack([s[a:b], np.ones(b - a)], 1)
        fits.append(np.linalg.lstsq(A, h[a:b], rcond=None)[0])
    return cuts, fits


def _starts(q, n, circle):
    """Starting parameters from the heading curve of the binned section, segmented into ``n``
    pieces of constant curvature (and a circle-based symmetric layout as a fallback)."""
    out = []
    poly = _binned(q, np.asarray(circle[:2]))
    if len(poly) >= 3 * n + 2:
        seg = np.hypot(*np.diff(poly, axis=0).T)
        s = np.r_[0.0, np.cumsum(seg)]
        mid = 0.5 * (s[1:] + s[:-1])
        h = np.unwrap(np.arctan2(*np.diff(poly, axis=0).T[::-1]))
        res = _segment(mid, h, n)
        if res is not None:
            cuts, fits = res
            def at(c):   # arc length of the boundary before piece index c
                return 0.5 * (mid[c - 1] + mid[c])

            b1 = cuts[1]
            j0 = poly[b1]
            h0 = fits[1][0] * at(b1) + fits[1][1]
            kappa = [f[0] for f in fits]
            inner = [max(at(cuts[i + 1]) - at(cuts[i]), 1e-3) for i in range(1, n - 1)]
            out.append(np.r_[j0, h0, kappa, np.log(inner)])
    cx, cy, r = circle
    half = {3: [55.0, 80.0], 5: [(30.0, 30.0), (45.0, 30.0)]}[n]
    for lay in half:
        psi = np.radians([90 - lay, 90 + lay] if n == 3 else
                         [90 - sum(lay), 90 - lay[0], 90 + lay[0], 90 + sum(lay)])
        j0 = np.array([cx, cy]) + r * np.array([np.cos(psi[0]), np.sin(psi[0])])
        out.append(np.r_[j0, psi[0] + np.pi / 2, np.full(n, 1 / r), np.log(r * np.diff(psi))])
    return out


#: Bounds relative to the section's size (the overall circle's radius r): curvature from
#: -0.2 / r (a wall bowing in slightly) to 1 / (0.02 r) (a box's corner), inner elements at
#: least 0.02 r long. They keep a spare element from shrinking to a kink that chases noise.
_KAPPA_MIN, _KAPPA_MAX, _LENGTH_MIN, _LENGTH_MAX = -0.2, 50.0, 0.02, 10.0


def _bounds(n: int, invert: bool, r: float):
    lo = np.r_[-np.inf, -np.inf, -np.inf, np.full(n, _KAPPA_MIN / r),
               np.full(n - 2, np.log(_LENGTH_MIN * r))]
    hi = np.r_[np.inf, np.inf, np.inf, np.full(n, _KAPPA_MAX / r),
               np.full(n - 2, np.log(_LENGTH_MAX * r))]
    if invert:
        lo, hi = np.r_[lo, 1e-9], np.r_[hi, _KAPPA_MAX / r]
    return lo, hi


def _solve(prob: _Problem, p0, robust, f_scale, bounds, max_nfev=None):
    from scipy.optimize import least_squares

    lo, hi = bounds
    span = hi - lo
    pad = np.where(np.isfinite(span), 1e-6 * span, 0.0)
    p0 = np.clip(p0, lo + pad, hi - pad)
    try:
        with np.errstate(all="ignore"):
            return least_squares(prob.resid, p0, jac=prob.jac, x_scale="jac", max_nfev=max_nfev,
                                 bounds=bounds, method="trf", loss=robust or "linear",
                                 f_scale=f_scale)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError):
        return None


def _fit_layout(q, n, invert, robust, f_scale, circle, max_start_points=3000):
    """Best of the starts (each run briefly on a subsample), refined on all points."""
    ext = (np.pi * circle[2], np.pi * circle[2])
    sub = q[:: max(1, len(q) // max_start_points)]
    prob_sub, prob = _Problem(sub, n, False, ext), _Problem(q, n, invert, ext)
    best = None
    for p0 in _starts(sub, n, circle):
        sol = _solve(prob_sub, p0, robust, f_scale, _bounds(n, False, circle[2]), max_nfev=40)
        if sol is not None and np.all(np.isfinite(sol.x)) and \
                (best is None or sol.cost < best.cost):
            best = sol
    if best is None:
        return None, prob
    x0 = best.x
    if invert:
        low = q[q[:, 1] < np.percentile(q[:, 1], 10)]
        k_inv = 1.0 / (3.0 * circle[2])
        if len(low) >= 10:
            try:
                k_inv = 1.0 / max(taubin_circle(low)[2], 0.1 * circle[2])
            except (np.linalg.LinAlgError, FloatingPointError, ValueError):
                pass
        x0 = np.r_[x0, k_inv]
    # converge on the subsample, then polish on every point (bounded: where two elements share
    # a curvature the length between them is free and would shrink for ever)
    bounds = _bounds(n, invert, circle[2])
    if len(sub) < len(q):
        sol = _solve(_Problem(sub, n, invert, ext), x0, robust, f_scale, bounds, max_nfev=100)
        if sol is not None and np.all(np.isfinite(sol.x)):
            x0 = sol.x
    sol = _solve(prob, x0, robust, f_scale, bounds, max_nfev=8)
    ok = sol is not None and np.all(np.isfinite(sol.x)) and _geometry(sol.x, n, invert, ext)[1]
    return (sol if ok else None), prob


def _covariance(J: np.ndarray, scale2: float):
    """(J^T J)^-1 * scale2 by eigen-decomposition with column scaling, with the column-scaled
    null directions (parameters the data leave free)."""
    norms = np.linalg.norm(J, axis=0)
    norms[norms == 0] = 1.0
    Js = J / norms
    w, v = np.linalg.eigh(Js.T @ Js)
    good = w > 1e-9 * max(w.max(), 1e-300)
    inv = (v[:, good] / w[good]) @ v[:, good].T
    return inv / np.outer(norms, norms) * scale2, v[:, ~good], norms


def fit_arcs(xy: np.ndarray, n_arcs: int | None = None, invert: bool = False,
             robust: str | None = None, f_scale: float = 0.005, sigma: float = 0.001,
             min_points: int = MIN_POINTS, min_coverage_deg: float = 120.0) -> ArcsFit:
    """Tangent-continuous multi-arc fit to ``xy`` (n, 2), metres: ``n_arcs`` 3 or 5 elements
    (None: the one with the lower BIC); ``invert`` adds an arc closing the chain below."""
    xy = np.asarray(xy, dtype=np.float64)
    out = ArcsFit(n_points=len(xy), invert=invert)
    if len(xy) < max(min_points, 12):
        out.status = "too_few_points"
        return out
    shift = xy.mean(axis=0)
    q = xy - shift
    try:
        circle = taubin_circle(q)
    except (np.linalg.LinAlgError, FloatingPointError, ValueError):
        circle = (0.0, 0.0, float("nan"))
    if not np.isfinite(circle[2]):
        out.status = "failed"
        return out
    out.coverage_deg = angular_coverage(q, circle[:2])
    if out.coverage_deg < min_coverage_deg:
        out.status = "low_coverage"
        return out
    best = None
    for n in ([3, 5] if n_arcs is None else [int(n_arcs)]):
        sol, prob = _fit_layout(q, n, invert, robust, f_scale, circle)
        if sol is None:
            continue
        res = prob.resid(sol.x)
        inl, chi2, r2, rmse = _stats(res, q, len(sol.x), sigma, robust, len(q))
        m = max(int(inl.sum()), 1)
        bic = m * np.log(max(float((res[inl] ** 2).sum()) / m, 1e-300)) + len(sol.x) * np.log(m)
        if best is None or bic < best[0]:
            best = (bic, n, sol, prob, res, inl, chi2, r2, rmse)
    if best is None:
        out.status = "failed"
        return out
    bic, n, sol, prob, res, inl, chi2, r2, rmse = best
    p = sol.x
    chain = prob.chain(p)
    _, k, u = chain.distance(q)
    shown = chain.clipped(k, u)
    # derived values on the chain clipped to the points (ends held where the data end)
    lens = shown.length
    ext = (lens[0], lens[-1])

    def derived(pp):
        c, _ = _geometry(pp, n, invert, ext)
        return _derived(c, n)

    cov, null, norms = _covariance(prob.jac(p)[inl], chi2 * sigma ** 2)
    G = _jacobian(p, derived)
    val = derived(p)
    with np.errstate(invalid="ignore"):
        se = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", G, cov, G), 0))
    if null.shape[1]:
        # a value that moves along a direction the data leave free has no standard error
        Gs = np.nan_to_num(G / norms)
        lean = np.abs(Gs @ null).max(axis=1) > 1e-4 * np.maximum(np.linalg.norm(Gs, axis=1), 1e-300)
        se[lean] = np.nan
    na = len(chain)
    nj = na if invert else na - 1
    cen = val[:2 * na].reshape(na, 2) + shift
    se_c = se[:2 * na].reshape(na, 2)
    radii, se_r = val[2 * na:3 * na], se[2 * na:3 * na]
    m = n // 2
    out.n_arcs, out.bic = na, float(bic)
    out.arc_x_c, out.arc_y_c, out.arc_r = cen[:, 0].tolist(), cen[:, 1].tolist(), radii.tolist()
    out.se_arc_x_c, out.se_arc_y_c = se_c[:, 0].tolist(), se_c[:, 1].tolist()
    out.se_arc_r = se_r.tolist()
    out.arc_start_deg = np.degrees(shown.heading - np.pi / 2).tolist()
    out.arc_length = shown.length.tolist()
    out.arc_x0, out.arc_y0 = (float(v) for v in shown.start[0] + shift)
    out.joint_deg = val[3 * na:3 * na + nj].tolist()
    out.se_joint_deg = se[3 * na:3 * na + nj].tolist()
    out.span, out.se_span = float(val[-2]), float(se[-2]) if np.isfinite(val[-2]) else float("nan")
    crown = float(val[-1]) + float(shift[1])
    out.crown, out.se_crown = crown, float(se[-1]) if np.isfinite(crown) else float("nan")
    out.x_c, out.y_c, out.r = float(cen[m, 0]), float(cen[m, 1]), float(radii[m])
    out.se_x_c, out.se_y_c, out.se_r = float(se_c[m, 0]), float(se_c[m, 1]), float(se_r[m])
    out.chi2_red, out.r2, out.rmse = chi2, r2, rmse
    c_m = cen[m] - shift
    # coverage about the crown element's centre; a nearly straight crown's is far away
    usable = np.all(np.isfinite(c_m)) and abs(radii[m]) < 1e3
    out.coverage_deg = angular_coverage(q, c_m if usable else circle[:2])
    out.residuals = res
    out.chain = ArcChain(shown.start + shift, shown.heading, shown.kappa, shown.length,
                         shown.closed)
    return out


def chain_from_row(row) -> ArcChain | None:
    """The fitted chain of a sections row (``fit == "arcs"``), for plots and deviations."""
    try:
        n = row["n_arcs"]
        if n is None or n != n or int(n) == 0:
            return None
        heading = np.radians(np.asarray(row["arc_start_deg"], float)) + np.pi / 2
        r = np.asarray(row["arc_r"], float)
        kappa = np.where(np.isfinite(r), 1.0 / r, 0.0)
        length = np.asarray(row["arc_length"], float)
        start = np.empty((len(r), 2))
        pos = np.array([row["arc_x0"], row["arc_y0"]], float)
        for i in range(len(r)):
            start[i] = pos
            pos = _advance(pos, heading[i], kappa[i], length[i])
        return ArcChain(start, heading, kappa, length, closed=bool(row.get("invert", False)))
    except (KeyError, TypeError, ValueError):
        return None
