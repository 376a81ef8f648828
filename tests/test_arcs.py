"""Multi-arc fits of any profile against known truth: horseshoe, multi-centre, box, circle and
ellipse sections; span and crown; uncertainties against the scatter of repeated fits; the change
between two epochs (crown settlement, wall convergence); the design profile, its deviation and
clearance tables; the generator's non-circular deformation truth."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from conftest import nested
from tunnelclean.geometry.arcs import chain_from_row, fit_arcs
from tunnelclean.geometry.axis import Centreline
from tunnelclean.geometry.sections import fit_sections, slice_sections
from tunnelclean.io.tables import write_table
from tunnelclean.section_tables import compare_epochs
from tunnelclean.synth import generate
from tunnelclean.synth.profile import Profile
from tunnelclean_schemas.sections import CompareParams
from tunnelclean_schemas.synth import SynthParams
from tunnelclean_schemas.tables import SECTIONS, conform

HORSESHOE = {"kind": "horseshoe", "width": 8.5, "height": 6.4}
SETTLE, CONVERGE = 0.010, 0.004


def _tunnel(profile, seed=1, length=3.0, deformation=None, **kw):
    """A clean synthetic tunnel: 1 cm sampling, 1 mm noise, no clutter, holes or joints."""
    base = {"name": "arcs", "scheme": "full", "length": length, "resolution": 0.01,
            "roughness": 0.001, "profile": profile, "deformation": deformation or {},
            "cavities": {"ratio_lining": 0.0, "ratio_pavement": 0.0},
            "noise": {"ratio_lining": 0.0, "ratio_pavement": 0.0},
            "pose": {"yaw_deg": 27.0, "offset": [512000.0, 5402000.0, 200.0]}}
    return generate(SynthParams.model_validate(nested(base, **kw)), seed)


def _sections(t, stations):
    """Sections of the lining on the true centreline: the section frame is the profile's."""
    cl = Centreline.from_points(np.asarray(t.truth["centreline"]["centre"]), False)
    return slice_sections(t.xyz[t.classification == 64], cl, chainages=stations, thickness=0.1)


@pytest.fixture(scope="module")
def horseshoe_epochs():
    """Two epochs of one horseshoe (independent noise); in the second the crown has settled
    10 mm and each wall has moved 4 mm in. Fitted with 3 arcs at four stations."""
    out = []
    for seed, de in ((1, None), (2, {"crown_settlement": SETTLE, "wall_convergence": CONVERGE})):
        t = _tunnel(HORSESHOE, seed=seed, length=4.5, deformation=de)
        secs = _sections(t, [0.75, 1.75, 2.75, 3.75])
        out.append((t, secs, pd.DataFrame(fit_sections(secs, fit="arcs", n_arcs=3))))
    return out


def test_horseshoe_arcs_fit_matches_the_truth(horseshoe_epochs):
    t, secs, df = horseshoe_epochs[0]
    truth = t.truth["deformation"]
    assert truth["span"] == pytest.approx(8.5, abs=1e-6)
    assert truth["crown"] == pytest.approx(4.25, abs=1e-6)
    assert (df.status == "ok").all() and (df.n_arcs == 3).all()
    assert df.rmse.max() <= 0.002 and df.rmse.median() == pytest.approx(0.001, rel=0.1)
    assert np.abs(df.span - truth["span"]).max() <= 0.001
    assert np.abs(df.crown - truth["crown"]).max() <= 0.001
    # the chain itself: crown arc of radius 4.25 m about the centre, walls of 8.5 m, joints
    # where the lining turns vertical (the springline)
    for _, row in df.iterrows():
        assert row.arc_r[1] == pytest.approx(4.25, abs=0.002)
        assert np.asarray(row.arc_r)[[0, 2]] == pytest.approx([8.5, 8.5], abs=0.05)
        assert np.asarray(row.joint_deg) == pytest.approx([0.0, 180.0], abs=0.2)
        assert (row.x_c, row.y_c) == pytest.approx((0.0, 0.0), abs=0.001)
    assert (df.r2 > 0.9999).all() and (df.chi2_red < 1.3).all()


