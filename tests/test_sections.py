"""Sections: the Parquet contract, raw-vs-clean Table 3, epoch comparison with alerts, the real
scans (skipped where ../shared is absent)."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from tunnelclean.io import PointCloud, read, write
from tunnelclean.section_tables import compare_epochs, run_sections
from tunnelclean.synth.batch import synthesize_local
from tunnelclean_cli import app
from tunnelclean_schemas.sections import CompareParams, SectionsParams
from tunnelclean_schemas.synth import SynthesizeParams
from tunnelclean_schemas.tables import SECTIONS

REQUIRED = ["station", "ring", "fit", "x_c", "y_c", "r", "se_r", "chi2_red", "r2", "rmse",
            "n_points", "source"]


@pytest.fixture(scope="module")
def epochs(tmp_path_factory):
    """Two epochs of one straight tunnel; the second with a 3 cm inward bulge at s = 6 m."""
    root = tmp_path_factory.mktemp("epochs")
    ov = {"length": 12.0, "resolution": 0.02, "density.mode": "uniform", "pose.yaw_deg": 15.0,
          "noise.ratio_lining": 0.0, "noise.ratio_pavement": 0.0, "noise.stray_ratio": 0.0,
          "joints.bolt_pockets": False, "deformation.ovalisation": 0.0}
    paths = []
    for k in range(2):
        out = root / f"e{k}"
        m = synthesize_local(SynthesizeParams(preset="wuxi", n=1, out=out, seed=21, workers=1,
                                              overrides=ov))
        paths.append(out / m["samples"][0]["laz"])
    # epoch 1: push the lining inward by 8 mm between s = 5.5 and 6.5 m (a local deformation)
    from tunnelclean.geometry.axis import fit_axis

    c = read(paths[1])
    xyz = c.world
    cl = fit_axis(xyz)
    loc = cl.to_local(xyz)
    cls = c.attributes["classification"]
    band = (loc[:, 0] > 5.5) & (loc[:, 0] < 6.5) & (cls == 64)
    d = np.hypot(loc[band, 1], loc[band, 2])
    loc[band, 1] *= (d - 0.008) / d
    loc[band, 2] *= (d - 0.008) / d
    moved = PointCloud(xyz=cl.to_world(loc), attributes={"classification": cls})
    write(paths[1], moved)
    return paths


def test_sections_table_contract(epochs, tmp_path):
    res = run_sections(SectionsParams(input=epochs[0], out=tmp_path, spacing=1.0,
                                      lining_only=True, design_radius=2.75, fit="both"))
    t = pq.read_table(res["sections"])
    assert t.schema.equals(SECTIONS, check_metadata=False)
    df = t.to_pandas()
    assert set(REQUIRED) <= set(df.columns)
    assert set(df.fit) == {"circle", "ellipse"} and set(df.source) == {"raw"}
    ok = df[(df.status == "ok") & (df.fit == "circle")]
    assert len(ok) >= 10
    assert np.allclose(ok.dr_design, ok.r - 2.75) and (ok.se_dr_design > 0).all()
    assert np.abs(ok.r - 2.75).max() < 0.3     # wuxi radii are drawn from [2.65, 2.85]
    assert (tmp_path / "along_chainage.png").stat().st_size > 10_000
    assert (tmp_path / "section_fit.png").stat().st_size > 10_000


def test_table3_raw_versus_clean(epochs, tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["sections", str(epochs[0]), "--out", str(tmp_path), "--spacing", "2",
                            "--compare-with", str(epochs[0]), "--compare-lining-only",
                            "--source", "raw", "--compare-source", "clean"])
    assert r.exit_code == 0, r.output
    t3 = pq.read_table(tmp_path / "table3.parquet").to_pandas()
    assert len(t3) >= 5
    # the raw fit is pulled inward by the track bed and clutter; the clean one is not
    assert (t3.r_clean > t3.r_raw).all() and (t3.chi2_ratio < 0.5).all()
    md = (tmp_path / "table3.md").read_text()
    assert "| station (m) |" in md and "Median |dr|" in md


def test_epoch_comparison_flags_the_deformed_stations(epochs, tmp_path):
    secs = []
    for k, p in enumerate(epochs):           # the second epoch cut in the first one's frame
        out = tmp_path / f"s{k}"
        frame = tmp_path / "s0" / "centreline.json" if k else None
        secs.append(run_sections(SectionsParams(input=p, out=out, spacing=0.5, lining_only=True,
                                                plots=False, centreline=frame))["sections"])
    res = compare_epochs(CompareParams(old=secs[0], new=secs[1], out=tmp_path / "cmp",
                                       threshold=0.004))
    df = pq.read_table(res["table"]).to_pandas()
    flagged = set(np.round(df.station[df.alert], 1))
    assert flagged and flagged <= {5.5, 6.0, 6.5}
    assert 6.0 in flagged
    inside = df[np.isclose(df.station, 6.0)]
    assert inside.dr.iloc[0] == pytest.approx(-0.008, abs=0.0015)
    assert (tmp_path / "cmp" / "epoch_change.png").exists()
    same = compare_epochs(CompareParams(old=secs[0], new=secs[0], out=tmp_path / "same"))
    assert same["alerts"] == 0


def test_lining_only_needs_labels(tmp_path, rng):
    th = rng.uniform(0, 2 * np.pi, 20_000)
    s = rng.uniform(0, 10, 20_000)
    xyz = np.c_[s, 2.75 * np.cos(th), 2.75 * np.sin(th)]
    p = write(tmp_path / "raw.xyz", PointCloud(xyz=xyz))
    r = CliRunner().invoke(app, ["sections", str(p), "--out", str(tmp_path / "o"), "--lining-only"])
    assert r.exit_code == 2 and "classification" in r.output and "raw.xyz" in r.output


@pytest.mark.slow       # about 25 s on the real ringo scan; in make test-slow and CI
@pytest.mark.real
def test_ringo_horseshoe_sections_are_flagged_not_faked(real_dir, tmp_path):
    res = run_sections(SectionsParams(input=real_dir / "ringo.laz", out=tmp_path, spacing=0.5,
                                      thickness=0.2, fit="both", plots=True))
    df = pq.read_table(res["sections"]).to_pandas()
    circ = df[df.fit == "circle"]
    assert len(circ) >= 240
    # a horseshoe is not a circle: no circle fit may pass as good
    assert (circ.status != "ok").mean() > 0.95
    ell = df[(df.fit == "ellipse") & df.status.isin(["ok", "poor_fit"])]
    assert len(ell) >= 200 and ell.rmse.median() < circ.rmse.median()


@pytest.mark.real
def test_moshnet_reference_rings_near_design(real_dir, tmp_path):
    res = run_sections(SectionsParams(input=real_dir / "moshnet-1-1.laz", out=tmp_path, by_ring=True,
                                      lining_only=True, lining_codes=[1, 2, 3, 4, 5, 6],
                                      source="reference", compare_with=real_dir / "moshnet-1-1.laz",
                                      compare_source="raw", design_radius=2.75, plots=False))
    df = pq.read_table(res["sections"]).to_pandas()
    ref = df[df.source == "reference"]
    assert len(ref) == 21 and (ref.status == "ok").all()
    assert np.abs(ref.r - 2.75).max() < 0.006
    t3 = pq.read_table(res["table3"]).to_pandas()
    assert np.median(np.abs(t3.dr)) > 0.05      # clutter drags the raw fit by centimetres


def test_ovalisation_uncertainty_matches_monte_carlo(rng):
    from tunnelclean.section_tables import _se_ovalisation

    a, b, se_a, se_b = 2.78, 2.73, 0.0008, 0.0012
    m = pd.DataFrame({"a_x": [a], "b_x": [b], "se_a_x": [se_a], "se_b_x": [se_b]})
    draws_a = rng.normal(a, se_a, 200_000)
    draws_b = rng.normal(b, se_b, 200_000)
    mc = np.std(2 * (draws_a - draws_b) / (draws_a + draws_b))
    assert _se_ovalisation(m, "_x").iloc[0] == pytest.approx(mc, rel=0.02)


@pytest.mark.parametrize("clean_first", [True, False])
def test_section_plot_draws_the_cleaned_cloud_on_top_whichever_is_the_input(epochs, tmp_path,
                                                                           monkeypatch, clean_first):
    """The section figure puts the cleaned cloud (the subset) on top and the other grey under
    it, whether the cleaned cloud is the input (the inspect flow) or --compare-with (the CLI)."""
    import tunnelclean.report.plots as plots

    raw = read(epochs[0])
    clean = tmp_path / "clean.laz"
    write(clean, raw.subset(np.asarray(raw.attributes["classification"]) == 64))
    seen = {}

    def capture(section, row, path, under=None, under_row=None, labels=None, design=None):
        seen.update(top=labels[0], under=labels[1], n_top=len(section.xy), n_under=len(under.xy))
        return path

    monkeypatch.setattr(plots, "plot_section_fit", capture)
    a, b = (clean, epochs[0]) if clean_first else (epochs[0], clean)
    run_sections(SectionsParams(input=a, out=tmp_path / "o", spacing=3.0, compare_with=b,
                                source="clean" if clean_first else "raw",
                                compare_source="raw" if clean_first else "clean"))
    assert seen["top"] == "clean" and seen["under"] == "raw"
    assert seen["n_top"] < seen["n_under"]


@pytest.mark.parametrize("fit", ["circle", "both"])
def test_progress_of_two_clouds_counts_on_and_does_not_restart(epochs, tmp_path, fit):
    """An inspection fits the clean cloud's stations, then the raw cloud's (and with ``both``
    circles, then ellipses): the reported count goes on over every fit (a bar back at 0 read as
    the same work again)."""
    from tunnelclean.progress import reporting

    seen = []
    with reporting(lambda done, total: seen.append((done, total))):
        res = run_sections(SectionsParams(input=epochs[0], out=tmp_path / "o", spacing=3.0,
                                          compare_with=epochs[1], source="a", compare_source="b",
                                          fit=fit))
    done = [d for d, _ in seen]
    assert done == sorted(done) and seen[-1][0] == seen[-1][1]
    n = len(pd.read_parquet(res["sections"]))
    assert seen[-1][1] == n and n > 2                   # every station of both clouds counted


def test_compare_of_tables_with_no_common_source_names_both(epochs, tmp_path):
    """One table of the cleaned cloud (source clean), one of a raw scan (source raw): the error
    names what each holds and how to cut them alike (it said 'source None')."""
    from tunnelclean.errors import InputFileError
    from tunnelclean_schemas.sections import CompareParams

    a = run_sections(SectionsParams(input=epochs[0], out=tmp_path / "a", spacing=3.0,
                                    source="clean"))
    b = run_sections(SectionsParams(input=epochs[1], out=tmp_path / "b", spacing=3.0,
                                    source="raw", centreline=tmp_path / "a" / "centreline.json"))
    with pytest.raises(InputFileError, match="shares no source.*raw.*clean.*--source"):
        compare_epochs(CompareParams(old=a["sections"], new=b["sections"], out=tmp_path / "c"))


def test_report_rows_never_show_minus_zero():
    from tunnelclean.report.markdown import section_rows

    rows = section_rows(pd.DataFrame({"station": [-1e-9, 2.0], "status": ["ok", "ok"],
                                      "r": [2.75, float("nan")]}))
    assert str(rows[0]["station"]) == "0.0" and rows[1]["r"] is None
