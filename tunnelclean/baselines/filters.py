"""Classic filters (open3d): statistical and radius outlier removal. They only tell kept from
removed: kept points are labelled lining (64), removed points noise (7). They work on the raw
points (no voxel grid) from coordinates alone, as their users run them."""
from __future__ import annotations

import numpy as np

from tunnelclean.labels import get_scheme

__all__ = ["OutlierFilter", "SORFilter", "RadiusFilter"]


class OutlierFilter:
    """Base of the open3d outlier filters: a subclass names its ``method`` and says which points
    open3d keeps (:meth:`_kept`); ``params`` are what summary.json records of it."""

    method: str
    voxel = None
    features = ("xyz",)
    record = None           # nothing trained

    def __init__(self, **params):
        self.params = params
        self.scheme = get_scheme("filter")

    def describe(self) -> dict:
        return {"method": self.method, **self.params, "scheme": self.scheme.name}

    def _kept(self, pcd) -> list[int]:
        """Indices of the points the filter keeps."""
        raise NotImplementedError

    def predict(self, local, world, extra, seed=0) -> np.ndarray:
        import open3d as o3d

        pcd = o3d.geometry.PointCloud()
        pcd.points = o3d.utility.Vector3dVector(world - world.mean(axis=0))
        kept = np.zeros(len(world), bool)
        kept[np.asarray(self._kept(pcd), dtype=np.int64)] = True
        p = np.zeros((len(world), 2), dtype=np.float32)
        p[kept, 0] = 1.0
        p[~kept, 1] = 1.0
        return p


class SORFilter(OutlierFilter):
    """open3d ``remove_statistical_outlier(nb_neighbors=k, std_ratio=sigma)``."""

    method = "sor"

    def __init__(self, k: int, sigma: float):
        self.k, self.sigma = int(k), float(sigma)
        super().__init__(k=self.k, sigma=self.sigma)
        self.name = f"SOR (K={self.k}, sigma={self.sigma:g})"

    def _kept(self, pcd) -> list[int]:
        return pcd.remove_statistical_outlier(nb_neighbors=self.k, std_ratio=self.sigma)[1]


class RadiusFilter(OutlierFilter):
    """open3d ``remove_radius_outlier(nb_points, radius)``."""

    method = "radius"

    def __init__(self, nb_points: int, radius: float):
        self.nb, self.r = int(nb_points), float(radius)
        super().__init__(nb_points=self.nb, radius=self.r)
        self.name = f"radius (n={self.nb}, r={self.r:g} m)"

    def _kept(self, pcd) -> list[int]:
        return pcd.remove_radius_outlier(nb_points=self.nb, radius=self.r)[1]
