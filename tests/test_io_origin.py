"""The one float32-origin rule of tunnelclean.io (io.common.float32_origin / to_local): every
reader stores float32 coordinates against the same local origin and keeps millimetres on
georeferenced (UTM-sized) coordinates."""
from __future__ import annotations

import numpy as np
import pytest

import tunnelclean.io as tio
from tunnelclean.io.common import float32_origin, to_local

#: A tunnel in UTM coordinates (metres), far from the coordinate origin.
UTM = np.array([512345.0, 5402345.0, 210.0])


def _utm_points(rng, n=5000):
    """Points over 150 m of tunnel at UTM coordinates, on a 0.1 mm grid."""
    xyz = UTM + rng.uniform([-3.7, -4.2, -3.1], [150.3, 4.9, 3.3], size=(n, 3))
    return np.round(xyz, 4)


def test_float32_offsets_keep_millimetres_on_georeferenced_coordinates(rng):
    world = _utm_points(rng)
    xyz, origin = to_local(world, np.float32)
    assert xyz.dtype == np.float32 and origin.dtype == np.float64
    # the origin: the minimum corner in whole metres, so every offset is within the extent
    assert np.array_equal(origin, np.floor(world.min(axis=0)))
    assert np.array_equal(origin, float32_origin(world))
    assert xyz.min() >= 0 and np.all(xyz.max(axis=0) < np.ptp(world, axis=0) + 1)
    assert np.abs(xyz.astype(np.float64) + origin - world).max() < 1e-5     # 0.01 mm
    # storing the world coordinates themselves as float32 loses whole decimetres
    assert np.abs(world.astype(np.float32).astype(np.float64) - world).max() > 0.1


def test_float32_origin_of_a_corner_equals_that_of_its_points(rng):
    world = _utm_points(rng, 100)
    assert np.array_equal(float32_origin(world.min(axis=0)), float32_origin(world))
    assert np.array_equal(float32_origin([-0.5, 2.0, 3.999]), [-1.0, 2.0, 3.0])


def test_float64_keeps_the_frame_and_an_explicit_origin_is_honoured(rng):
    world = _utm_points(rng, 100)
    same, zero = to_local(world)
    assert same is world and np.array_equal(zero, np.zeros(3))       # no copy, nothing moves
    at = UTM + [10.0, 0.0, 0.0]
    for dtype in (np.float32, np.float64):
        xyz, origin = to_local(world, dtype, at)
        assert xyz.dtype == dtype and np.array_equal(origin, at)
        assert np.abs(xyz.astype(np.float64) + origin - world).max() < 1e-5


def test_coordinates_relative_to_a_recorded_origin(rng):
    """``base``: coordinates a file stores relative to its own recorded origin (NPZ, Parquet)
    reach the same float32 frame as world coordinates do."""
    world = _utm_points(rng, 500)
    base = np.floor(world.min(axis=0)) - [3.0, 7.0, 1.0]
    rel = world - base
    kept, origin = to_local(rel, np.float64, base=base)
    assert kept is rel and np.array_equal(origin, base)
    a, oa = to_local(rel, np.float32, base=base)
    b, ob = to_local(world, np.float32)
    assert np.array_equal(oa, ob)
    assert np.abs(a.astype(np.float64) - b.astype(np.float64)).max() < 1e-5


@pytest.mark.parametrize("suffix", [".laz", ".xyz", ".ply", ".npz", ".parquet"])
def test_every_reader_uses_the_one_origin(tmp_path, rng, suffix):
    world = _utm_points(rng, 2000)
    path = tio.write(tmp_path / f"utm{suffix}", tio.PointCloud(xyz=world))
    full = tio.read(path)
    c32 = tio.read(path, dtype=np.float32)
    assert c32.xyz.dtype == np.float32
    assert np.array_equal(c32.origin, float32_origin(full.world))
    assert np.abs(c32.world - full.world).max() < 1e-4
    assert np.abs(full.world - world).max() <= 1e-3       # LAS stores millimetres
    # a requested origin is the frame of the result, in every format
    at = UTM + [20.0, -1.0, 0.5]
    for dtype in (np.float32, np.float64):
        c = tio.read(path, dtype=dtype, origin=at)
        assert c.xyz.dtype == dtype and np.array_equal(c.origin, at)
        assert np.abs(c.world - full.world).max() < 1e-4
