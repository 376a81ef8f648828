"""Synthetic generator: Table 1 ratios and distributions, geometry truth, determinism, writing."""
from __future__ import annotations


import numpy as np
import pytest
from scipy import stats

from tunnelclean_schemas.classes import COMPONENTS
from conftest import nested
from tunnelclean.errors import ConfigError
from tunnelclean.synth import generate, sample_seed
from tunnelclean.synth.alignment import Alignment
from tunnelclean.synth.noise import cluster_sizes_until
from tunnelclean.synth.surfaces import GridSurface, poisson_cavities
from tunnelclean_schemas.synth import SynthParams, apply_overrides, load_preset


def _params(**kw) -> SynthParams:
    base = {"name": "t", "scheme": "full", "length": 10.0, "resolution": 0.02, "roughness": 0.0,
            "profile": {"kind": "circle", "radius": 2.75, "pavement_z": -2.0},
            "cavities": {"ratio_lining": 0.0, "ratio_pavement": 0.0},
            "noise": {"ratio_lining": 0.0, "ratio_pavement": 0.0},
            "pose": {"yaw_deg": 0.0}}
    return SynthParams.model_validate(nested(base, **kw))


def comp_mask(t, *names):
    return np.isin(t.component, [COMPONENTS[n] for n in names])


def test_same_seed_same_sample_other_index_differs(small_config):
    a = generate(small_config, sample_seed(5, 2))
    b = generate(small_config, sample_seed(5, 2))
    c = generate(small_config, sample_seed(5, 3))
    assert np.array_equal(a.xyz, b.xyz) and np.array_equal(a.component, b.component)
    assert len(a) != len(c) or not np.array_equal(a.xyz, c.xyz)


def test_noise_and_cavity_shares_follow_table1():
    p = load_preset("dpt")
    p = apply_overrides(p, {"length": 20.0, "resolution": 0.04, "noise.edge_fraction": 0.0,
                            "noise.stray_ratio": 0.0})
    full = generate(apply_overrides(p, {"cavities.ratio_lining": 0.0, "cavities.ratio_pavement": 0.0,
                                        "noise.ratio_lining": 0.0, "noise.ratio_pavement": 0.0}), 11)
    t = generate(p, 11)
    lin0, pav0 = comp_mask(full, "lining").sum(), comp_mask(full, "pavement").sum()
    lin, pav = comp_mask(t, "lining").sum(), comp_mask(t, "pavement").sum()
    # cavities remove 50 % of the lining and 10 % of the pavement (one hole of overshoot at most)
    assert lin / lin0 == pytest.approx(0.5, abs=0.02)
    assert pav / pav0 == pytest.approx(0.9, abs=0.02)
    noise = comp_mask(t, "noise_cluster").sum()
    # noise 5 % of the lining + 1 % of the pavement points, overshoot below one cluster (<= 121 pts)
    target = 0.05 * lin + 0.01 * pav
    assert target <= noise <= target + 2 * 121
    assert set(np.unique(t.classification)) == {2, 64, 7}


def test_cavity_radii_uniform_and_holes_really_empty(rng):
    surf = GridSurface("lining", 0, 200.0, 20.0, 0.05)
    holes = poisson_cavities([surf], 0.3, 1.0, rng)
    r = np.array([h["radius"] for h in holes])
    assert len(r) > 300
    assert stats.kstest(r, "uniform", args=(0, 1.0)).pvalue > 0.001
    assert (1 - surf.mask.mean()) == pytest.approx(0.3, abs=0.01)
    # centres uniform along the surface
    s0 = np.array([h["s"] for h in holes])
    assert stats.kstest(s0, "uniform", args=(0, 200.0)).pvalue > 0.001
    ss, vv = np.meshgrid(surf.s_grid, surf.v_grid, indexing="ij")
    for h in holes[:50]:
        inside = (ss - h["s"]) ** 2 + (vv - h["v"]) ** 2 <= h["radius"] ** 2
        assert not surf.mask[inside].any()


def test_noise_cluster_sides_uniform_and_count_reached(rng):
    sides = cluster_sizes_until(200_000, 0.5, 0.05, rng)
    assert stats.kstest(sides.ravel(), "uniform", args=(0, 0.5)).pvalue > 0.001
    n = (np.floor(sides[:, 0] / 0.05) + 1) * (np.floor(sides[:, 1] / 0.05) + 1)
    assert 200_000 <= n.sum() < 200_000 + n[-1] + 1


def test_noise_clusters_sit_off_the_surface_within_their_bounds():
    p = _params(noise__ratio_lining=0.05, noise__max_side=0.5, noise__max_offset=0.3,
                profile__pavement_z=-2.7)
    t = generate(p, 3)
    noise = t.xyz[comp_mask(t, "noise_cluster")]
    r = np.hypot(noise[:, 1], noise[:, 2])
    reach = 0.5 * np.sqrt(2) / 2
    assert r.min() >= 2.75 - 0.3 - reach - 1e-6 and r.max() <= 2.75 + 0.3 / 4 + reach + 1e-6
    assert np.median(np.abs(r - 2.75)) > 0.02    # off the surface, not on it


