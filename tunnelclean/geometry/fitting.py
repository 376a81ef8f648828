"""Circle and ellipse fits to cross-section points, with uncertainties and honest failure flags.

Circle: algebraic Taubin fit, refined by geometric least squares (Levenberg-Marquardt on the
orthogonal distances), optionally with a robust loss (soft L1 / Huber) for raw clouds.
Ellipse: direct algebraic fit (Halir-Flusser), refined on the Sampson distance (first-order
orthogonal distance; exact to within 1e-6 of the residual at millimetre residuals on metre
radii), parameters centre, semi-axes a >= b and the rotation of a.

Standard errors come from the Jacobian covariance (J^T J)^-1 scaled by the reduced chi-square
(residual variance): chi2_red = sum r^2 / ((n - p) sigma^2) with ``sigma`` the assumed noise
(default 1 mm), so se = sigma * sqrt(chi2_red * diag((J^T J)^-1)) does not depend on sigma.
With a robust loss, chi2_red and the covariance use the inliers (|r| < 3 robust sigma).
A fit with too few points or too little angular coverage is reported with its status, and its
numbers are NaN, never a number that looks good.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["CircleFit", "EllipseFit", "fit_circle", "fit_ellipse", "angular_coverage",
           "taubin_circle"]

MIN_POINTS = 20
MIN_COVERAGE_DEG = 60.0


@dataclass
class _Common:
    status: str = "ok"
    n_points: int = 0
    coverage_deg: float = float("nan")
    chi2_red: float = float("nan")
    r2: float = float("nan")
    rmse: float = float("nan")
    x_c: float = float("nan")
    y_c: float = float("nan")
    se_x_c: float = float("nan")
    se_y_c: float = float("nan")
    residuals: np.ndarray = field(default=None, repr=False)

    def to_row(self) -> dict:
        d = asdict(self)
        d.pop("residuals", None)
        return d


@dataclass
class CircleFit(_Common):
    fit: str = "circle"
    r: float = float("nan")
    se_r: float = float("nan")


@dataclass
class EllipseFit(_Common):
    fit: str = "ellipse"
    a: float = float("nan")
    b: float = float("nan")
    angle_deg: float = float("nan")
    se_a: float = float("nan")
    se_b: float = float("nan")
    se_angle_deg: float = float("nan")
    ovalisation: float = float("nan")      # (a - b) / ((a + b) / 2) = (Dmax - Dmin) / Dmean
    r: float = float("nan")                # equivalent radius sqrt(a b)
    se_r: float = float("nan")


def angular_coverage(xy: np.ndarray, centre, bin_deg: float = 2.0) -> float:
    """Degrees of the full turn around ``centre`` that hold points (in ``bin_deg`` bins)."""
    if len(xy) == 0:
        return 0.0
    ang = np.degrees(np.arctan2(xy[:, 1] - centre[1], xy[:, 0] - centre[0]))
    bins = np.floor((ang + 180.0) / bin_deg).astype(int)
    return float(len(np.unique(bins)) * bin_deg)


def taubin_circle(xy: np.ndarray) -> tuple[float, float, float]:
    """Taubin's algebraic circle fit (nearly unbiased; a good start for the geometric fit)."""
    m = xy.mean(axis=0)
    u, v = (xy - m).T
    z = u * u + v * v
    zm = z.mean()
    z0 = (z - zm) / (2.0 * np.sqrt(zm))
    M = np.stack([z0, u, v], axis=1)
    _, _, vt = np.linalg.svd(M, full_matrices=False)
    A = vt[2].copy()
    A[0] = A[0] / (2.0 * np.sqrt(zm))
    A = np.append(A, -zm * A[0])
    cx, cy = -A[1:3] / (2 * A[0])
    r = np.sqrt(A[1] ** 2 + A[2] ** 2 - 4 * A[0] * A[3]) / abs(2 * A[0])
    return float(cx + m[0]), float(cy + m[1]), float(r)


def _stats(res, xy, p, sigma, robust, n):
    if robust:
        s = 1.4826 * np.median(np.abs(res - np.median(res)))
        inl = np.abs(res) < 3 * max(s, 1e-12)
    else:
        inl = np.ones(len(res), bool)
    dof = max(int(inl.sum()) - p, 1)
    chi2 = float((res[inl] ** 2).sum() / (dof * sigma ** 2))
    ss_tot = float(((xy - xy.mean(axis=0)) ** 2).sum())
    r2 = 1.0 - float((res ** 2).sum()) / ss_tot if ss_tot > 0 else float("nan")
    return inl, chi2, r2, float(np.sqrt(np.mean(res ** 2)))


