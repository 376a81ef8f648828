"""The in-memory point cloud: coordinates, a local origin, and every other attribute untouched."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["PointCloud"]


@dataclass
class PointCloud:
    """A point cloud as read from a file.

    ``xyz`` is ``(n, 3)``; world coordinates are ``xyz + origin`` (metres). With float64 the origin
    is usually zero; with float32 it is a local origin close to the cloud, so georeferenced
    coordinates (5e5 / 5e6 m) keep sub-millimetre precision.

    ``attributes`` maps every non-coordinate dimension to an ``(n,)`` (or ``(n, k)``) array.
    ``las`` keeps the raw LAS/LAZ point records and header when the cloud came from LAS, so a
    LAS written back reproduces every record bit for bit.
    """

    xyz: np.ndarray
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    attributes: dict[str, np.ndarray] = field(default_factory=dict)
    path: Path | None = None
    las: Any = None  # laspy.LasData when read from LAS/LAZ

    def __post_init__(self) -> None:
        self.xyz = np.asarray(self.xyz)
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        if self.xyz.ndim != 2 or self.xyz.shape[1] != 3:
            raise ValueError(f"xyz must be (n, 3), got {self.xyz.shape}")
        for k, v in self.attributes.items():
            if len(v) != len(self.xyz):
                raise ValueError(f"attribute {k!r} has {len(v)} values for {len(self.xyz)} points")

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def world(self) -> np.ndarray:
        """World coordinates as float64 (metres)."""
        return self.xyz.astype(np.float64) + self.origin

    def local(self, origin: np.ndarray | None = None, dtype=np.float32) -> np.ndarray:
        """Coordinates relative to ``origin`` (default: this cloud's origin) in ``dtype``."""
        if origin is None:
            return self.xyz.astype(dtype, copy=False)
        shift = self.origin - np.asarray(origin, dtype=np.float64)
        return (self.xyz.astype(np.float64) + shift).astype(dtype)

    def subset(self, index: np.ndarray) -> "PointCloud":
        """The points at ``index`` (integer or boolean), attributes and raw LAS records following."""
        index = np.asarray(index)
        las = None
        if self.las is not None:
            import laspy

            las = laspy.LasData(header=_header_copy(self.las.header), points=self.las.points[index])
        return PointCloud(
            xyz=self.xyz[index],
            origin=self.origin.copy(),
            attributes={k: v[index] for k, v in self.attributes.items()},
            path=self.path,
            las=las,
        )

    @property
    def classification(self) -> np.ndarray | None:
        return self.attributes.get("classification")


def _header_copy(header):
    import copy

    return copy.deepcopy(header)
