"""Noise: rectangular clusters by a spatial Poisson process (offset and tilted off the surface),
clusters concentrated at edges, and isolated stray points."""
from __future__ import annotations

import numpy as np

from tunnelclean.synth.primitives import rotation_matrices, sample_rectangles

__all__ = ["cluster_sizes_until", "noise_clusters"]


def cluster_sizes_until(target: int, max_side: float, res: float, rng: np.random.Generator):
    """Side lengths ``(K, 2)`` ~ U(0, max_side) of clusters, drawn until their points reach ``target``."""
    if target <= 0:
        return np.zeros((0, 2))
    mean_pts = (max_side / (2 * res) + 1) ** 2
    sides = []
    total = 0
    while total < target:
        k = max(16, int(1.2 * (target - total) / mean_pts) + 1)
        ab = rng.random((k, 2)) * max_side
        n = (np.floor(ab[:, 0] / res) + 1) * (np.floor(ab[:, 1] / res) + 1)
        csum = total + np.cumsum(n)
        stop = np.searchsorted(csum, target)
        if stop < k:
            sides.append(ab[: stop + 1])
            total = int(csum[stop])
        else:
            sides.append(ab)
            total = int(csum[-1])
    return np.concatenate(sides)


def noise_clusters(centres: np.ndarray, normals: np.ndarray, tangents: np.ndarray, sides: np.ndarray,
                   res: float, max_offset: float, max_tilt_deg: float, rng: np.random.Generator):
    """Rectangles of ``sides`` centred near surface points, local coordinates.

    Each starts in the surface's tangent plane (``tangents`` along the profile, chainage along s),
    is turned about the normal at random and tilted by U(0, max_tilt) about an in-plane axis, and
    is pushed along the inward normal by U(-max_offset/4, max_offset).
    """
    k = len(sides)
    if k == 0:
        return np.zeros((0, 3))
    e_s = np.zeros((k, 3))
    e_s[:, 0] = 1.0
    spin = rotation_matrices(normals, rng.uniform(0, 2 * np.pi, k))
    e1 = np.einsum("kij,kj->ki", spin, e_s)
    e2 = np.einsum("kij,kj->ki", spin, tangents)
    tilt = rotation_matrices(e1, np.radians(rng.uniform(0, max_tilt_deg, k)))
    e2 = np.einsum("kij,kj->ki", tilt, e2)
    offset = rng.uniform(-max_offset / 4, max_offset, k)
    centre = centres - normals * offset[:, None]
    origin = centre - 0.5 * sides[:, :1] * e1 - 0.5 * sides[:, 1:] * e2
    pts, _ = sample_rectangles(origin, e1, e2, sides[:, 0], sides[:, 1], res, rng)
    return pts
