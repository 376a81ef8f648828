"""The in-memory point cloud: coordinates, a local origin, and every other attribute untouched."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["PointCloud", "LasAttributes"]


class LasAttributes(Mapping):
    """A LAS record's dimensions (all but X, Y, Z) as arrays, unpacked only when asked for:
    the pipeline needs few of them, and unpacking all of a large file is slow."""

    _COORDS = ("X", "Y", "Z")

    def __init__(self, las):
        self._las = las
        self._names = [n for n in las.point_format.dimension_names if n not in self._COORDS]
        self._cache: dict[str, np.ndarray] = {}
        self._set: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name in self._set:
            return self._set[name]
        if name not in self._names:
            raise KeyError(name)
        if name not in self._cache:
            self._cache[name] = np.asarray(self._las[name])
        return self._cache[name]

    def __setitem__(self, name: str, values) -> None:
        self._set[name] = np.asarray(values)

    def __iter__(self):
        yield from self._names
        yield from (n for n in self._set if n not in self._names)

    def __len__(self) -> int:
        return len(set(self._names) | set(self._set))

    def items(self):
        return [(k, self[k]) for k in self]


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
        if not isinstance(self.attributes, LasAttributes):
            for k, v in self.attributes.items():
                if len(v) != len(self.xyz):
                    raise ValueError(f"attribute {k!r} has {len(v)} values for {len(self.xyz)} points")

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def world(self) -> np.ndarray:
        """World coordinates as float64 (metres); no copy when they are stored that way, so
        treat the result as read-only."""
        if self.xyz.dtype == np.float64 and not np.any(self.origin):
            return self.xyz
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
        if self.las is not None:
            import laspy

            las = laspy.LasData(header=_header_copy(self.las.header), points=self.las.points[index])
            attrs = LasAttributes(las)
            if isinstance(self.attributes, LasAttributes):
                for k, v in self.attributes._set.items():
                    attrs[k] = v[index]
            return PointCloud(xyz=self.xyz[index], origin=self.origin.copy(), attributes=attrs,
                              path=self.path, las=las)
        return PointCloud(
            xyz=self.xyz[index],
            origin=self.origin.copy(),
            attributes={k: v[index] for k, v in self.attributes.items()},
            path=self.path,
            las=None,
        )

    @property
    def classification(self) -> np.ndarray | None:
        return self.attributes.get("classification")


def _header_copy(header):
    import copy

    return copy.deepcopy(header)