@pytest.mark.parametrize("kind,dims", [("circle", {"radius": 2.75}), ("ellipse", {"a": 3.5, "b": 2.6})])
def test_lining_lies_on_the_profile(kind, dims):
    p = _params(profile__kind=kind, **{f"profile__{k}": v for k, v in dims.items()},
                profile__pavement_z=-2.0)
    t = generate(p, 1)
    lin = t.xyz[comp_mask(t, "lining")]
    y, z = lin[:, 1], lin[:, 2]
    if kind == "circle":
        err = np.hypot(y, z) - 2.75
    else:
        err = np.sqrt((y / 3.5) ** 2 + (z / 2.6) ** 2) - 1.0
    assert np.abs(err).max() < 2e-5
    assert z.min() >= -2.0 - 1e-4   # jitter at the junction, linearised along the tangent
    pav = t.xyz[comp_mask(t, "pavement")]
    assert np.allclose(pav[:, 2], -2.0)


def test_horseshoe_and_crown_cut():
    t = generate(_params(profile__kind="horseshoe", profile__width=8.5, profile__height=6.4), 2)
    lin = t.xyz[comp_mask(t, "lining")]
    pav = t.xyz[comp_mask(t, "pavement")]
    assert lin[:, 2].max() - pav[:, 2].mean() == pytest.approx(6.4, abs=0.01)
    assert lin[:, 1].max() - lin[:, 1].min() == pytest.approx(8.5, abs=0.02)
    cut = generate(_params(profile__kind="ellipse", profile__a=4.0, profile__b=3.0,
                           profile__crown_z=2.0), 2)
    assert cut.xyz[comp_mask(cut, "lining"), 2].max() <= 2.0 + 1e-9


def test_curved_graded_alignment_keeps_the_radius():
    p = _params(alignment__horizontal_radius=150.0, alignment__grade=0.03, pose__yaw_deg=40.0,
                pose__offset=(512000.0, 5402000.0, 300.0), length=30.0)
    t = generate(p, 4)
    rec = t.truth["recipe"]
    al = Alignment(length=rec["length"], radius=rec["alignment"]["horizontal_radius"],
                   grade=rec["alignment"]["grade"], yaw=np.radians(rec["pose"]["yaw_deg"]),
                   offset=tuple(rec["pose"]["offset"]))
    lin = t.xyz[comp_mask(t, "lining")][::50]
    s = np.linspace(0, rec["length"], 30001)
    c, tan, n, u = al.frame(s)
    from scipy.spatial import cKDTree

    _, i = cKDTree(c).query(lin)
    rel = lin - c[i]
    along = (rel * tan[i]).sum(1)
    radial = np.hypot((rel * n[i]).sum(1), (rel * u[i]).sum(1))
    assert np.abs(along).max() < 2e-3
    assert np.abs(radial - 2.75).max() < 1e-3
    stations = np.asarray(t.truth["centreline"]["centre"])
    assert np.allclose(stations[0], al.centre(np.array([0.0]))[0])


def test_ovalisation_is_recovered_from_the_truth():
    p = _params(deformation__ovalisation=0.01, deformation__ovalisation_angle_deg=0.0, length=4.0)
    t = generate(p, 5)
    lin = t.xyz[comp_mask(t, "lining")]
    y, z = lin[:, 1], lin[:, 2]
    r = np.hypot(y, z)
    th = np.arctan2(z, y)
    # radius = R + d cos(2 theta): least squares on [1, cos 2t, sin 2t]
    A = np.stack([np.ones_like(th), np.cos(2 * th), np.sin(2 * th)], 1)
    coef = np.linalg.lstsq(A, r, rcond=None)[0]
    assert coef[0] == pytest.approx(2.75, abs=2e-4)
    assert coef[1] == pytest.approx(0.01, abs=2e-4)
    assert t.truth["deformation"]["ovalisation"] == 0.01


@pytest.mark.parametrize("scheme,codes", [("dpt", {2, 64, 7}), ("wuxi", {64, 7}), ("full", {2, 7, 64, 65})])
def test_class_schemes(small_config, scheme, codes):
    t = generate(apply_overrides(small_config, {"scheme": scheme}), 1)
    assert set(np.unique(t.classification)) == codes
    lin = comp_mask(t, "lining")
    assert np.all(t.classification[lin] == 64)
    anc = comp_mask(t, "cable", "pipe", "bracket", "rail")
    assert anc.sum() > 0
    assert np.all(t.classification[anc] == {"dpt": 7, "wuxi": 7, "full": 65}[scheme])


def test_ancillary_components_cast_shadows(small_config):
    base = apply_overrides(small_config, {"cavities.ratio_lining": 0.0, "noise.ratio_lining": 0.0})
    lit = generate(apply_overrides(base, {"ancillary.shadows": False}), 9)
    shaded = generate(base, 9)
    n_lit = comp_mask(lit, "lining").sum()
    n_shaded = comp_mask(shaded, "lining").sum()
    assert n_shaded < 0.97 * n_lit