def test_data_choose_the_number_of_arcs(horseshoe_epochs):
    _, secs, _ = horseshoe_epochs[0]
    f = fit_arcs(secs[0].xy)             # 3 or 5 by BIC
    assert f.n_arcs == 3 and f.status == "ok"
    m = _tunnel({"kind": "multicentre", "n_arcs": 5, "half_width": 5.0,
                 "crown_sweep_deg": 45.0, "shoulder_sweep_deg": 20.0, "side_ratio": 0.6,
                 "below_springline_deg": 15.0, "pavement_frac": 0.2}, length=1.0)
    g = fit_arcs(_sections(m, [0.5])[0].xy)
    assert g.n_arcs == 5 and g.rmse < 0.0015


@pytest.mark.parametrize("profile, n_arcs", [
    ({"kind": "multicentre", "n_arcs": 5, "half_width": 5.0, "crown_sweep_deg": 45.0,
      "shoulder_sweep_deg": 20.0, "side_ratio": 0.6, "below_springline_deg": 15.0,
      "pavement_frac": 0.2}, 5),
    ({"kind": "multicentre", "n_arcs": 3, "half_width": 4.0, "crown_sweep_deg": 50.0,
      "side_ratio": 0.7, "below_springline_deg": 20.0, "pavement_frac": 0.2}, 3),
    ({"kind": "box", "half_width": 4.0, "box_height": 5.0, "corner_ratio": 0.15}, 5),
    ({"kind": "circle", "radius": 2.75, "pavement_z": -2.0}, 3),
], ids=["multicentre-5", "multicentre-3", "box", "circle"])
def test_span_and_crown_of_any_profile(profile, n_arcs):
    t = _tunnel(profile, length=1.0)
    truth = t.truth["deformation"]
    sec = _sections(t, [0.5])[0]
    f = fit_arcs(sec.xy, n_arcs=n_arcs)
    assert f.status == "ok"
    assert abs(f.span - truth["span"]) <= 0.001 and abs(f.crown - truth["crown"]) <= 0.001
    assert f.rmse <= 0.0015
    assert 0 < f.se_span < 0.0005 and 0 < f.se_crown < 0.0005


def test_box_walls_and_roof_are_straight():
    t = _tunnel({"kind": "box", "half_width": 4.0, "box_height": 5.0, "corner_ratio": 0.15},
                length=1.0)
    f = fit_arcs(_sections(t, [0.5])[0].xy, n_arcs=5)
    r = np.abs(np.asarray(f.arc_r))
    assert (r[[0, 2, 4]] > 200).all()                      # lines: curvature near zero
    assert r[[1, 3]] == pytest.approx([0.6, 0.6], abs=0.01)   # corners 0.15 * 4 m
    assert np.asarray(f.joint_deg) == pytest.approx([0, 90, 90, 180], abs=0.3)


def test_standard_errors_match_the_scatter_of_repeated_fits(rng):
    """20 noisy realisations of one horseshoe section: the spread of the fitted span and crown
    is what their standard errors say."""
    prof = Profile.build("horseshoe", HORSESHOE, 0.0, None)
    pts = np.concatenate([p.at(np.arange(0, p.length, 0.01))[0] for p in prof.pieces])
    nrm = np.concatenate([p.at(np.arange(0, p.length, 0.01))[2] for p in prof.pieces])
    spans, crowns, se_s, se_c = [], [], [], []
    for _ in range(20):
        xy = pts + nrm * rng.normal(0, 0.001, len(pts))[:, None]
        f = fit_arcs(xy, n_arcs=3)
        spans.append(f.span)
        crowns.append(f.crown)
        se_s.append(f.se_span)
        se_c.append(f.se_crown)
    for values, ses in ((spans, se_s), (crowns, se_c)):
        ratio = np.std(values, ddof=1) / np.sqrt(np.mean(np.square(ses)))
        assert ratio == pytest.approx(1.0, abs=0.45)
    assert np.mean(spans) == pytest.approx(8.5, abs=3 * np.std(spans) / np.sqrt(20) + 1e-5)