def _check(xy, centre_guess, min_points, min_coverage):
    n = len(xy)
    if n < min_points:
        return "too_few_points", float("nan")
    cov = angular_coverage(xy, centre_guess)
    if cov < min_coverage:
        return "low_coverage", cov
    return "ok", cov


def _start(xy: np.ndarray, out, min_n: int, min_points: int, min_coverage_deg: float):
    """Common start of both fits: centre the points, Taubin circle, count and coverage checks.
    Returns (centred points, shift, (cx, cy, r)), or None with ``out.status`` set."""
    if len(xy) < min_n:
        out.status = "too_few_points"
        return None
    shift = xy.mean(axis=0)
    q = xy - shift
    try:
        cx, cy, r = taubin_circle(q)
    except (np.linalg.LinAlgError, FloatingPointError, ValueError):
        out.status = "failed"
        return None
    status, cov = _check(q, (cx, cy), min_points, min_coverage_deg)
    out.coverage_deg = cov
    if status != "ok" or not np.isfinite(r):
        out.status = status if status != "ok" else "failed"
        return None
    return q, shift, (cx, cy, r)


def fit_circle(xy: np.ndarray, robust: str | None = None, f_scale: float = 0.005,
               sigma: float = 0.001, min_points: int = MIN_POINTS,
               min_coverage_deg: float = MIN_COVERAGE_DEG) -> CircleFit:
    """Geometric circle fit to ``xy`` (n, 2), metres. ``robust``: None, "soft_l1" or "huber"
    (``f_scale``: residual scale in metres where the robust loss bends)."""
    from scipy.optimize import least_squares

    xy = np.asarray(xy, dtype=np.float64)
    out = CircleFit(n_points=len(xy))
    start = _start(xy, out, 3, min_points, min_coverage_deg)
    if start is None:
        return out
    q, shift, (cx, cy, r) = start

    def resid(p):
        return np.hypot(q[:, 0] - p[0], q[:, 1] - p[1]) - p[2]

    def jac(p):
        d = np.maximum(np.hypot(q[:, 0] - p[0], q[:, 1] - p[1]), 1e-12)
        return np.stack([-(q[:, 0] - p[0]) / d, -(q[:, 1] - p[1]) / d, -np.ones(len(q))], 1)

    if robust:
        sol = least_squares(resid, [cx, cy, r], jac=jac, loss=robust, f_scale=f_scale,
                            method="trf", x_scale="jac")
    else:
        sol = least_squares(resid, [cx, cy, r], jac=jac, method="lm", x_scale="jac")
    if not sol.success or not np.all(np.isfinite(sol.x)) or sol.x[2] <= 0:
        out.status = "failed"
        return out
    p = sol.x
    res = resid(p)
    inl, chi2, r2, rmse = _stats(res, q, 3, sigma, robust, len(q))
    J = jac(p)[inl]
    try:
        cov_m = np.linalg.inv(J.T @ J) * chi2 * sigma ** 2
        se = np.sqrt(np.maximum(np.diag(cov_m), 0))
    except np.linalg.LinAlgError:
        se = np.full(3, np.nan)
    out.x_c, out.y_c, out.r = float(p[0] + shift[0]), float(p[1] + shift[1]), float(p[2])
    out.se_x_c, out.se_y_c, out.se_r = (float(v) for v in se)
    out.chi2_red, out.r2, out.rmse = chi2, r2, rmse
    out.coverage_deg = angular_coverage(q, p[:2])
    out.residuals = res
    return out


def _ellipse_direct(q: np.ndarray):
    """Halir-Flusser direct ellipse fit: conic coefficients (a, b, c, d, e, f)."""
    x, y = q[:, 0], q[:, 1]
    D1 = np.stack([x * x, x * y, y * y], 1)
    D2 = np.stack([x, y, np.ones_like(x)], 1)
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    T = -np.linalg.solve(S3, S2.T)
    M = S1 + S2 @ T
    M = np.array([M[2] / 2, -M[1], M[0] / 2])
    w, v = np.linalg.eig(M)
    cond = 4 * v[0] * v[2] - v[1] ** 2
    a1 = v[:, np.flatnonzero(cond > 0)[0]].real
    return np.concatenate([a1, T @ a1])


