"""The axis fit on the tunnels it used to refuse or be thrown by: a short, wide road tunnel whose
floor holds most of the points, a tunnel with one stray point hundreds of metres to 10,000 km
away, and an up direction given at any scale; planes, balls and scattered points are still not
tunnels."""
from __future__ import annotations

import numpy as np
import pytest

from tunnelclean.denoise.arrays import plan
from tunnelclean.geometry.axis import sample_range
from tunnelclean.errors import NotATunnelError
from tunnelclean.geometry.axis import fit_axis, near_bulk, up_vector
from tunnelclean.io import PointCloud, read, write

GEO = np.array([512000.0, 5402000.0, 200.0])


def _road(seed: int, shape: str = "box", n: int = 40_000, length: float = 5.5, width: float = 15.6,
          height: float = 6.0, floor: float = 0.6, roof: float = 0.15, blobs: float = 0.03):
    """A short wide road tunnel along +y (m): a flat pavement with ``floor`` of the points, walls
    (vertical, or bulging like the generator's road ellipse), a flat roof or none, and small
    noise blobs inside; georeferenced."""
    rng = np.random.default_rng(seed)
    nf, nr, nb = int(n * floor), int(n * roof), int(n * blobs)
    nw = n - nf - nr - nb
    y = lambda k: rng.uniform(0, length, k)                                    # noqa: E731
    pave = np.c_[rng.uniform(-width / 2, width / 2, nf), y(nf), np.zeros(nf)]
    top = np.c_[rng.uniform(-width / 2, width / 2, nr), y(nr), np.full(nr, height)]
    side = rng.choice([-1.0, 1.0], nw)
    z = rng.uniform(0, height, nw)
    if shape == "arch":          # a half ellipse from the pavement to the crown
        t = rng.uniform(0, np.pi, nw)
        walls = np.c_[width / 2 * np.cos(t), y(nw), height * np.sin(t)]
    elif shape == "ellipse":     # walls bulging out, as the generator's road-ellipse profile
        walls = np.c_[side * width / 2 * np.sqrt(1 - ((z - height / 2) / (0.9 * height)) ** 2),
                      y(nw), z]
    else:
        walls = np.c_[side * width / 2, y(nw), z]
    centres = rng.uniform([-width / 3, 0, 0], [width / 3, length, height / 2], (30, 3))
    blob = centres[rng.integers(0, 30, nb)] + rng.normal(0, 0.15, (nb, 3))
    xyz = np.r_[pave, top, walls, blob] + rng.normal(0, 0.005, (n, 3))
    return xyz + GEO


def _tube(n: int = 20_000, seed: int = 3):
    """A straight 8 m tube along +x (r 2.75 m) with a floor, georeferenced."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(0, 8, n)
    th = rng.uniform(-0.8 * np.pi, 0.8 * np.pi, n)
    r = 2.75 + rng.normal(0, 0.003, n)
    xyz = np.c_[s, r * np.cos(th), r * np.sin(th)]
    floor = rng.random(n) < 0.25
    xyz[floor, 1] = rng.uniform(-2.0, 2.0, floor.sum())
    xyz[floor, 2] = -2.0
    return xyz + GEO


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(float(np.dot(a, b)))))))


# --- a short wide road tunnel is a tunnel ------------------------------------------------------

@pytest.mark.parametrize("shape,roof", [("box", 0.15), ("box", 0.0), ("ellipse", 0.0),
                                        ("arch", 0.0)])
def test_short_wide_road_tunnel_dominated_by_its_floor_gets_its_axis(shape, roof):
    """5.5 m long, 15.6 m wide, 6 m high, 60 % of the points on the pavement: its longest
    extent runs across it, which sent the old fit to the floor's normals alone ("eigenvalues
    [0.003, 0.01, 0.988]")."""
    for seed in range(2):
        xyz = _road(seed, shape, roof=roof)
        cl = fit_axis(xyz)
        assert _angle_deg(cl.tangent[0], [0, 1, 0]) < 2.0
        assert cl.length == pytest.approx(5.5, abs=0.3)
        # the centre sits mid-width, inside the section
        mid = cl.frame_at(np.array([cl.length / 2]))[0][0] - GEO
        assert abs(mid[0]) < 0.5 and 0.0 < mid[2] < 6.0


def test_generators_short_road_tunnel_gets_its_axis():
    from conftest import nested
    from tunnelclean.synth import generate
    from tunnelclean_schemas.synth import SynthParams, load_preset

    p = load_preset("any")
    v = next(x for x in p.variants if x.name == "road-ellipse")
    sensor = next(x for x in p.sensors if x.name == "uniform")
    q = p.with_variant(v, sensor).model_copy(update={"length": 5.5})
    q = SynthParams.model_validate(nested(q.model_dump(), pose__yaw_deg=90.0,
                                          alignment__grade=0.0))
    t = generate(q, 1)
    assert np.mean(t.classification == 2) > 0.35        # floor-heavy, wider than long
    cl = fit_axis(t.xyz)
    assert _angle_deg(cl.tangent[0], [0, 1, 0]) < 2.0


