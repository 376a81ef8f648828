"""Voxel downsampling that keeps real measured points and the map back to every original point."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["VoxelGrid", "voxel_downsample", "voxel_keys"]


@dataclass(frozen=True)
class VoxelGrid:
    """Result of :func:`voxel_downsample`.

    ``index[v]`` is the original point that represents voxel ``v`` (the one nearest the voxel's
    centroid, a real measured position); ``inverse[i]`` is the voxel of original point ``i``, so
    ``labels_of_voxels[inverse]`` gives every original point the label of its voxel.
    """

    index: np.ndarray
    inverse: np.ndarray
    counts: np.ndarray
    size: float

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def to_points(self, values: np.ndarray) -> np.ndarray:
        """Map per-voxel ``values`` back to every original point."""
        return np.asarray(values)[self.inverse]


def voxel_keys(xyz: np.ndarray, size: float, origin: np.ndarray | None = None) -> np.ndarray:
    """One int64 key per point naming its voxel of edge ``size`` (metres) on a grid at ``origin``."""
    if size <= 0:
        raise ValueError(f"voxel size must be positive, got {size}")
    xyz = np.asarray(xyz)
    lo = xyz.min(axis=0).astype(np.float64)
    if origin is None:
        origin = lo
    origin = np.asarray(origin, dtype=np.float64)
    # integer cell of each coordinate, column by column to keep temporaries small
    first = np.floor((lo - origin) / size).astype(np.int64)
    cols = []
    for k in range(3):
        c = np.floor((xyz[:, k] - origin[k]) * (1.0 / size)).astype(np.int64)
        c -= first[k]
        cols.append(c)
    dims = [int(c.max()) + 1 for c in cols]
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0**62:
        raise ValueError(f"voxel grid {dims} too large for int64 keys; use a larger voxel size")
    key = cols[0]
    key *= dims[1]
    key += cols[1]
    key *= dims[2]
    key += cols[2]
    return key


def voxel_downsample(xyz: np.ndarray, size: float, origin: np.ndarray | None = None) -> VoxelGrid:
    """Downsample to one real point per occupied voxel; O(n log n), vectorised.

    Voxels are numbered in increasing key order, so the result does not depend on the order of
    the input points except for ties in distance (within 1e-12 voxel areas), which go to the
    lowest original index.
    """
    xyz = np.asarray(xyz)
    n = len(xyz)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return VoxelGrid(empty, empty, empty, float(size))
    key = voxel_keys(xyz, size, origin)
    order = np.argsort(key)
    ks = key[order]
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(ks[1:], ks[:-1], out=new[1:])
    del ks, key
    starts = np.flatnonzero(new)
    m = len(starts)
    inv_sorted = np.cumsum(new, dtype=np.int64)
    inv_sorted -= 1
    del new
    inverse = np.empty(n, dtype=np.int64)
    inverse[order] = inv_sorted
    counts = np.diff(np.append(starts, n))
    d = np.zeros(n, dtype=np.float64)
    for k in range(3):
        col = xyz[:, k].astype(np.float64)[order]
        centroid = np.add.reduceat(col, starts) / counts
        col -= centroid[inv_sorted]
        col *= col
        d += col
    dmin = np.minimum.reduceat(d, starts)
    # equidistant points (e.g. the two of a 2-point voxel) differ only by rounding: treat
    # distances within a hair of the minimum as ties and take the lowest original index
    cand = np.flatnonzero(d <= dmin[inv_sorted] + 1e-12 * size * size)
    rep = np.full(m, n, dtype=np.int64)
    np.minimum.at(rep, inv_sorted[cand], order[cand])
    return VoxelGrid(index=rep, inverse=inverse, counts=counts, size=float(size))