def _conic_to_params(c):
    A, B, C, D, E, F = c
    den = B * B - 4 * A * C
    cx = (2 * C * D - B * E) / den
    cy = (2 * A * E - B * D) / den
    num = 2 * (A * E * E + C * D * D - B * D * E + den * F)
    root = np.sqrt((A - C) ** 2 + B * B)
    a = -np.sqrt(num * (A + C + root)) / den
    b = -np.sqrt(num * (A + C - root)) / den
    theta = 0.5 * np.arctan2(-B, C - A)
    if a < b:
        a, b = b, a
        theta += np.pi / 2
    return np.array([cx, cy, a, b, theta])


def _sampson(q, p):
    cx, cy, a, b, t = p
    c, s = np.cos(t), np.sin(t)
    dx, dy = q[:, 0] - cx, q[:, 1] - cy
    u = c * dx + s * dy
    v = -s * dx + c * dy
    F = (u / a) ** 2 + (v / b) ** 2 - 1.0
    gu, gv = 2 * u / a ** 2, 2 * v / b ** 2
    g = np.sqrt(gu * gu + gv * gv)
    return F / np.maximum(g, 1e-12)


def fit_ellipse(xy: np.ndarray, robust: str | None = None, f_scale: float = 0.005,
                sigma: float = 0.001, min_points: int = MIN_POINTS,
                min_coverage_deg: float = 120.0) -> EllipseFit:
    """Geometric ellipse fit: centre, semi-axes a >= b (m), rotation of a (deg), ovalisation."""
    from scipy.optimize import least_squares

    xy = np.asarray(xy, dtype=np.float64)
    out = EllipseFit(n_points=len(xy))
    start = _start(xy, out, 6, min_points, min_coverage_deg)
    if start is None:
        return out
    q, shift, (cx, cy, r) = start
    try:
        p0 = _conic_to_params(_ellipse_direct(q))
        if not np.all(np.isfinite(p0)):
            raise ValueError("direct fit failed")
    except (np.linalg.LinAlgError, ValueError, IndexError, FloatingPointError):
        p0 = np.array([cx, cy, r * 1.001, r * 0.999, 0.0])
    kw = dict(loss=robust, f_scale=f_scale, method="trf") if robust else dict(method="lm")
    sol = least_squares(lambda p: _sampson(q, p), p0, x_scale="jac", **kw)
    p = sol.x
    if not sol.success or not np.all(np.isfinite(p)) or p[2] <= 0 or p[3] <= 0:
        out.status = "failed"
        return out
    if p[2] < p[3]:
        p = np.array([p[0], p[1], p[3], p[2], p[4] + np.pi / 2])
    p[4] = (p[4] + np.pi / 2) % np.pi - np.pi / 2
    res = _sampson(q, p)
    inl, chi2, r2, rmse = _stats(res, q, 5, sigma, robust, len(q))
    J = _num_jac(lambda pp: _sampson(q[inl], pp), p)
    try:
        cov_m = np.linalg.pinv(J.T @ J) * chi2 * sigma ** 2
        se = np.sqrt(np.maximum(np.diag(cov_m), 0))
    except np.linalg.LinAlgError:
        se = np.full(5, np.nan)
    out.x_c, out.y_c = float(p[0] + shift[0]), float(p[1] + shift[1])
    out.a, out.b, out.angle_deg = float(p[2]), float(p[3]), float(np.degrees(p[4]))
    out.se_x_c, out.se_y_c, out.se_a, out.se_b = (float(v) for v in se[:4])
    out.se_angle_deg = float(np.degrees(se[4]))
    out.ovalisation = float((p[2] - p[3]) / ((p[2] + p[3]) / 2))
    out.r = float(np.sqrt(p[2] * p[3]))
    out.se_r = float(0.5 * np.sqrt(p[3] / p[2] * se[2] ** 2 + p[2] / p[3] * se[3] ** 2))
    out.chi2_red, out.r2, out.rmse = chi2, r2, rmse
    out.coverage_deg = angular_coverage(q, p[:2])
    out.residuals = res
    return out


def _num_jac(f, p, h=1e-7):
    f0 = f(p)
    J = np.empty((len(f0), len(p)))
    for k in range(len(p)):
        dp = np.zeros_like(p)
        dp[k] = h * max(1.0, abs(p[k]))
        J[:, k] = (f(p + dp) - f(p - dp)) / (2 * dp[k])
    return J