@pytest.mark.parametrize("shape", ["plane", "ball", "scattered", "plane+clutter"])
def test_planes_balls_and_scattered_points_are_still_refused(shape):
    rng = np.random.default_rng(7)
    n = 20_000
    if shape == "plane":
        xyz = np.c_[rng.random((n, 2)) * 20, np.zeros(n)]
    elif shape == "ball":
        xyz = rng.normal(size=(n, 3))
        xyz *= 3 / np.linalg.norm(xyz, axis=1, keepdims=True)
    elif shape == "scattered":
        xyz = rng.random((n, 3)) * [20.0, 8.0, 6.0]
    else:                         # a floor with a few percent of random clutter above it
        xyz = np.c_[rng.random((n, 2)) * [6.0, 16.0], np.zeros(n)]
        k = n // 30
        xyz[:k] = rng.random((k, 3)) * [6.0, 16.0, 3.0]
    with pytest.raises(NotATunnelError, match="do not look like a tunnel's"):
        fit_axis(xyz + GEO)


@pytest.mark.parametrize("units", [1000.0, 100.0])
def test_a_cloud_in_millimetres_or_centimetres_is_refused_and_told_why(units):
    """A 5.5 m metro ring in mm (or cm) reads as a 5,500 (550) m section: refused at the axis,
    before thousands of tiles, with the units named (the guard blamed the model instead)."""
    xyz = _tube() - GEO
    with pytest.raises(NotATunnelError, match="millimetres or centimetres"):
        fit_axis(xyz * units + GEO)
    assert fit_axis(xyz * 4.0 + GEO).length > 20      # a 22 m wide cavern is still a tunnel


# --- far stray points --------------------------------------------------------------------------

@pytest.mark.parametrize("dist", [200.0, 1000.0, 1e7])
def test_one_far_stray_point_moves_neither_the_axis_nor_the_tile_plan(dist):
    xyz = _tube()
    far = xyz[0] + dist * np.array([0.6, 0.8, 0.0])
    dirty = np.r_[xyz, far[None]]
    assert near_bulk(dirty).sum() == len(xyz) and not near_bulk(dirty)[-1]
    ref, cl = fit_axis(xyz), fit_axis(dirty)
    assert _angle_deg(cl.tangent[0], ref.tangent[0]) < 0.01
    assert np.abs(cl.to_local(xyz) - ref.to_local(xyz)).max() < 1e-3
    assert abs(cl.length - ref.length) < 1e-3
    tiles = plan(*sample_range(cl, dirty), 40.0, 2.0)
    assert len(tiles) == len(plan(*sample_range(ref, xyz), 40.0, 2.0)) == 1
    assert len(plan(*sample_range(cl, dirty), 3.0, 0.5)) <= 3


def test_only_a_few_points_beyond_an_empty_gap_are_strays():
    rng = np.random.default_rng(5)
    xyz = _tube()
    # a handful of strays 300 m off: cut; a second scanned stretch (5 %) 100 m on: data
    strays = xyz[:5] + [0.0, 300.0, 0.0] + rng.normal(0, 1.0, (5, 3))
    assert near_bulk(np.r_[xyz, strays]).sum() == len(xyz)
    second = xyz[:1000] + [100.0, 0.0, 0.0]
    assert near_bulk(np.r_[xyz, second]).all()
    assert near_bulk(np.r_[xyz, second, strays]).sum() == len(xyz) + 1000
    # one scanner station at a 100 m tunnel's end: density falls off with range, no gap
    s = 1.0 / rng.uniform(0.01, 1.0, 60_000)
    th = rng.uniform(-0.8 * np.pi, 0.8 * np.pi, len(s))
    skewed = np.c_[s, 2.75 * np.cos(th), 2.75 * np.sin(th)] + GEO
    assert near_bulk(skewed).all()
    assert fit_axis(skewed).length > 90.0        # (its ends are the 0.05 and 99.95 % chainages)


def test_a_far_stray_point_is_a_voxel_of_its_own():
    from tunnelclean.denoise.arrays import voxelize_tile

    xyz = _tube()
    far = xyz[0] + 1e7 * np.ones(3) / np.sqrt(3.0)
    origin = np.floor(xyz.min(axis=0))
    ref = voxelize_tile(xyz, 0.01, origin)
    g = voxelize_tile(np.r_[xyz, far[None]], 0.01, origin)     # keys overflowed
    assert len(g) == len(ref) + 1 and g.index[-1] == len(xyz) and g.inverse[-1] == len(ref)
    assert np.array_equal(g.index[:-1], ref.index) and np.array_equal(g.inverse[:-1], ref.inverse)


