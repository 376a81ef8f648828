"""Regular sampling grids on the tunnel's surfaces, and the holes cut into them.

Lining pieces are gridded in (chainage s, profile arc length u), the pavement in (s, across w).
Holes (cavities, shadows behind components) clear cells of a boolean mask, so each costs only
the cells it covers: generation is linear in the number of points at any tunnel length.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["GridSurface", "poisson_cavities"]


@dataclass
class GridSurface:
    """A surface gridded at ``res``: cell (i, j) sits at ``(s0 + (i+.5) res, v0 + (j+.5) res)``."""

    kind: str                 # "lining" or "pavement"
    piece: int                # lining piece index (0 for pavement)
    length_s: float
    length_v: float
    res: float
    mask: np.ndarray = field(init=False)

    def __post_init__(self):
        ns = max(1, int(round(self.length_s / self.res)))
        nv = max(1, int(round(self.length_v / self.res)))
        self.mask = np.ones((ns, nv), dtype=bool)

    @property
    def area(self) -> float:
        return self.length_s * self.length_v

    @property
    def s_grid(self) -> np.ndarray:
        return (np.arange(self.mask.shape[0]) + 0.5) * (self.length_s / self.mask.shape[0])

    @property
    def v_grid(self) -> np.ndarray:
        return (np.arange(self.mask.shape[1]) + 0.5) * (self.length_v / self.mask.shape[1])

    def _span(self, lo: float, hi: float, axis: int) -> tuple[int, int]:
        n = self.mask.shape[axis]
        step = (self.length_s if axis == 0 else self.length_v) / n
        i0 = max(0, int(np.floor(lo / step - 0.5)))
        i1 = min(n, int(np.ceil(hi / step - 0.5)) + 1)
        return i0, max(i0, i1)

    def cut_disc(self, s0: float, v0: float, r: float) -> int:
        """Clear cells within ``r`` of (s0, v0); returns how many were newly cleared."""
        i0, i1 = self._span(s0 - r, s0 + r, 0)
        j0, j1 = self._span(v0 - r, v0 + r, 1)
        if i0 >= i1 or j0 >= j1:
            return 0
        ss = self.s_grid[i0:i1, None]
        vv = self.v_grid[None, j0:j1]
        inside = (ss - s0) ** 2 + (vv - v0) ** 2 <= r * r
        block = self.mask[i0:i1, j0:j1]
        before = int(block.sum())
        block &= ~inside
        return before - int(block.sum())

    def cut_rect(self, s_lo: float, s_hi: float, v_lo: float, v_hi: float) -> int:
        i0, i1 = self._span(s_lo, s_hi, 0)
        j0, j1 = self._span(v_lo, v_hi, 1)
        if i0 >= i1 or j0 >= j1:
            return 0
        ss = self.s_grid[i0:i1, None]
        vv = self.v_grid[None, j0:j1]
        inside = (ss >= s_lo) & (ss <= s_hi) & (vv >= v_lo) & (vv <= v_hi)
        block = self.mask[i0:i1, j0:j1]
        before = int(block.sum())
        block &= ~inside
        return before - int(block.sum())


def poisson_cavities(surfaces: list[GridSurface], ratio: float, max_radius: float,
                     rng: np.random.Generator, max_holes: int = 1_000_000) -> list[dict]:
    """Cut circular holes at Poisson-distributed centres until ``ratio`` of the cells are gone.

    Centres are uniform over the union of ``surfaces`` (by area); radius ~ U(0, max_radius).
    Returns the holes cut (surface index, s, v, radius) for edge noise and the sidecar.
    """
    total = sum(int(s.mask.sum()) for s in surfaces)
    target = ratio * total
    if ratio <= 0 or max_radius <= 0 or total == 0:
        return []
    areas = np.array([s.area for s in surfaces])
    p = areas / areas.sum()
    removed = 0
    holes = []
    batch = 256
    while removed < target and len(holes) < max_holes:
        which = rng.choice(len(surfaces), size=batch, p=p)
        u1 = rng.random(batch)
        u2 = rng.random(batch)
        rad = rng.random(batch) * max_radius
        for k in range(batch):
            surf = surfaces[which[k]]
            s0, v0 = u1[k] * surf.length_s, u2[k] * surf.length_v
            removed += surf.cut_disc(s0, v0, rad[k])
            holes.append({"surface": int(which[k]), "s": float(s0), "v": float(v0),
                          "radius": float(rad[k])})
            if removed >= target:
                break
    return holes
