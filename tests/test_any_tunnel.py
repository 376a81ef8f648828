"""Tunnels of any kind: profile families, sensor models, the mixed `any` preset, the size- and
shape-independent patch features, the axis of line scans, and the run guard."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import nested
from tunnelclean.denoise.qa import QAThresholds, SurfaceCheck, training_shares
from tunnelclean.geometry.axis import fit_axis
from tunnelclean.geometry.tiling import plan_tiles
from tunnelclean.labels import get_scheme
from tunnelclean.model.patches import SECTION_REF, section_envelope
from tunnelclean.synth import generate
from tunnelclean.synth.alignment import Alignment
from tunnelclean.synth.profile import Profile, multicentre_arcs
from tunnelclean_schemas.classes import COMPONENTS
from tunnelclean_schemas.synth import SynthParams, load_preset


def _params(**kw) -> SynthParams:
    base = {"name": "t", "scheme": "full", "length": 6.0, "resolution": 0.03, "roughness": 0.0,
            "profile": {"kind": "circle", "radius": 2.75, "pavement_z": -2.0},
            "cavities": {"ratio_lining": 0.0, "ratio_pavement": 0.0},
            "noise": {"ratio_lining": 0.0, "ratio_pavement": 0.0},
            "pose": {"yaw_deg": 0.0}}
    return SynthParams.model_validate(nested(base, **kw))


def _local(t):
    """Sample points in the true tunnel frame (s, x, z)."""
    rec = t.truth["recipe"]
    al = Alignment(length=rec["length"], radius=rec["alignment"]["horizontal_radius"],
                   grade=rec["alignment"]["grade"], yaw=np.radians(rec["pose"]["yaw_deg"]),
                   offset=tuple(rec["pose"]["offset"]))
    c, tt, n, u = al.frame(np.array([0.0]))
    d = t.xyz - c[0]
    return np.stack([d @ tt[0], d @ n[0], d @ u[0]], 1)


@pytest.mark.parametrize("upper,foot", [([(1.0, 45.0)], None),
                                        ([(1.0, 40.0), (0.8, 20.0)], None),
                                        ([(1.0, 40.0), (0.8, 20.0)], (0.25, 35.0))])
def test_multicentre_profile_is_tangent_continuous_with_its_half_width(upper, foot):
    arcs, pav = multicentre_arcs(5.0, upper, 0.6, 15.0, foot, 0.2)
    assert len(arcs) == 2 * (len(upper) + 1 + (foot is not None)) - 1
    for (cx0, cz0, r0, _, e0), (cx1, cz1, r1, s1, _) in zip(arcs[:-1], arcs[1:]):
        p0 = np.array([cx0 + r0 * np.cos(np.radians(e0)), cz0 + r0 * np.sin(np.radians(e0))])
        p1 = np.array([cx1 + r1 * np.cos(np.radians(s1)), cz1 + r1 * np.sin(np.radians(s1))])
        assert np.allclose(p0, p1, atol=1e-9)          # arcs meet ...
        assert e0 == pytest.approx(s1, abs=1e-9)       # ... with one tangent direction
    prof = Profile.build("multicentre", {"half_width": 5.0, "upper": upper, "wall_ratio": 0.6,
                                         "below_springline_deg": 15.0, "foot": foot,
                                         "pavement_frac": 0.2}, pav, None)
    xz = np.concatenate([p.xz for p in prof.pieces])
    assert xz[:, 0].max() == pytest.approx(5.0, abs=1e-3)
    assert xz[:, 0].min() == pytest.approx(-5.0, abs=1e-3)
    assert abs(xz[np.argmax(xz[:, 0]), 1]) < 0.01       # widest at the springline z = 0
    assert xz[:, 1].min() == pytest.approx(pav, abs=1e-9)


@pytest.mark.parametrize("kind,dims,half", [
    ("box", {"half_width": 4.0, "box_height": 5.0, "corner_ratio": 0.2}, 4.0),
    ("multicentre", {"half_width": 6.0, "n_arcs": 5, "invert": True}, 6.0),
    ("horseshoe", {"width": 10.0, "height": 7.5}, 5.0),
])
def test_profile_families_generate_lining_on_their_profile(kind, dims, half):
    t = generate(_params(profile={"kind": kind, **dims}), 3)
    loc = _local(t)
    lin = t.component == COMPONENTS["lining"]
    assert np.abs(loc[lin, 1]).max() == pytest.approx(half, abs=0.03)
    # the pavement is flat and lies below every lining point
    pav = t.component == COMPONENTS["pavement"]
    assert pav.sum() > 1000 and np.ptp(loc[pav, 2]) < 0.02
    assert loc[pav, 2].mean() <= loc[lin, 2].min() + 0.02


def test_box_has_flat_walls_and_roof():
    t = generate(_params(profile={"kind": "box", "half_width": 3.0, "box_height": 4.0,
                                  "corner_ratio": 0.1}), 1)
    loc = _local(t)[t.component == COMPONENTS["lining"]]
    wall = np.abs(loc[:, 2]) < 1.0                  # mid-height: vertical walls at |x| = 3
    assert np.allclose(np.abs(loc[wall, 1]), 3.0, atol=1e-6)
    roof = np.abs(loc[:, 1]) < 2.0
    assert np.allclose(loc[roof, 2], 2.0, atol=1e-6)


def test_profile_scanner_measures_cross_sections_at_its_spacing():
    t = generate(_params(resolution=0.01, density={"mode": "profile", "profile_spacing": 0.5}), 2)
    s = _local(t)[t.component == COMPONENTS["lining"], 0]
    gaps = np.diff(np.unique(np.round(s, 2)))
    big = gaps[gaps > 0.1]
    assert np.allclose(big, 0.5, atol=0.03)          # a measured line every 0.5 m, nothing between
    assert len(big) >= 10


def test_mobile_scanner_lines_are_helical():
    t = generate(_params(resolution=0.01, density={"mode": "mls", "mls_pitch": 0.2}), 2)
    loc = _local(t)[t.component == COMPONENTS["lining"]]
    th = np.arctan2(loc[:, 2], loc[:, 1])
    phase = np.mod(loc[:, 0] / 0.2 - th / (2 * np.pi), 1.0)
    # every point sits on one helix phase (within a grid step) ...
    spread = np.mod(phase - np.median(phase) + 0.5, 1.0) - 0.5
    assert np.abs(spread).max() < 0.1
    # ... so the chainage phase of the line advances with the angle (a quarter turn: pitch / 4)
    side = np.mod(loc[np.abs(th) < 0.05, 0], 0.2)
    top = np.mod(loc[np.abs(th - np.pi / 2) < 0.05, 0], 0.2)
    shift = np.mod(np.median(top) - np.median(side), 0.2)
    assert shift == pytest.approx(0.05, abs=0.015)


def test_scanner_incidence_thins_grazing_surface():
    base = {"density": {"mode": "scanner", "scanner_spacing": 40.0, "reference_range": 3.0,
                        "min_keep": 0.0}, "length": 20.0}
    flat = generate(_params(**base), 4)
    inc = generate(_params(**nested(base, density__incidence_power=2.0)), 4)
    s_f = _local(flat)[flat.component == COMPONENTS["lining"], 0]
    s_i = _local(inc)[inc.component == COMPONENTS["lining"], 0]
    assert len(s_i) < len(s_f)
    # far from the station the rays graze the lining: fewer points kept there than near it
    near_f, near_i = np.histogram(s_f, 4)[0], np.histogram(s_i, 4)[0]
    assert (near_i / near_f).max() > 1.5 * (near_i / near_f).min()


def test_rock_roughness_moves_the_lining_off_the_profile():
    smooth = generate(_params(), 7)
    rough = generate(_params(rock={"amplitude": 0.04, "scale": 1.0}), 7)
    r_s = np.hypot(*_local(smooth)[smooth.component == 0][:, 1:].T)
    r_r = np.hypot(*_local(rough)[rough.component == 0][:, 1:].T)
    assert np.std(r_s - 2.75) < 1e-4
    assert np.std(r_r - 2.75) == pytest.approx(0.04, rel=0.35)


def test_rock_octaves_add_short_wavelength_roughness_at_the_same_std():
    """Drill-and-blast overbreak: more octaves keep the surface's standard deviation but make
    neighbouring points along the profile differ more (short-wavelength bumps)."""
    def radii(octaves):
        t = generate(_params(resolution=0.02, rock={"amplitude": 0.05, "scale": 2.0,
                                                     "octaves": octaves}), 11)
        loc = _local(t)[t.component == 0]
        ring = np.abs(loc[:, 0] - 3.0) < 0.011          # one row of points across the profile
        ang = np.arctan2(loc[ring, 2], loc[ring, 1])
        order = np.argsort(ang)
        return np.hypot(loc[ring, 1], loc[ring, 2])[order] - 2.75

    one, three = radii(1), radii(3)
    assert np.std(three) == pytest.approx(0.05, rel=0.4)
    assert np.std(one) == pytest.approx(0.05, rel=0.4)
    step = lambda r: np.median(np.abs(np.diff(r)))     # noqa: E731
    assert step(three) > 1.5 * step(one)


def test_railway_and_road_clutter_hang_under_the_roof():
    t = generate(_params(ancillary={"catenary": {"enabled": True, "drop": 0.6},
                                    "hanging": {"enabled": True, "per_100m": 60.0}}), 5)
    loc = _local(t)
    cable, box = t.component == COMPONENTS["cable"], t.component == COMPONENTS["box"]
    assert cable.sum() > 100 and box.sum() > 100
    assert np.all(np.abs(loc[cable, 1]) < 1.0)          # above the track
    assert loc[cable, 2].min() > 2.75 - 0.6 - 0.05    # contact wire 0.6 m below the crown
    assert np.hypot(loc[box, 1], loc[box, 2]).max() < 2.75


def test_any_preset_draws_every_kind_and_sensor_reproducibly():
    p = load_preset("any")
    names = {v.name for v in p.variants}
    assert {"metro-circle", "horseshoe-double-track", "natm-3arc", "natm-5arc-invert", "box",
            "utility"} <= names
    assert {s.name for s in p.sensors} >= {"tls", "mls", "profile", "uav"}
    from tunnelclean.synth.generator import pick_variant

    drawn = {pick_variant(p, np.random.default_rng(i))[1] for i in range(200)}
    assert {d.split("/")[0] for d in drawn} == names
    small = p.model_copy(update={"length": 3.0, "resolution": 0.05})
    a, b = generate(small, 9), generate(small, 9)
    assert a.truth["recipe"]["variant"] == b.truth["recipe"]["variant"]
    assert np.array_equal(a.xyz, b.xyz)


def test_a_variant_that_breaks_the_recipe_is_refused():
    with pytest.raises(ValueError, match="variant 'bad'"):
        _params(variants=[{"name": "bad", "set": {"profile": {"kind": "hexagon"}}}])


def test_envelope_depth_tells_the_lining_from_what_hangs_inside_whatever_the_size():
    rng = np.random.default_rng(0)
    for radius in (1.5, 2.75, 7.0):
        th = rng.uniform(0, 2 * np.pi, 20000)
        lining = np.stack([radius * np.cos(th), radius * np.sin(th)], 1)
        pipe = np.stack([np.full(500, 0.0), np.full(500, radius - 0.3)], 1) + rng.normal(0, 0.02, (500, 2))
        depth, scale = section_envelope(np.concatenate([lining, pipe]))
        assert scale == pytest.approx(radius, rel=0.01)
        assert np.abs(depth[:20000]).max() < 0.02 * radius
        assert np.median(depth[20000:]) == pytest.approx(0.3, abs=0.05)   # metres inside


def test_section_frame_brings_every_patch_to_one_size(rng):
    from tunnelclean_schemas.model import ModelConfig
    from tunnelclean.model.patches import make_patch, make_tile

    cfg = ModelConfig(dims=[8, 16], ratios=[4, 4], k=8, num_points=2048, num_classes=4,
                      features=["xyz", "envelope", "scale"], frame="section")
    for radius in (1.6, 6.0):
        s = rng.uniform(0, 3, 8000)
        th = rng.uniform(0, 2 * np.pi, 8000)
        tile = make_tile(np.stack([s, radius * np.cos(th), radius * np.sin(th)], 1))
        patch = make_patch(tile, 0, cfg, np.random.default_rng(1), train=False)
        r = np.hypot(patch["xyz"][0][:, 1], patch["xyz"][0][:, 2])
        assert np.median(r) == pytest.approx(SECTION_REF, rel=0.01)
        assert patch["features"].shape[1] == 5
        assert patch["features"][0, 4] == pytest.approx(np.log(radius / SECTION_REF), abs=0.01)


@pytest.mark.parametrize("variant", ["utility", "metro-circle", "horseshoe-rail"])
def test_axis_of_a_profile_scan_with_clutter(variant):
    p = load_preset("any")
    v = next(x for x in p.variants if x.name == variant)
    sensor = next(x for x in p.sensors if x.name == "profile")
    q = p.with_variant(v, sensor).model_copy(update={"length": 14.0})
    q = SynthParams.model_validate(nested(q.model_dump(), density__profile_spacing=0.8,
                                                             pose__yaw_deg=203.0))
    t = generate(q, 203)
    from tunnelclean.geometry.voxel import voxel_downsample

    pts = t.xyz[voxel_downsample(t.xyz, 0.04).index]
    cl = fit_axis(pts)
    d = cl.frame_at(np.array([cl.length / 2]))[1][0]
    true = np.array([np.cos(np.radians(203.0)), np.sin(np.radians(203.0)), 0.0])
    assert abs(d @ true) > 0.999


# --- the guard -----------------------------------------------------------------------------

def _labelled_section(rng, n_st=6, radius=2.75):
    """A straight tunnel (s, x, z): lining circle above a flat floor, and pipes inside."""
    s = rng.uniform(0, 5 * n_st, 60000 * n_st // 6)
    th = rng.uniform(-np.pi / 4, 5 * np.pi / 4, len(s))
    lin = np.stack([s, radius * np.cos(th), radius * np.sin(th)], 1)
    fs = rng.uniform(0, 5 * n_st, len(s) // 5)
    floor = np.stack([fs, rng.uniform(-1.9, 1.9, len(fs)), np.full(len(fs), -1.95)], 1)
    ps = rng.uniform(0, 5 * n_st, len(s) // 20)
    pipe = np.stack([ps, 1.8 + 0.05 * rng.normal(size=len(ps)), 1.0 + 0.05 * rng.normal(size=len(ps))], 1)
    local = np.concatenate([lin, floor, pipe])
    truth = np.r_[np.zeros(len(lin), int), np.ones(len(floor), int), np.full(len(pipe), 3)]
    return local, truth, th


def _check(scheme, local, cls, tiles=None):
    tiles = tiles or plan_tiles(local[:, 0].min(), local[:, 0].max(), 40.0, 2.0)
    chk = SurfaceCheck(get_scheme(scheme), tiles, None)
    chk.add(0, local, np.eye(get_scheme(scheme).num_classes)[cls])
    return chk.result()


def test_guard_passes_a_good_run_and_flags_a_lost_crown(rng):
    local, truth, th = _labelled_section(rng)
    ok = _check("full", local, truth)
    assert ok["status"] == "ok" and ok["surface_removed"] < 0.01
    assert ok["stations_judged"] >= 5
    # the crown (top quarter of the lining) labelled noise: as dpt did on a metro tunnel
    bad = truth.copy()
    crown = np.r_[np.abs(th - np.pi / 2) < np.pi / 4, np.zeros(len(truth) - len(th), bool)]
    bad[crown] = 2
    res = _check("full", local, bad)
    assert res["status"] == "suspect"
    assert res["surface_removed"] == pytest.approx(crown.sum() / (truth == 0).sum(), abs=0.05)
    assert res["suspect_stations"] and res["stations_flagged"] == res["stations_judged"]


def test_guard_sees_the_recesses_of_a_rough_surface_removed(rng):
    """Rough rock (drill-and-blast overbreak, which changes from one 3-5 m blast round to the
    next): a method that removes the recessed patches of the surface (as the default model did
    on ringo's walls) loses lining that a 5 m envelope hides (the recesses lie deeper than its
    band); the 1 m envelope the guard uses sees most of it."""
    local, truth, th = _labelled_section(rng)
    lin = truth == 0
    s = local[lin, 0]
    bump = 0.07 * np.sin(2 * np.pi * s / 4.0) * np.cos(3.0 * th)
    local = local.copy()
    local[lin, 1:] *= ((2.75 + bump) / 2.75)[:, None]
    recess = np.zeros(len(truth), bool)
    recess[np.flatnonzero(lin)[bump < -0.04]] = True
    pred = np.where(recess, 3, truth)                    # the recesses labelled ancillary
    share = recess.sum() / lin.sum()
    assert share > 0.1
    tiles = plan_tiles(local[:, 0].min(), local[:, 0].max(), 40.0, 2.0)

    def removed(slab):
        chk = SurfaceCheck(get_scheme("full"), tiles, None, QAThresholds(slab=slab))
        chk.add(0, local, np.eye(4)[pred])
        return chk.result()["surface_removed"]

    assert QAThresholds().slab == 1.0
    assert removed(5.0) < 0.6 * share
    assert removed(1.0) > max(0.6 * share, removed(5.0) + 0.3 * share)


def test_guard_does_not_count_a_removed_floor_or_clutter(rng):
    local, truth, _ = _labelled_section(rng)
    # lining / other scheme: the floor and the pipe are "other", removed by design
    wuxi = np.where(truth == 0, 0, 1)
    res = _check("wuxi", local, wuxi)
    assert res["status"] == "ok" and res["surface_removed"] < 0.02


def test_guard_flags_a_lining_share_far_below_training():
    sch = get_scheme("wuxi")
    shares = training_shares({"class_weights": [1.0, 1.0]}, sch)
    assert shares == {"lining": 0.5, "other": 0.5}
    chk = SurfaceCheck(sch, plan_tiles(0, 10, 40, 2), shares, QAThresholds())
    rng = np.random.default_rng(3)
    local, truth, _ = _labelled_section(rng, n_st=2)
    pred = np.where((truth == 0) & (rng.random(len(truth)) < 0.05), 0, 1)  # 5 % kept as lining
    chk.add(0, local, np.eye(2)[pred])
    res = chk.result()
    assert res["status"] == "suspect"
    assert any("training data" in r for r in res["reasons"])


def test_strict_exits_3_when_the_filter_removes_the_lining(small_tunnel, tmp_path):
    from typer.testing import CliRunner

    from tunnelclean_cli import app

    out = tmp_path / "sor"
    res = CliRunner().invoke(app, ["denoise", str(small_tunnel), "--out", str(out), "--method",
                                   "sor", "--sor-k", "6", "--sor-sigma", "0.05", "--strict"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["qa"]["status"] == "suspect", summary["qa"]["reasons"]
    assert res.exit_code == 3
    assert "suspect" in res.output
    assert (out / summary["outputs"]["clean"]).exists()      # outputs are still written


def test_guard_tells_a_lost_wall_from_scattered_fittings(rng):
    local, truth, th = _labelled_section(rng)
    n = len(th)
    # fittings on the lining: many narrow patches (3 degrees each) removed, 15 % of the surface
    narrow = np.zeros(len(truth), bool)
    centres = np.radians(np.arange(-40, 220, 17))
    narrow[:n] = (np.abs(((th[:, None] - centres[None]) + np.pi) % (2 * np.pi) - np.pi)
                  < np.radians(1.5)).any(1)
    scattered = np.where(narrow, 3, truth)
    ok = _check("full", local, scattered)
    assert ok["status"] == "ok" and 0.05 < ok["surface_removed"] < 0.3
    assert ok["max_lost_arc_deg"] <= 10
    # one wall (60 degrees) labelled ancillary: less of the surface, but one piece
    wall = np.r_[(th > np.radians(-40)) & (th < np.radians(20)), np.zeros(len(truth) - n, bool)]
    res = _check("full", local, np.where(wall, 3, truth))
    assert res["surface_removed"] < 0.3
    assert res["status"] == "suspect" and res["max_lost_arc_deg"] >= 50


def test_guard_does_not_take_pipes_hiding_the_wall_for_the_surface(rng):
    """A 1.1 m utility tube whose pipes lie on the wall and hide it over 100 degrees: the
    pipes are the outermost surface there, and removing them (rightly) is not losing the lining.
    An envelope closed over 45 degrees bridges them; the old open envelope called it suspect."""
    n, r = 60000, 1.1
    s = rng.uniform(0, 30, n)
    th = rng.uniform(-np.pi / 4, 5 * np.pi / 4, n)
    centres = np.radians([10.0, 60.0, 120.0, 170.0])
    hidden = (np.abs(th[:, None] - centres[None]) < np.radians(12.5)).any(1)
    rad = np.where(hidden, r - rng.uniform(0.12, 0.2, n), r)     # the pipes' faces
    local = np.stack([s, rad * np.cos(th), rad * np.sin(th)], 1)
    truth = np.where(hidden, 3, 0)
    assert hidden.mean() > 0.3
    tiles = plan_tiles(0, 30, 40.0, 2.0)

    def run(cls, **kw):
        chk = SurfaceCheck(get_scheme("full"), tiles, None, QAThresholds(**kw))
        chk.add(0, local, np.eye(4)[cls])
        return chk.result()

    assert run(truth, close_deg=0.0)["status"] == "suspect"          # the false alarm before
    ok = run(truth)
    assert ok["status"] == "ok" and ok["surface_removed"] < 0.1
    crown = (np.abs(th - np.pi / 2) < np.pi / 4) & ~hidden           # a crown lost: still seen
    assert run(np.where(crown, 2, truth))["status"] == "suspect"


def test_guard_takes_a_raised_track_bed_for_floor(rng):
    """A slab track 0.45 m above the invert of a 2.75 m metro tunnel: a lining / other model
    removes it by design. The floor band (20 % of the section scale here) covers it; the old
    0.3 m band took the bed top for lining and called a good run suspect."""
    local, truth, th = _labelled_section(rng)
    bed = (truth == 1) & (np.abs(local[:, 1]) < 1.4)
    local = local.copy()
    local[bed, 2] = -1.5
    wuxi = np.where(truth == 0, 0, 1)
    tiles = plan_tiles(local[:, 0].min(), local[:, 0].max(), 40.0, 2.0)

    def run(**kw):
        chk = SurfaceCheck(get_scheme("wuxi"), tiles, None, QAThresholds(**kw))
        chk.add(0, local, np.eye(2)[wuxi])
        return chk.result()

    assert run(floor_share=0.1)["status"] == "suspect"
    res = run()
    assert res["status"] == "ok" and res["surface_removed"] < 0.05


def test_guard_tells_a_section_framed_with_the_wrong_up(rng):
    """The floor is a tunnel's flattest stretch: rolled a quarter or half turn (the cloud's up
    axis not the one used), a wall or the roof is far flatter than the bottom: suspect, naming
    --up; upright, ok."""
    local, truth, _ = _labelled_section(rng)
    res = _check("full", local, truth)
    assert res["status"] == "ok" and res["flatness"]["bottom"] < 0.1 * res["flatness"]["left"]
    for turn in (90.0, -90.0, 180.0):
        a = np.radians(turn)
        rolled = local.copy()
        rolled[:, 1] = np.cos(a) * local[:, 1] - np.sin(a) * local[:, 2]
        rolled[:, 2] = np.sin(a) * local[:, 1] + np.cos(a) * local[:, 2]
        bad = _check("full", rolled, truth)
        assert bad["status"] == "suspect", turn
        assert any("--up" in r for r in bad["reasons"]), bad["reasons"]


def test_longest_lost_run_wraps_and_skips_holes():
    from tunnelclean.denoise.qa import _longest_lost_run

    measured = np.ones(12, bool)
    kept = np.ones(12, bool)
    kept[[10, 11, 0, 1]] = False                     # a run across the wrap-around
    assert _longest_lost_run(measured, kept) == 4
    measured[5] = False                               # a hole in the data splits nothing
    kept[[4, 6]] = False
    assert _longest_lost_run(measured, kept) == 4
    kept[3] = False
    kept[7] = False
    assert _longest_lost_run(measured, kept) == 4     # 3, 4, (5 unmeasured), 6, 7
    assert _longest_lost_run(measured, np.zeros(12, bool)) == 11


def test_a_preset_that_extends_another_merges_variants_by_name(tmp_path):
    """any-rough = any with rough rock on the unlined kinds, more line scanners, no road ellipse:
    a named variant's ``set`` merges into the base's, ``weight: 0`` drops it, the rest is kept."""
    base, rough = load_preset("any"), load_preset("any-rough")
    b = {v.name: v for v in base.variants}
    r = {v.name: v for v in rough.variants}
    assert "road-ellipse" in b and "road-ellipse" not in r
    hs = r["horseshoe-double-track"].set
    assert hs["rock"]["octaves"] == 3 and hs["rock"]["amplitude"] == [0.02, 0.10]
    assert hs["ancillary"] == b["horseshoe-double-track"].set["ancillary"]   # inherited
    assert rough.noise == base.noise and rough.length == base.length
    assert {s.name: s.weight for s in rough.sensors}["profile"] == 4
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: no-such-preset\nname: x\n")
    from tunnelclean.errors import ConfigError

    with pytest.raises(ConfigError, match="no-such-preset"):
        load_preset(bad)
