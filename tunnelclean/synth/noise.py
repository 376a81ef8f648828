"""Noise: rectangular clusters by a spatial Poisson process (offset and tilted off the surface),
clusters concentrated at edges, isolated stray points, patches of bulk grain in front of the
lining, and fading lines (mixed-pixel streaks) behind objects' edges along the scanner's rays."""
from __future__ import annotations

import numpy as np

from tunnelclean.synth.primitives import rotation_matrices, sample_rectangles

__all__ = ["cluster_sizes_until", "noise_clusters", "grain_patches", "fading_lines"]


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


def grain_patches(target: int, pieces, weights, length: float, res: float, radius, depth,
                  density, rng: np.random.Generator, surface_offset=None):
    """Bulk grain: ``target`` points scattered in front of the lining, in round patches (fewer
    when 10,000 patches in a row are too small or too thin to hold a point).

    A patch is a disc of radius ~ U(radius) on one lining piece (in chainage and arc length, so
    it follows the curve), holding ``density`` (~ U) of the surface's own points per square metre
    (1 / res^2); each point lies U(depth) inside the surface along its normal: the loose layer of
    points a photogrammetric reconstruction leaves over dusty or badly textured lining.
    ``surface_offset(s, u, piece)`` adds what moves the surface (rock relief), so the grain
    floats over the surface the scan shows. Returns local ``(s, x, z)`` points.
    """
    if target <= 0:
        return np.zeros((0, 3))
    radius, depth, density = _lohi(radius), _lohi(depth), _lohi(density)
    w = np.asarray(weights, float)
    w = w / w.sum()
    out, total, empty = [], 0, 0
    while total < target and empty < 10_000:     # (patches too small to hold a point: stop)
        k = int(rng.choice(len(pieces), p=w))
        piece = pieces[k]
        r = float(rng.uniform(*radius))
        n = int(rng.poisson(np.pi * r * r * rng.uniform(*density) / res ** 2))
        n = min(n, target - total)
        if n == 0:
            empty += 1
            continue
        empty = 0
        s0, u0 = rng.uniform(0, length), rng.uniform(0, piece.u[-1])
        rho, phi = r * np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
        s = np.clip(s0 + rho * np.cos(phi), 0, length)
        u = np.clip(u0 + rho * np.sin(phi), 0, piece.u[-1])
        xz, _, nrm = piece.at(u)
        d = rng.uniform(*depth, n)
        if surface_offset is not None:
            d = d - surface_offset(s, u, k)
        out.append(np.column_stack([s, xz - nrm * d[:, None]]))
        total += n
    return np.concatenate(out) if out else np.zeros((0, 3))


def fading_lines(target: int, seeds: np.ndarray, length: float, scanner_z: float,
                 station_spacing: float, streak_length, fade: float, step: float,
                 rng: np.random.Generator, inside):
    """Fading lines: mixed-pixel streaks behind the edges of objects, along the scanner's rays.

    Where a beam grazes an object's edge, the ranges it returns mix the object and the lining
    behind it: a line of points along the ray from the edge towards the lining, densest at the
    edge and thinning with distance. Each streak starts at one of ``seeds`` (points of objects
    inside the section), runs away from a scanner on the tunnel's centre plane at height
    ``scanner_z`` (a station within ``station_spacing`` / 2 of the seed's chainage, inside
    ``[0, length]``) for U(streak_length) metres and stops at the lining (``inside(x, z)``); a
    point t along it is kept with probability exp(-t / fade). Streaks are drawn until ``target``
    points (or as many as 50 rounds give). Returns local ``(s, x, z)`` points.
    """
    if target <= 0 or len(seeds) == 0:
        return np.zeros((0, 3))
    lo, hi = _lohi(streak_length)
    n_step = max(2, int(np.ceil(hi / step)) + 1)
    t = np.arange(n_step) * step
    out, total = [], 0
    for _ in range(50):
        if total >= target:
            break
        k = max(8, int(1.5 * (target - total) / max(1.0, fade / step)))
        p0 = seeds[rng.integers(0, len(seeds), k)]
        station = np.clip(p0[:, 0] + rng.uniform(-0.5, 0.5, k) * station_spacing, 0, length)
        ray = p0 - np.column_stack([station, np.zeros(k), np.full(k, scanner_z)])
        ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-9)
        stop = rng.uniform(lo, hi, k)
        keep = (rng.random((k, n_step)) < np.exp(-t / fade)) & (t[None, :] <= stop[:, None])
        keep[:, 0] = False                   # the edge point itself is the object's
        ki, ti = np.nonzero(keep)
        pts = p0[ki] + ray[ki] * t[ti, None] + rng.normal(0, 0.2 * step, (len(ki), 3))
        # a streak ends where its beam meets the lining
        pts = pts[inside(pts[:, 1], pts[:, 2])][: target - total]
        out.append(pts)
        total += len(pts)
    return np.concatenate(out) if out else np.zeros((0, 3))


def _lohi(v) -> tuple[float, float]:
    return (float(v[0]), float(v[1])) if isinstance(v, (tuple, list)) else (float(v), float(v))