def test_compare_reports_settlement_and_convergence(horseshoe_epochs, tmp_path):
    paths = []
    for k, (_, _, df) in enumerate(horseshoe_epochs):
        d = tmp_path / f"e{k}"
        d.mkdir()
        paths.append(write_table(conform(df.assign(source="clean", run_id=f"e{k}"), SECTIONS),
                                 d / "sections.parquet"))
    res = compare_epochs(CompareParams(old=paths[0], new=paths[1], out=tmp_path / "cmp",
                                       fit="arcs", threshold=0.005))
    ch = pq.read_table(res["table"]).to_pandas()
    assert len(ch) == 4
    truth = [h[0].truth["deformation"] for h in horseshoe_epochs]
    assert truth[1]["span"] - truth[0]["span"] == pytest.approx(-2 * CONVERGE, abs=1e-5)
    assert truth[1]["crown"] - truth[0]["crown"] == pytest.approx(-SETTLE, abs=1e-6)
    assert np.abs(ch.d_crown + SETTLE).max() <= 0.0015
    assert np.abs(ch.d_span + 2 * CONVERGE).max() <= 0.0015
    # combined standard errors: the per-epoch ones in quadrature, and in line with the scatter
    old, new = (h[2] for h in horseshoe_epochs)
    assert ch.se_d_span.to_numpy() == pytest.approx(np.hypot(old.se_span, new.se_span))
    for d, se, true in ((ch.d_span, ch.se_d_span, -2 * CONVERGE),
                        (ch.d_crown, ch.se_d_crown, -SETTLE)):
        z = (d - true) / se
        assert np.sqrt(np.mean(z ** 2)) < 3.0
    assert ch.alert.all() and set(ch.reason) == {"span and crown"}
    assert (tmp_path / "cmp" / "span_crown.png").stat().st_size > 10_000
    same = compare_epochs(CompareParams(old=paths[0], new=paths[0], out=tmp_path / "same",
                                        fit="arcs"))
    assert same["alerts"] == 0


def test_sections_table_holds_the_chain(horseshoe_epochs, tmp_path):
    _, secs, df = horseshoe_epochs[0]
    path = write_table(conform(df.assign(source="raw", run_id="x"), SECTIONS), tmp_path / "s.parquet")
    back = pq.read_table(path).to_pandas()
    assert pq.read_table(path).schema.equals(SECTIONS, check_metadata=False)
    row = back.iloc[0]
    assert row.n_arcs == 3 and len(row.arc_r) == 3 and len(row.joint_deg) == 2
    assert len(row.se_arc_r) == 3 and np.isfinite(row.se_joint_deg).all()
    chain = chain_from_row(row)                 # the chain rebuilt from the table alone
    d = chain.distance(secs[0].xy)[0]
    assert np.sqrt(np.mean(d ** 2)) == pytest.approx(row.rmse, rel=1e-3)
    # the row's span is measured where it is (geometry.extremes); the chain's own agrees with it
    assert chain.span == pytest.approx(row.span, abs=1e-3)


def test_generator_settlement_draws_nothing_new():
    """Plain-number deformation draws no random numbers: the same seed gives the same cloud,
    each lining point moved along its normal by at most the settlement."""
    a = _tunnel(HORSESHOE, length=1.0, resolution=0.04)
    b = _tunnel(HORSESHOE, length=1.0, resolution=0.04,
                deformation={"crown_settlement": SETTLE, "wall_convergence": CONVERGE})
    assert len(a) == len(b) and (a.classification == b.classification).all()
    lin = a.classification == 64
    move = np.linalg.norm(b.xyz[lin] - a.xyz[lin], axis=1)
    assert move.max() <= SETTLE + CONVERGE and move.max() > 0.8 * SETTLE
    assert np.array_equal(a.xyz[~lin], b.xyz[~lin])
    d = b.truth["deformation"]
    assert d["span"] == pytest.approx(d["span_undeformed"] - 2 * CONVERGE, abs=1e-5)
    assert d["crown"] == pytest.approx(d["crown_undeformed"] - SETTLE, abs=1e-6)


def test_open_crown_and_too_little_data_are_flagged():
    t = _tunnel({"kind": "ellipse", "a": 5.0, "b": 4.0, "pavement_z": -3.0, "crown_z": 3.0},
                length=1.0)
    f = fit_arcs(_sections(t, [0.5])[0].xy, n_arcs=5)
    assert f.status == "ok" and np.isnan(f.crown) and np.isnan(f.se_crown)   # never extrapolated
    assert np.isfinite(f.span)
    few = fit_arcs(np.random.default_rng(0).normal(size=(10, 2)))
    assert few.status == "too_few_points" and np.isnan(few.rmse)
    arc = np.stack([np.cos(np.linspace(0, 0.5, 500)), np.sin(np.linspace(0, 0.5, 500))], 1)
    assert fit_arcs(arc).status == "low_coverage"


