"""Clouds whose up axis is not +z (``--up``): many photogrammetry and mesh exports are y-up, and a
scanner's own frame may be anything. The axis fit, denoise and sections give the same result on
a rotated copy told its up as on the original."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tunnelclean.geometry.axis import Centreline, fit_axis, up_vector
from tunnelclean.io import PointCloud, read, write

#: (x, y, z) -> (y, z, x): a permutation, so voxel grids and nearest points are the same cells
#: and points as the original's; the original's up (+z) becomes +y
PERMUTE = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def tunnel_and_copy(tmp_path_factory):
    from tunnelclean_schemas.synth import SynthesizeParams
    from tunnelclean.synth.batch import synthesize_local

    root = tmp_path_factory.mktemp("up")
    m = synthesize_local(SynthesizeParams(
        preset="wuxi", n=1, out=root / "z", seed=4, workers=1,
        overrides={"length": 12.0, "resolution": 0.05, "density.mode": "uniform",
                   "alignment.horizontal_radius": 250.0}))
    original = root / "z" / m["samples"][0]["laz"]
    c = read(original)
    copy = root / "y-up.laz"
    write(copy, PointCloud(xyz=c.world @ PERMUTE.T,
                           attributes={"classification": c.attributes["classification"]}))
    return original, copy


def test_up_vector_names_and_numbers():
    assert np.allclose(up_vector("y"), [0, 1, 0]) and np.allclose(up_vector("-Z"), [0, 0, -1])
    assert np.allclose(up_vector("0, 2, 0"), [0, 1, 0]) and np.allclose(up_vector(None), [0, 0, 1])
    for bad in ("w", "1,2", "0,0,0", "nan,0,1"):
        with pytest.raises(ValueError, match="up axis"):
            up_vector(bad)


@pytest.mark.parametrize("curved", [False, True])
def test_axis_of_a_rotated_cloud_told_its_up_is_the_originals_frame(tunnel_and_copy, curved):
    original, _ = tunnel_and_copy
    xyz = read(original).world
    ref = fit_axis(xyz, curved=curved)
    # 35 degrees about the tunnel's own axis (no permutation): the axis stays horizontal, only
    # the sections roll, which nothing but the up axis can tell
    d = ref.tangent[0]
    k = np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])
    a = np.radians(35.0)
    rot = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
    cl = fit_axis(xyz @ rot.T, curved=curved, up=rot @ [0.0, 0.0, 1.0])
    assert np.abs(cl.to_local(xyz @ rot.T) - ref.to_local(xyz)).max() < 1e-4      # 0.1 mm
    back = Centreline.from_dict(json.loads(json.dumps(cl.to_dict())))     # centreline.json
    assert np.abs(back.to_local(xyz @ rot.T) - ref.to_local(xyz)).max() < 1e-4
    # told nothing, the section frame of the rotated cloud is tilted: its up is not the tunnel's
    wrong = fit_axis(xyz @ rot.T, curved=curved)
    assert np.abs(wrong.to_local(xyz @ rot.T)[:, 2] - ref.to_local(xyz)[:, 2]).max() > 0.5


def test_denoise_of_a_y_up_copy_is_as_good_as_of_the_original(tunnel_and_copy, tmp_path):
    """Same lining IoU against the truth (the copy's slabs and voxels differ a little: its
    coordinates are rounded to other LAS offsets, its chainage may run the other way)."""
    from tunnelclean.denoise import denoise
    from tunnelclean_schemas.denoise import DenoiseParams

    original, copy = tunnel_and_copy
    truth = np.asarray(read(original).attributes["classification"]) == 64
    iou = {}
    for name, path, up in (("z", original, "z"), ("y", copy, "y")):
        s = denoise(DenoiseParams(input=path, out=tmp_path / name, up=up))
        assert s["qa"]["status"] == "ok"
        lining = np.asarray(read(tmp_path / name / s["outputs"]["labelled"])
                            .attributes["classification"]) == 64
        iou[name] = (lining & truth).sum() / (lining | truth).sum()
    assert iou["z"] > 0.9 and abs(iou["y"] - iou["z"]) < 0.01, iou
    # not told, the copy's sections are rolled a quarter turn: the floor is on a wall and the
    # lowest lining is taken for the floor; the guard sees a wall flatter than the bottom
    s = denoise(DenoiseParams(input=copy, out=tmp_path / "no-up"))
    assert s["qa"]["status"] == "suspect"
    assert any("--up" in r for r in s["qa"]["reasons"]), s["qa"]["reasons"]
    lining = np.asarray(read(tmp_path / "no-up" / s["outputs"]["labelled"])
                        .attributes["classification"]) == 64
    iou["no-up"] = (lining & truth).sum() / (lining | truth).sum()
    print("lining IoU:", {k: round(float(v), 3) for k, v in iou.items()}, "guard told nothing:",
          s["qa"]["status"])
    assert iou["no-up"] < iou["y"] - 0.2


def test_sections_of_a_y_up_copy_measure_the_same_rings(tunnel_and_copy, tmp_path):
    import pandas as pd

    from tunnelclean.section_tables import run_sections
    from tunnelclean_schemas.sections import SectionsParams

    original, copy = tunnel_and_copy
    tabs = {}
    for name, path, up in (("z", original, "z"), ("y", copy, "y")):
        run_sections(SectionsParams(input=path, out=tmp_path / name, up=up, spacing=2.0,
                                    lining_only=True, lining_codes=[64]))
        tabs[name] = pd.read_parquet(tmp_path / name / "sections.parquet")
    z, y = tabs["z"], tabs["y"]
    assert abs(len(z) - len(y)) <= 1 and len(z) > 3
    # the copy's chainage may run the other way, so stations sit elsewhere: compare the rings
    assert abs(z["r"].median() - y["r"].median()) < 5e-4
    assert abs(z["y_c"].median() - y["y_c"].median()) < 1e-3          # up in the section frame
    assert (y["status"] == "ok").mean() == pytest.approx((z["status"] == "ok").mean(), abs=0.2)


def test_a_bad_up_axis_is_one_line_and_exit_2(tunnel_and_copy, tmp_path):
    from typer.testing import CliRunner

    from tunnelclean_cli import app

    res = CliRunner().invoke(app, ["denoise", str(tunnel_and_copy[0]), "--out",
                                   str(tmp_path / "o"), "--up", "sideways"])
    assert res.exit_code == 2
    assert "up axis 'sideways'" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


def test_sections_warn_when_the_axis_climbs_like_a_wrong_up(tmp_path):
    """A y-up scan of a tunnel running 15 degrees off the x axis, read as z-up, has an axis that
    climbs 15 degrees: sections says so and names --up (told --up y, or for the z-up scan, no
    warning); its angles would otherwise turn without a sign."""
    from tunnelclean.section_tables import run_sections
    from tunnelclean_schemas.sections import SectionsParams

    rng = np.random.default_rng(5)
    n = 40_000
    s, th = rng.uniform(0, 16, n), rng.uniform(-0.3 * np.pi, 1.3 * np.pi, n)   # open below
    local = np.c_[s, 2.75 * np.cos(th), 2.75 * np.sin(th)]        # along x, z up
    a = np.radians(15.0)
    yaw = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    z_up = local @ yaw.T
    y_up = z_up[:, [0, 2, 1]] * [1, 1, -1]                           # y up, right-handed
    out = {}
    for name, xyz, up in (("z", z_up, "z"), ("y", y_up, "z"), ("y-told", y_up, "y")):
        path = write(tmp_path / f"{name}.laz", PointCloud(xyz=xyz + [500.0, 800.0, 50.0]))
        out[name] = run_sections(SectionsParams(input=path, out=tmp_path / f"o-{name}", up=up,
                                                spacing=4.0))
    assert "warnings" not in out["z"] and "warnings" not in out["y-told"]
    (w,) = out["y"]["warnings"]
    assert "climbs 15 degrees" in w and "--up" in w


def test_sections_warn_when_a_lining_only_cloud_opens_sideways(tmp_path):
    """A y-up lining-only scan of a level tunnel along x, read as z-up: the axis does not climb,
    but every section opens sideways where a lining opens at its invert. sections --lining-only
    says so and names --up; told --up y, or for the z-up scan, or a closed ring that cannot
    tell, nothing."""
    from tunnelclean.section_tables import run_sections
    from tunnelclean_schemas.sections import SectionsParams

    rng = np.random.default_rng(6)
    n = 150_000                                  # about 900 points in each section's slab
    s = rng.uniform(0, 16, n)
    out = {}
    for name, lo, hi, to_y, up in (("z", -0.3, 1.3, False, "z"), ("y", -0.3, 1.3, True, "z"),
                                   ("y-told", -0.3, 1.3, True, "y"), ("ring", -1.0, 1.0, True, "z")):
        th = rng.uniform(lo * np.pi, hi * np.pi, n)
        xyz = np.c_[s, 2.75 * np.cos(th), 2.75 * np.sin(th)]        # along x, z up, opens below
        if to_y:
            xyz = xyz[:, [0, 2, 1]] * [1, 1, -1]                     # y up, right-handed
        path = write(tmp_path / f"{name}.laz", PointCloud(
            xyz=xyz + [500.0, 800.0, 50.0], attributes={"classification": np.full(n, 64, np.uint8)}))
        out[name] = run_sections(SectionsParams(input=path, out=tmp_path / f"o-{name}", up=up,
                                                spacing=4.0, lining_only=True, lining_codes=[64]))
    assert all("warnings" not in out[k] for k in ("z", "y-told", "ring")), out
    (w,) = out["y"]["warnings"]
    assert "sections open sideways" in w and "--up" in w and "climbs" not in w


@pytest.mark.parametrize("case", ["sparse ring", "walkway band"])
def test_no_sideways_warning_for_a_sparse_ring_or_a_band_hidden_on_a_wall(tmp_path, case):
    """A correctly oriented lining-only cloud must not be told its up is wrong: a closed ring of
    about 75 points per section (random gaps, not openings) or a dense one whose wall misses a
    55-degree band (a walkway or cable tray classed as other)."""
    from tunnelclean.section_tables import run_sections
    from tunnelclean_schemas.sections import SectionsParams

    rng = np.random.default_rng(7)
    n = 12_000 if case == "sparse ring" else 150_000      # 75 or about 900 per slab
    s, th = rng.uniform(0, 16, n), rng.uniform(-np.pi, np.pi, n)
    if case == "walkway band":
        keep = ~((th > np.radians(-45)) & (th < np.radians(10)))
        s, th = s[keep], th[keep]
    xyz = np.c_[s, 2.75 * np.cos(th), 2.75 * np.sin(th)]
    path = write(tmp_path / "z.laz", PointCloud(
        xyz=xyz + [500.0, 800.0, 50.0], attributes={"classification": np.full(len(s), 64, np.uint8)}))
    res = run_sections(SectionsParams(input=path, out=tmp_path / "o", spacing=1.0,
                                      lining_only=True, lining_codes=[64]))
    assert "warnings" not in res, res["warnings"]
