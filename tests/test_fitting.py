"""Circle and ellipse fits: millimetre accuracy on synthetic tunnels with known truth, honest
uncertainties, robust fits and cleaning beat plain fits on raw points, ill-posed fits flagged."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from conftest import nested
from tunnelclean.geometry.axis import fit_axis
from tunnelclean.geometry.fitting import fit_circle, fit_ellipse
from tunnelclean.geometry.sections import fit_sections, slice_sections
from tunnelclean.synth import generate
from tunnelclean.synth.alignment import Alignment
from tunnelclean_schemas.synth import SynthParams


def _tunnel(**kw):
    base = {"name": "fit", "scheme": "full", "length": 8.0, "resolution": 0.01, "roughness": 0.002,
            "profile": {"kind": "circle", "radius": 2.75, "pavement_z": -2.0},
            "cavities": {"ratio_lining": 0.0, "ratio_pavement": 0.0},
            "noise": {"ratio_lining": 0.0, "ratio_pavement": 0.0},
            "pose": {"yaw_deg": 27.0, "offset": [512000.0, 5402000.0, 200.0]}}
    return generate(SynthParams.model_validate(nested(base, **kw)), 3)


def _truth_alignment(t):
    rec = t.truth["recipe"]
    return Alignment(length=rec["length"], radius=rec["alignment"]["horizontal_radius"],
                     grade=rec["alignment"]["grade"], yaw=np.radians(rec["pose"]["yaw_deg"]),
                     offset=tuple(rec["pose"]["offset"]))


def _fits(xyz, spacing=1.0, fit="circle", robust=None):
    cl = fit_axis(xyz)
    secs = slice_sections(xyz, cl, spacing=spacing, thickness=0.1)
    return pd.DataFrame(fit_sections(secs, fit=fit, robust=robust)), secs, cl


def test_circle_fit_is_millimetre_accurate_on_a_known_tunnel():
    t = _tunnel()
    lining = t.xyz[t.classification == 64]
    df, secs, cl = _fits(lining)
    df = df[(df.station > 0.5) & (df.station < 7.5)]
    assert (df.status == "ok").all() and len(df) >= 6
    assert np.abs(df.r - 2.75).max() <= 0.001
    # centre against the true centreline, in the section plane
    al = _truth_alignment(t)
    s = np.linspace(0, 8, 8001)
    c, tan, _, _ = al.frame(s)
    for _, row in df.iterrows():
        p = np.array([row.cx, row.cy, row.cz])
        i = np.argmin(np.linalg.norm(c - p, axis=1))
        off = p - c[i]
        off -= (off @ tan[i]) * tan[i]
        assert np.linalg.norm(off) <= 0.001
    # honest uncertainty: the spread of radii is within a few standard errors
    assert df.se_r.median() > 0 and np.std(df.r - 2.75) < 10 * df.se_r.median() + 1e-4
    assert df.rmse.median() == pytest.approx(0.002, rel=0.25)
    assert (df.r2 > 0.9999).all()


def test_ovalisation_is_recovered_by_the_ellipse_fit():
    t = _tunnel(deformation__ovalisation=0.01, deformation__ovalisation_angle_deg=0.0)
    lining = t.xyz[t.classification == 64]
    df, _, _ = _fits(lining, fit="ellipse")
    df = df[(df.station > 0.5) & (df.station < 7.5) & (df.status == "ok")]
    assert len(df) >= 6
    assert np.median((df.a - df.b) / 2) == pytest.approx(0.01, abs=0.0005)
    assert np.median(np.abs(df.angle_deg)) < 3.0          # major axis horizontal
    assert np.median(df.ovalisation) == pytest.approx(0.02 / 2.75, rel=0.06)
    circ, _, _ = _fits(lining, fit="circle")
    assert circ.rmse.median() > 2 * df.rmse.median()       # a circle misses the ovalisation


def test_robust_raw_and_plain_clean_beat_plain_raw():
    t = _tunnel(noise__ratio_lining=0.05, noise__max_offset=0.3, noise__edge_fraction=0.0)
    raw = t.xyz[np.isin(t.classification, [64, 7])]
    clean = t.xyz[t.classification == 64]
    err = {}
    for name, pts, robust in (("raw", raw, None), ("robust", raw, "soft_l1"), ("clean", clean, None)):
        df, _, _ = _fits(pts, robust=robust)
        df = df[(df.station > 0.5) & (df.station < 7.5)]
        err[name] = np.median(np.abs(df.r - 2.75))
    assert err["robust"] < err["raw"] and err["clean"] < err["raw"]
    assert err["clean"] <= 0.001


def test_ill_posed_fits_are_flagged_not_reported(rng):
    few = fit_circle(rng.random((10, 2)))
    assert few.status == "too_few_points" and np.isnan(few.r)
    th = rng.uniform(0, np.radians(30), 500)
    arc = np.c_[2.75 * np.cos(th), 2.75 * np.sin(th)]
    f = fit_circle(arc)
    assert f.status == "low_coverage" and np.isnan(f.r) and f.coverage_deg <= 32
    e = fit_ellipse(arc)
    assert e.status == "low_coverage" and np.isnan(e.a)


def test_uncertainty_scales_with_noise(rng):
    th = rng.uniform(0, 2 * np.pi, 4000)
    base = np.c_[2.75 * np.cos(th), 2.75 * np.sin(th)]
    a = fit_circle(base + rng.normal(0, 0.001, base.shape))
    b = fit_circle(base + rng.normal(0, 0.004, base.shape))
    assert b.se_r / a.se_r == pytest.approx(4.0, rel=0.15)
    assert b.chi2_red / a.chi2_red == pytest.approx(16.0, rel=0.2)
    # Monte Carlo: the reported standard error matches the scatter of repeated fits
    rs = [fit_circle(base + rng.normal(0, 0.002, base.shape)).r for _ in range(40)]
    se = fit_circle(base + rng.normal(0, 0.002, base.shape)).se_r
    assert np.std(rs) == pytest.approx(se, rel=0.35)
