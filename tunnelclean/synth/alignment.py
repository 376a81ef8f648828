"""Tunnel alignment for the generator: straight or a horizontal circular curve, with a grade.

Local tunnel coordinates are ``(s, x, z)``: chainage along the axis, across (left positive) and
up within the cross-section. :meth:`Alignment.to_world` maps them to world coordinates exactly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Alignment"]


@dataclass(frozen=True)
class Alignment:
    """Centreline ``C(s)`` with frame ``T`` (tangent), ``N`` (horizontal, left), ``U = T x N``."""

    length: float
    radius: float | None = None     # horizontal curve radius (m), signed: + turns left
    grade: float = 0.0              # dz/ds
    yaw: float = 0.0                # radians, heading at s = 0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def _heading(self, s):
        return self.yaw + (s / self.radius if self.radius else 0.0 * s)

    def frame(self, s: np.ndarray):
        """Centre, tangent, left normal and up vectors at chainages ``s`` (each ``(n, 3)``)."""
        s = np.asarray(s, dtype=np.float64)
        c = self.centre(s)
        phi = self._heading(s)
        g = self.grade
        k = 1.0 / np.sqrt(1.0 + g * g)
        t = np.stack([np.cos(phi) * k, np.sin(phi) * k, np.full_like(phi, g * k)], axis=1)
        n = np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], axis=1)
        u = np.cross(t, n)
        return c, t, n, u

    def centre(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        if self.radius:
            r = self.radius
            x = r * (np.sin(self._heading(s)) - np.sin(self.yaw))
            y = -r * (np.cos(self._heading(s)) - np.cos(self.yaw))
        else:
            x = s * np.cos(self.yaw)
            y = s * np.sin(self.yaw)
        # s is horizontal chainage; the grade lifts the centreline
        return np.stack([x, y, self.grade * s], axis=1) + np.asarray(self.offset)

    def to_world(self, s: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """World coordinates of local points (float64, metres)."""
        s = np.asarray(s, dtype=np.float64)
        g = self.grade
        k = 1.0 / np.sqrt(1.0 + g * g)
        out = np.empty((len(s), 3), dtype=np.float64)
        if self.radius:
            phi = self._heading(s)
            cphi, sphi = np.cos(phi), np.sin(phi)
            r = self.radius
            out[:, 0] = r * (sphi - np.sin(self.yaw))
            out[:, 1] = -r * (cphi - np.cos(self.yaw))
        else:
            # straight: the frame is constant, so no per-point trigonometry
            cphi, sphi = np.cos(self.yaw), np.sin(self.yaw)
            out[:, 0] = s * cphi
            out[:, 1] = s * sphi
        # N = (-sin, cos, 0); U = T x N = (-g k cos, -g k sin, k)
        out[:, 0] += self.offset[0] - x * sphi - z * (g * k) * cphi
        out[:, 1] += self.offset[1] + x * cphi - z * (g * k) * sphi
        out[:, 2] = self.offset[2] + g * s + z * k
        return out

    def stations(self, spacing: float = 1.0) -> dict:
        """The true centreline and cross-section frames at regular chainages (for the sidecar)."""
        s = np.arange(0.0, self.length + 1e-9, spacing)
        c, t, n, u = self.frame(s)
        return {"chainage": s.tolist(), "centre": c.tolist(), "tangent": t.tolist(),
                "left": n.tolist(), "up": u.tolist()}
