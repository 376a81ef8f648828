"""The tile plan along the axis: cores that partition the tunnel without slivers."""
from __future__ import annotations

import numpy as np
import pytest

from tunnelclean.geometry.tiling import core_tile, plan_tiles, tile_members


@pytest.mark.parametrize("s_min,s_max,length", [(0.0, 123.5, 40.0), (-7.0, 13.0, 40.0),
                                                (5.0, 85.0, 40.0), (0.0, 101.0, 40.0),
                                                (0.0, 59.0, 40.0)])
def test_tile_cores_partition_the_tunnel_without_slivers(s_min, s_max, length):
    tiles = plan_tiles(s_min, s_max, length, margin=2.0)
    assert tiles[0].s0 == s_min and tiles[-1].s1 == s_max
    for a, b in zip(tiles, tiles[1:]):
        assert a.s1 == b.s0                                   # no gap, no overlap
    cores = [t.s1 - t.s0 for t in tiles]
    assert min(cores) >= 0.5 * length or len(tiles) == 1     # a short remainder is absorbed
    assert max(cores) < 1.5 * length + 1e-9
    s = np.linspace(s_min - 3, s_max + 3, 5001)
    owner = core_tile(s, tiles)
    assert owner.min() == 0 and owner.max() == len(tiles) - 1
    for t in tiles:
        inside = (s >= t.s0) & (s < t.s1)
        assert np.all(owner[inside] == t.index)
        seen = tile_members(s, t, first=t.index == 0, last=t.index == len(tiles) - 1)
        assert np.all(seen[owner == t.index])                 # a tile sees its whole core ...
        assert not np.any(seen & (s < t.lo) & (t.index > 0))   # ... and margins, not beyond
        assert not np.any(seen & (s >= t.hi) & (t.index < len(tiles) - 1))


def test_tile_plan_refuses_a_non_positive_length():
    with pytest.raises(ValueError, match="positive"):
        plan_tiles(0, 10, 0.0)
