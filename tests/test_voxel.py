"""Voxel grid: against a brute-force reference; the inverse index maps labels back exactly."""
from __future__ import annotations

import numpy as np
import pytest

from tunnelclean.geometry.voxel import voxel_downsample


def brute_force(xyz, size):
    """Reference: dict of voxels, centroid, nearest real point (lowest index on ties)."""
    origin = xyz.min(axis=0)
    cells = {}
    for i, p in enumerate(xyz):
        key = tuple(np.floor((p - origin) / size).astype(int))
        cells.setdefault(key, []).append(i)
    rep = {}
    for key, idx in cells.items():
        pts = xyz[idx]
        c = pts.mean(axis=0)
        d = ((pts - c) ** 2).sum(axis=1)
        rep[key] = idx[int(np.flatnonzero(d <= d.min() + 1e-12 * size * size)[0])]
    return cells, rep


@pytest.mark.parametrize("size", [0.05, 0.2, 1.0])
def test_matches_brute_force(rng, size):
    xyz = rng.random((3000, 3)) * [4, 2, 1] + [5e5, 5e6, 100]
    g = voxel_downsample(xyz, size)
    cells, rep = brute_force(xyz, size)
    assert len(g) == len(cells)
    assert sorted(g.index.tolist()) == sorted(rep.values())
    # every point's voxel holds exactly the points of its brute-force cell
    for v, members in enumerate(np.split(np.argsort(g.inverse, kind="stable"),
                                         np.cumsum(g.counts)[:-1])):
        assert g.index[v] in members
        key = tuple(np.floor((xyz[members[0]] - xyz.min(0)) / size).astype(int))
        assert sorted(members.tolist()) == cells[key]
        assert rep[key] == g.index[v]


def test_representative_is_a_real_point_and_labels_map_back(rng):
    xyz = rng.normal(size=(5000, 3))
    g = voxel_downsample(xyz, 0.3)
    assert np.all(g.inverse[g.index] == np.arange(len(g)))        # rep belongs to its own voxel
    labels = np.arange(len(g)) * 7
    per_point = g.to_points(labels)
    assert per_point.shape == (5000,)
    assert np.all(per_point[g.index] == labels)
    assert g.counts.sum() == 5000 and np.all(g.counts >= 1)


def test_ties_go_to_lowest_index(rng):
    xyz = np.array([[0.1, 0.1, 0.1], [0.1, 0.1, 0.1], [0.9, 0.9, 0.9]])
    assert voxel_downsample(xyz, 1.0).index.tolist() == [0]
    # a 2-point voxel: both are equidistant from the centroid whatever the rounding
    pair = np.array([[0.3, 0.2, 0.7], [0.6, 0.1, 0.2]])
    assert voxel_downsample(pair, 1.0).index.tolist() == [0]
    assert voxel_downsample(pair[::-1], 1.0).index.tolist() == [0]


def test_input_order_changes_nothing_but_ties(rng):
    pts = rng.random((2000, 3))
    perm = rng.permutation(2000)
    a = voxel_downsample(pts, 0.1)
    b = voxel_downsample(pts[perm], 0.1)
    assert np.array_equal(a.counts, b.counts)            # same voxels, same numbering
    assert np.array_equal(a.inverse[perm], b.inverse)
    for g, p in ((a, pts), (b, pts[perm])):
        cen = np.stack([np.bincount(g.inverse, weights=p[:, k]) / g.counts for k in range(3)], 1)
        d = ((p - cen[g.inverse]) ** 2).sum(1)
        dmin = np.full(len(g), np.inf)
        np.minimum.at(dmin, g.inverse, d)
        assert np.allclose(d[g.index], dmin, atol=1e-12)


def test_invalid_size_and_empty():
    with pytest.raises(ValueError):
        voxel_downsample(np.zeros((3, 3)), 0.0)
    assert len(voxel_downsample(np.zeros((0, 3)), 0.1)) == 0
