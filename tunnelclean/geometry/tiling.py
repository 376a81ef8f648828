"""Tiling along chainage: fixed-length cores that partition the tunnel, with margins for context.

Every point belongs to exactly one tile core (its labels come from that tile); a tile also sees
the points within ``margin`` of its core, so the network has context at the seams.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["TileSpec", "plan_tiles", "core_tile", "tile_members"]


@dataclass(frozen=True)
class TileSpec:
    index: int
    s0: float          # core start (m of chainage)
    s1: float          # core end
    margin: float

    @property
    def lo(self) -> float:
        return self.s0 - self.margin

    @property
    def hi(self) -> float:
        return self.s1 + self.margin

    def to_dict(self) -> dict:
        return asdict(self)


def plan_tiles(s_min: float, s_max: float, length: float = 40.0, margin: float = 2.0) -> list[TileSpec]:
    """Cores of ``length`` metres covering [s_min, s_max]; the last absorbs a remainder shorter
    than half a tile, so no tile is a sliver."""
    if length <= 0:
        raise ValueError(f"tile length must be positive, got {length}")
    span = max(s_max - s_min, 1e-9)
    n = max(1, int(np.floor(span / length)))
    if span - n * length > 0.5 * length:
        n += 1
    edges = s_min + np.arange(n + 1) * length
    edges[-1] = s_max
    edges[0] = s_min
    return [TileSpec(i, float(edges[i]), float(edges[i + 1]), float(margin)) for i in range(n)]


def core_tile(s: np.ndarray, tiles: list[TileSpec]) -> np.ndarray:
    """Index of the tile whose core holds each chainage (points beyond the ends go to end tiles)."""
    inner = np.array([t.s0 for t in tiles[1:]])
    return np.searchsorted(inner, np.asarray(s), side="right").astype(np.int64)


def tile_members(s: np.ndarray, tile: TileSpec, first: bool, last: bool) -> np.ndarray:
    """Mask of points a tile processes: its core plus margins (open-ended at the tunnel's ends)."""
    s = np.asarray(s)
    lo = -np.inf if first else tile.lo
    hi = np.inf if last else tile.hi
    return (s >= lo) & (s < hi)