def test_edge_noise_concentrates_at_the_pavement_junction():
    p = _params(noise__ratio_lining=0.05, noise__edge_fraction=0.5, noise__max_offset=0.05,
                cavities__ratio_lining=0.0)
    t = generate(p, 8)
    edge = t.xyz[comp_mask(t, "edge_noise")]
    plain = t.xyz[comp_mask(t, "noise_cluster")]
    assert len(edge) > 0
    # the junction is at z = -2: edge clusters sit near it, plain ones anywhere on the lining
    assert np.median(np.abs(edge[:, 2] + 2.0)) < 0.5 < np.median(np.abs(plain[:, 2] + 2.0))


def test_bulk_grain_floats_in_patches_in_front_of_the_lining():
    p = _params(noise__grain_ratio=0.03, noise__grain_depth=(0.03, 0.2), length=20.0)
    t = generate(p, 4)
    grain = t.xyz[comp_mask(t, "grain")]
    lin = t.xyz[comp_mask(t, "lining")]
    assert len(grain) == round(0.03 * len(lin))
    assert np.all(t.classification[comp_mask(t, "grain")] == 7)      # noise
    r = np.hypot(grain[:, 1], grain[:, 2])
    assert r.min() >= 2.75 - 0.2 - 1e-6 and r.max() <= 2.75 - 0.03 + 1e-6   # inside, off the surface

    # in patches: the grain covers far fewer cells of the unrolled lining than as many lining
    # points drawn at random would
    def cells(pts):
        return len(np.unique(np.stack([np.floor(pts[:, 0] / 0.25),
                                       np.floor(2.75 * np.arctan2(pts[:, 2], pts[:, 1]) / 0.25)], 1),
                             axis=0))
    uniform = lin[np.random.default_rng(0).choice(len(lin), len(grain), replace=False)]
    assert cells(grain) < 0.5 * cells(uniform)
    # patches that cannot hold a point end the draw instead of looping for ever
    empty = generate(_params(noise__grain_ratio=0.03, noise__grain_density=0.0, length=4.0), 4)
    assert not comp_mask(empty, "grain").any()


def test_fading_lines_run_from_objects_to_the_lining_and_fade():
    p = _params(noise__streak_ratio=0.01, length=20.0,
                ancillary__pipes={"enabled": True, "count": (3, 3), "standoff": (0.25, 0.3)},
                ancillary__shadows=False)
    t = generate(p, 5)
    streak = t.xyz[comp_mask(t, "streak")]
    anc = t.xyz[comp_mask(t, "pipe")]
    surface = len(t.xyz) - len(streak) - comp_mask(t, "stray").sum()
    assert len(streak) == pytest.approx(0.01 * surface, rel=0.01)
    assert np.all(t.classification[comp_mask(t, "streak")] == 7)     # noise
    assert np.hypot(streak[:, 1], streak[:, 2]).max() < 2.75 + 0.01  # they end on the lining
    from scipy.spatial import cKDTree
    d, near_obj = cKDTree(anc).query(streak)
    assert d.max() < 1.5 + 0.05                                       # within a streak's length
    # behind the object as the scanner sees it: farther from the scanner (on the centre plane,
    # streak_scanner_height above the pavement) than the object point each streak starts from
    scanner = np.array([0.0, p.profile.pavement_z + p.noise.streak_scanner_height])
    behind = (np.linalg.norm(streak[:, 1:] - scanner, axis=1)
              > np.linalg.norm(anc[near_obj, 1:] - scanner, axis=1))
    assert behind.mean() > 0.75          # 0.88 here; streaks run towards the scanner: 0.06
    # densest at the edge, thinning with distance (exp(-t / 0.4))
    near, far = (d < 0.1).sum(), ((d > 0.2) & (d < 0.3)).sum()
    assert near > 1.5 * far > 0


def test_grain_is_drawn_after_the_surfaces_and_objects():
    # turning grain on leaves every surface, object and cluster point as it was (only the stray
    # points, drawn after it, differ); with both types off nothing is drawn for them at all
    p = apply_overrides(load_preset("any"), {"length": 8.0})
    a = generate(p, 21)
    assert not np.isin(a.component, [COMPONENTS["grain"], COMPONENTS["streak"]]).any()
    c = generate(apply_overrides(p, {"noise.grain_ratio": 0.02}), 21)
    keep = ~np.isin(a.component, [COMPONENTS["stray"]])
    keep_c = ~np.isin(c.component, [COMPONENTS["stray"], COMPONENTS["grain"]])
    assert np.array_equal(a.xyz[keep], c.xyz[keep_c])
    assert comp_mask(c, "grain").sum() > 0


def test_unknown_keys_and_presets_are_errors(tmp_path):
    with pytest.raises(Exception, match="lenght"):
        SynthParams.model_validate({"lenght": 5})
    with pytest.raises(ConfigError, match="nope"):
        load_preset("nope")
    with pytest.raises(ConfigError, match="unknown parameter"):
        apply_overrides(load_preset("dpt"), {"noise.bogus.x": 1})