def test_denoise_labels_a_far_stray_point_noise_in_memory_and_streamed(tmp_path):
    """The in-memory run crashed on a tile planned through empty space; the streamed run at
    10,000 km planned 203,327 tiles, and a voxel grid spanning 10,000 km overflows its keys.
    The default model, one tile each."""
    from tunnelclean.denoise import denoise
    from tunnelclean_schemas.denoise import DenoiseParams

    xyz = _tube(12_000)
    for dist, stream, suffix in ((200.0, "no", ".laz"), (1e7, "yes", ".npz")):
        far = xyz[0] + dist * np.ones(3) / np.sqrt(3.0)
        inp = write(tmp_path / f"far{dist:g}{suffix}", PointCloud(xyz=np.r_[xyz, far[None]]))
        s = denoise(DenoiseParams(input=inp, out=tmp_path / f"o{dist:g}", stream=stream))
        assert len(s["tiles"]) == 1 and s["points"] == len(xyz) + 1
        codes = np.asarray(read(tmp_path / f"o{dist:g}" / s["outputs"]["labelled"])
                           .attributes["classification"])
        assert codes[-1] == 7                      # the stray point is noise
        assert (codes[:-1] != 7).mean() > 0.95     # and the tube is not


def test_a_tile_left_empty_by_a_gap_in_the_scan_is_no_crash_and_routes_agree(tmp_path):
    """Two 8 m stretches 120 m apart: the tile between them holds no point (the in-memory run
    handed it to the network, which failed on an empty array)."""
    from tunnelclean.denoise import denoise
    from tunnelclean_schemas.denoise import DenoiseParams

    xyz = _tube(12_000)
    xyz[::2, 0] += 128.0
    inp = write(tmp_path / "gap.laz", PointCloud(xyz=xyz))
    codes = {}
    for stream in ("no", "yes"):
        s = denoise(DenoiseParams(input=inp, out=tmp_path / stream, stream=stream))
        assert len(s["tiles"]) == 3                # the middle one empty
        codes[stream] = np.asarray(read(tmp_path / stream / s["outputs"]["labelled"])
                                   .attributes["classification"])
    assert np.array_equal(codes["no"], codes["yes"]) and (codes["no"] != 7).mean() > 0.95


# --- the up direction at any scale -------------------------------------------------------------

def test_up_is_normalised_before_it_is_judged():
    from tunnelclean.geometry.up import up_axis_vector
    from tunnelclean_schemas.denoise import DenoiseParams

    assert np.allclose(up_vector("0,0,1e200"), [0, 0, 1])      # overflowed to a zero vector
    assert np.allclose(up_vector("0,0,1e-10"), [0, 0, 1])      # was refused
    assert np.allclose(up_vector("1e-300,0,1e-300"), [2 ** -0.5, 0, 2 ** -0.5])
    assert np.allclose(up_vector("0,1e308,1e308"), [0, 2 ** -0.5, 2 ** -0.5])
    assert np.allclose(up_axis_vector([0.0, -3e-12, 0.0]), [0, -1, 0])
    for bad in ("nan,0,1", "0,inf,0", "0,0,-inf", "0,0,1e400", "0,0,0", "-0,0,0", "1,2",
                "1,2,3,4"):
        with pytest.raises(ValueError, match=r"up axis .*need three finite numbers") as e:
            up_vector(bad)
        assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="up axis"):
        DenoiseParams(input="x.laz", out="o", up="0,0,nan")
    assert DenoiseParams(input="x.laz", out="o", up="0,0,1e-10").up == "0,0,1e-10"


def test_axis_with_a_huge_or_tiny_up_is_the_z_up_axis():
    xyz = _tube()
    ref = fit_axis(xyz)
    for up in ("0,0,1e200", "0,0,1e-10"):
        cl = fit_axis(xyz, up=up)
        assert np.abs(cl.to_local(xyz) - ref.to_local(xyz)).max() < 1e-9


@pytest.mark.parametrize("up", ["nan,0,1", "0,0,0", "inf,0,0"])
def test_a_non_finite_or_zero_up_is_one_line_and_exit_2(tmp_path, up):
    from typer.testing import CliRunner

    from tunnelclean_cli import app

    inp = write(tmp_path / "t.laz", PointCloud(xyz=_tube(2000)))
    res = CliRunner().invoke(app, ["denoise", str(inp), "--out", str(tmp_path / "o"),
                                   "--up", up])
    assert res.exit_code == 2, res.output
    assert "up axis" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()
