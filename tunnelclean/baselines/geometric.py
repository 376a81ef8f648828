"""The baseline an engineer would code by hand: per slice along the axis, a robust profile fit
(circle or ellipse, whichever fits better) and a residual threshold; below the profile, a robust
horizontal plane for the pavement. Points within the threshold of the profile are lining, of the
plane pavement, the rest noise."""
from __future__ import annotations

import numpy as np

from tunnelclean.labels import get_scheme
from tunnelclean.geometry.fitting import fit_circle, fit_ellipse

__all__ = ["GeometricFilter"]


class GeometricFilter:
    """Per ``slab`` (m) along the axis: points within ``threshold`` (m) of the robust profile are
    lining, of the floor plane pavement, the rest noise; on the raw points, from coordinates."""

    voxel = None
    features = ("xyz",)
    record = None           # nothing trained

    def __init__(self, threshold: float, slab: float = 0.5, scheme: str = "wuxi"):
        self.threshold, self.slab = float(threshold), float(slab)
        self.scheme = get_scheme(scheme)
        self.name = f"geometric (robust profile, {1000 * self.threshold:.0f} mm)"

    def describe(self) -> dict:
        return {"method": "geometric", "threshold": self.threshold, "slab": self.slab,
                "scheme": self.scheme.name}

    def _profile_residual(self, xy: np.ndarray) -> np.ndarray:
        # the lining is the outer shell: start from the outer 40 % of the points (by distance
        # from the axis), refit robustly on everything within 10 cm of that first profile
        rho = np.hypot(xy[:, 0], xy[:, 1])
        outer = xy[rho >= np.percentile(rho, 60)]
        c0 = fit_circle(outer, robust="soft_l1", f_scale=0.01)
        if c0.status == "ok":
            near = np.abs(np.hypot(xy[:, 0] - c0.x_c, xy[:, 1] - c0.y_c) - c0.r) < 0.1
            if near.sum() >= 30:
                xy_fit = xy[near]
            else:
                xy_fit = outer
        else:
            xy_fit = xy
        best = self._fit_both(xy_fit)
        if best is None:
            return np.full(len(xy), np.inf)
        kind, p = best
        if kind == "circle":
            return np.abs(np.hypot(xy[:, 0] - p[0], xy[:, 1] - p[1]) - p[2])
        from tunnelclean.geometry.fitting import _sampson

        return np.abs(_sampson(xy, p))

    def _fit_both(self, xy: np.ndarray):
        """The better of a robust circle and a robust ellipse: (kind, parameters)."""
        c = fit_circle(xy, robust="soft_l1", f_scale=0.01)
        best = None
        if c.status == "ok":
            best = (np.median(np.abs(c.residuals)), ("circle", np.array([c.x_c, c.y_c, c.r])))
        e = fit_ellipse(xy, robust="soft_l1", f_scale=0.01)
        if e.status == "ok":
            med = np.median(np.abs(e.residuals))
            if best is None or med < 0.8 * best[0]:
                best = (med, ("ellipse", np.array([e.x_c, e.y_c, e.a, e.b, np.radians(e.angle_deg)])))
        return None if best is None else best[1]

    def _pavement(self, xy: np.ndarray) -> np.ndarray:
        """Points on the dominant horizontal layer in the lower third of the section."""
        y = xy[:, 1]
        lo, hi = np.percentile(y, [0.5, 99.5])
        low = y < lo + (hi - lo) / 3
        if low.sum() < 20:
            return np.zeros(len(xy), bool)
        h, edges = np.histogram(y[low], bins=max(10, int((hi - lo) / 3 / 0.02)))
        level = 0.5 * (edges[np.argmax(h)] + edges[np.argmax(h) + 1])
        near = np.abs(y - level) < self.threshold
        return near if near.sum() > 0.3 * low.sum() else np.zeros(len(xy), bool)

    def predict(self, local, world, extra, seed=0) -> np.ndarray:
        n = len(local)
        cls = np.full(n, self.scheme.index(self.scheme.fold["noise"]), dtype=np.int64)
        s = local[:, 0]
        edges = np.arange(s.min(), s.max() + self.slab, self.slab)
        which = np.clip(np.digitize(s, edges) - 1, 0, max(len(edges) - 2, 0))
        lining = self.scheme.index("lining")
        has_pav = "pavement" in self.scheme.classes
        for b in np.unique(which):
            idx = np.flatnonzero(which == b)
            xy = local[idx, 1:3].astype(np.float64)
            if len(idx) < 30:
                continue
            res = self._profile_residual(xy)
            on = res < self.threshold
            if has_pav:
                pav = self._pavement(xy) & ~on
                cls[idx[pav]] = self.scheme.index("pavement")
            cls[idx[on]] = lining
        p = np.zeros((n, self.scheme.num_classes), dtype=np.float32)
        p[np.arange(n), cls] = 1.0
        return p
