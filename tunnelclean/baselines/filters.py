"""Classic filters (open3d): statistical and radius outlier removal. They only tell kept from
removed: kept points are labelled lining (64), removed points noise (7)."""
from __future__ import annotations

import numpy as np

from tunnelclean.labels import get_scheme

__all__ = ["SORFilter", "RadiusFilter"]


def _pcd(world: np.ndarray):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(world - world.mean(axis=0))
    return pcd


def _one_hot(n: int, kept: np.ndarray) -> np.ndarray:
    p = np.zeros((n, 2), dtype=np.float32)
    p[kept, 0] = 1.0
    p[~kept, 1] = 1.0
    return p


class SORFilter:
    """open3d ``remove_statistical_outlier(nb_neighbors=k, std_ratio=sigma)``."""

    def __init__(self, k: int = 10, sigma: float = 1.0):
        self.k, self.sigma = int(k), float(sigma)
        self.scheme = get_scheme("filter")
        self.voxel = None
        self.name = f"SOR (K={self.k}, sigma={self.sigma:g})"
        self.describe = {"method": "sor", "k": self.k, "sigma": self.sigma, "scheme": "filter"}

    def predict(self, local, world, extra, seed=0) -> np.ndarray:
        _, idx = _pcd(world).remove_statistical_outlier(nb_neighbors=self.k, std_ratio=self.sigma)
        kept = np.zeros(len(world), bool)
        kept[np.asarray(idx, dtype=np.int64)] = True
        return _one_hot(len(world), kept)


class RadiusFilter:
    """open3d ``remove_radius_outlier(nb_points, radius)``."""

    def __init__(self, nb_points: int = 8, radius: float = 0.1):
        self.nb, self.r = int(nb_points), float(radius)
        self.scheme = get_scheme("filter")
        self.voxel = None
        self.name = f"radius (n={self.nb}, r={self.r:g} m)"
        self.describe = {"method": "radius", "nb_points": self.nb, "radius": self.r,
                         "scheme": "filter"}

    def predict(self, local, world, extra, seed=0) -> np.ndarray:
        _, idx = _pcd(world).remove_radius_outlier(nb_points=self.nb, radius=self.r)
        kept = np.zeros(len(world), bool)
        kept[np.asarray(idx, dtype=np.int64)] = True
        return _one_hot(len(world), kept)