def test_invert_arc_closes_the_chain(rng):
    """A closed egg profile: crown arc R 3 m, walls R 4.5 m about centres 1.5 m to the other
    side, and an invert of R 2.5 m tangent to both; only the closed chain follows it all."""
    j = np.degrees(np.arccos(0.75))        # where a 2.5 m invert on the axis meets the walls
    arcs = [((-1.5, 0.0), 4.5, -j, 0.0), ((0.0, 0.0), 3.0, 0.0, 180.0),
            ((1.5, 0.0), 4.5, 180.0, 180 + j),
            ((0.0, 2 * np.sin(np.radians(-j))), 2.5, 180 + j, 360 - j)]
    pts, nrm = [], []
    for c, r, a0, a1 in arcs:
        t = np.radians(np.arange(a0, a1, np.degrees(0.005 / r)))
        n = np.stack([np.cos(t), np.sin(t)], 1)
        pts.append(np.asarray(c) + r * n)
        nrm.append(n)
    xy = np.concatenate(pts) + np.concatenate(nrm) * rng.normal(0, 0.001, (sum(map(len, pts)), 1))
    open_ = fit_arcs(xy, n_arcs=3)
    closed = fit_arcs(xy, n_arcs=3, invert=True)
    assert open_.rmse > 0.01                       # the open chain cannot hold the invert
    assert closed.status == "ok" and closed.invert and closed.n_arcs == 4
    assert closed.rmse == pytest.approx(0.001, rel=0.1)
    assert np.asarray(closed.arc_r) == pytest.approx([4.5, 3.0, 4.5, 2.5], abs=0.005)
    assert np.asarray(closed.joint_deg) == pytest.approx([0.0, 180.0, 180 + j, 360 - j], abs=0.1)
    assert closed.span == pytest.approx(6.0, abs=0.001)
    assert closed.crown == pytest.approx(3.0, abs=0.001)
    chain = chain_from_row(closed.to_row())
    assert chain.closed
    assert np.sqrt(np.mean(chain.distance(xy)[0] ** 2)) == pytest.approx(closed.rmse, rel=1e-3)


@pytest.mark.slow       # about 20 s: worker processes; in make test-slow and CI
def test_many_arcs_fits_run_in_worker_processes_with_the_same_rows(monkeypatch):
    """Chains of arcs take seconds each on a rough lining: 24 or more go to worker processes,
    and give exactly the rows of the fits in this process."""
    from tunnelclean.geometry.sections import Section
    from tunnelclean.synth.deformed import deformed_profile, ring_points

    rng = np.random.default_rng(8)
    prof = deformed_profile("horseshoe")
    secs = [Section(float(k), None, ring_points(prof, 0.03, 0.001, rng), np.zeros(3),
                    np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), 0.1) for k in range(24)]
    from tunnelclean.progress import reporting

    seen = {"serial": [], "parallel": []}
    monkeypatch.setenv("TUNNELCLEAN_FIT_WORKERS", "1")
    with reporting(lambda done, total: seen["serial"].append((done, total))):
        serial = fit_sections(secs, fit="arcs", n_arcs=3)
    monkeypatch.setenv("TUNNELCLEAN_FIT_WORKERS", "2")
    from tunnelclean.geometry import sections as mod

    assert mod._fit_workers("arcs", len(secs)) == 2
    with reporting(lambda done, total: seen["parallel"].append((done, total))):
        parallel = fit_sections(secs, fit="arcs", n_arcs=3)
    assert [r["station"] for r in parallel] == [r["station"] for r in serial]
    assert pd.DataFrame(parallel).equals(pd.DataFrame(serial))
    # the fitted stations are reported as they end (a long arcs stage is not silent)
    assert seen["serial"] == [(k, 24) for k in range(1, 25)]
    done = [d for d, _ in seen["parallel"]]
    assert len(done) >= 3 and done == sorted(done) and done[-1] == 24
