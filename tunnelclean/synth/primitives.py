"""Batched samplers of simple surfaces (rectangles, cylinder sides) in local tunnel coordinates.

Every ancillary component and noise cluster is built from these, so one vectorised code path
serves them all: ``K`` items of different sizes are sampled in one call, without Python loops
over points.
"""
from __future__ import annotations

import numpy as np

__all__ = ["batched_grid", "sample_rectangles", "sample_cylinders", "rotation_matrices"]


def batched_grid(n1: np.ndarray, n2: np.ndarray):
    """For items with ``n1[k] x n2[k]`` grid cells: (item, i, j) of every cell, item-major."""
    n1 = np.asarray(n1, dtype=np.int64)
    n2 = np.asarray(n2, dtype=np.int64)
    counts = n1 * n2
    item = np.repeat(np.arange(len(counts)), counts)
    start = np.cumsum(counts) - counts
    local = np.arange(int(counts.sum()), dtype=np.int64) - start[item]
    i, j = np.divmod(local, n2[item])
    return item, i, j


def _cells(length: np.ndarray, res: float) -> np.ndarray:
    return np.maximum(1, np.floor(np.asarray(length) / res).astype(np.int64) + 1)


def sample_rectangles(origin, e1, e2, len1, len2, res: float, rng: np.random.Generator,
                      jitter: float = 1.0):
    """Points on rectangles ``origin + a e1 + b e2``, ``a in [0, len1]``, ``b in [0, len2]``.

    Grid step ``res`` with uniform in-plane jitter of ``jitter * res``. Returns points ``(P, 3)``
    and the owning rectangle of each point.
    """
    origin, e1, e2 = (np.atleast_2d(np.asarray(v, dtype=np.float64)) for v in (origin, e1, e2))
    len1 = np.broadcast_to(np.asarray(len1, dtype=np.float64), (len(origin),))
    len2 = np.broadcast_to(np.asarray(len2, dtype=np.float64), (len(origin),))
    n1, n2 = _cells(len1, res), _cells(len2, res)
    item, i, j = batched_grid(n1, n2)
    step1 = np.where(n1 > 1, len1 / np.maximum(n1 - 1, 1), 0.0)[item]
    step2 = np.where(n2 > 1, len2 / np.maximum(n2 - 1, 1), 0.0)[item]
    a = i * step1 + (rng.random(len(item)) - 0.5) * jitter * np.minimum(res, step1 + 1e-12)
    b = j * step2 + (rng.random(len(item)) - 0.5) * jitter * np.minimum(res, step2 + 1e-12)
    a = np.clip(a, 0.0, len1[item])
    b = np.clip(b, 0.0, len2[item])
    pts = origin[item] + a[:, None] * e1[item] + b[:, None] * e2[item]
    return pts, item


def sample_cylinders(start, axis, length, radius, facing, arc_deg, res: float,
                     rng: np.random.Generator, jitter: float = 1.0):
    """Points on the visible side of cylinders: from ``start`` along unit ``axis`` for ``length``.

    Only the arc of ``arc_deg`` degrees centred on the unit direction ``facing`` (perpendicular to
    the axis) is sampled: the part a scanner inside the tunnel sees.
    """
    start, axis, facing = (np.atleast_2d(np.asarray(v, dtype=np.float64)) for v in (start, axis, facing))
    k = len(start)
    length = np.broadcast_to(np.asarray(length, dtype=np.float64), (k,))
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (k,))
    arc = np.radians(np.broadcast_to(np.asarray(arc_deg, dtype=np.float64), (k,)))
    n1 = _cells(length, res)
    n2 = _cells(arc * radius, res)
    item, i, j = batched_grid(n1, n2)
    step1 = np.where(n1 > 1, length / np.maximum(n1 - 1, 1), 0.0)[item]
    t = np.clip(i * step1 + (rng.random(len(item)) - 0.5) * jitter * res, 0, length[item])
    frac = np.where(n2[item] > 1, j / np.maximum(n2[item] - 1, 1), 0.5)
    ang = (frac - 0.5) * arc[item] + (rng.random(len(item)) - 0.5) * jitter * res / radius[item]
    side = np.cross(axis, facing)
    r = radius[item][:, None]
    pts = (start[item] + t[:, None] * axis[item]
           + r * (np.cos(ang)[:, None] * facing[item] + np.sin(ang)[:, None] * side[item]))
    return pts, item


def rotation_matrices(axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rodrigues rotation matrices ``(K, 3, 3)`` about unit ``axes`` by ``angles`` (radians)."""
    axes = np.asarray(axes, dtype=np.float64)
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    c, s = np.cos(angles), np.sin(angles)
    x, y, z = axes.T
    C = 1 - c
    return np.stack([
        np.stack([c + x * x * C, x * y * C - z * s, x * z * C + y * s], axis=1),
        np.stack([y * x * C + z * s, c + y * y * C, y * z * C - x * s], axis=1),
        np.stack([z * x * C - y * s, z * y * C + x * s, c + z * z * C], axis=1),
    ], axis=1)
