"""Evaluation (Table 4 for any labelled cloud), baselines through the pipeline, the shipped
model on the real scan and the README's main job."""
from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from tunnelclean.denoise import denoise
from tunnelclean.evaluation import evaluate
from tunnelclean.io import read
from tunnelclean.labels import get_scheme, parse_labels
from tunnelclean_cli import app
from tunnelclean_schemas.denoise import DenoiseParams
from tunnelclean_schemas.evaluate import EvaluateParams
from tunnelclean_schemas.tables import EVALUATION

#: What the default model must reach on moshnet-1-1 (lining vs other): the method's paper reported
#: OA 89.68 % / mIoU 80.06 % for its metro model; measured figures are in the README.
OA_TUNNEL, MIOU_TUNNEL = 0.8968, 0.8006


def test_label_mapping_spec():
    f = parse_labels("0:other,1-6:lining", get_scheme("wuxi"))
    assert f(np.array([0, 1, 6, 3, 7])).tolist() == [1, 0, 0, 0, -1]
    g = parse_labels("codes", get_scheme("dpt"))
    assert g(np.array([2, 64, 7, 65])).tolist() == [0, 1, 2, 2]


def test_the_geometric_baseline_labels_in_the_evaluated_scheme():
    """evaluate --scheme full (or dpt) gives the geometric filter that scheme, pavement class
    included (it labelled in the 2-class scheme and scored pavement 0)."""
    from tunnelclean.baselines import build_baseline
    from tunnelclean.denoise.methods import MethodSpec
    from tunnelclean.evaluation import method_params

    for scheme in ("full", "dpt", "wuxi"):
        kw = method_params("geometric", scheme, {})
        f = build_baseline(MethodSpec(method="geometric", model=kw["model"]))
        assert f.scheme.name == scheme
    assert "pavement" in build_baseline(MethodSpec(method="geometric", model="full")).scheme.classes
    assert build_baseline(MethodSpec(method="geometric", model="tunnel")).scheme.name == "wuxi"


@pytest.mark.parametrize("method", ["sor", "radius", "geometric"])
def test_baselines_run_through_the_pipeline(small_tunnel, tmp_path, method):
    from tunnelclean.baselines.filters import RadiusFilter, SORFilter

    s = denoise(DenoiseParams(input=small_tunnel, out=tmp_path / "o", method=method,
                              radius_r=0.15, radius_nb=4))
    pred = np.asarray(read(tmp_path / "o" / s["outputs"]["labelled"]).attributes["classification"])
    src = read(small_tunnel)
    truth = np.asarray(src.attributes["classification"])
    assert s["voxel"] is None and len(s["tiles"]) == 1     # raw points, one 40 m tile
    assert set(np.unique(pred).tolist()) == {64, 7}
    if method != "geometric":
        # the pipeline adds nothing to a filter: its labels are the filter's own on the cloud
        f = SORFilter(10, 1.0) if method == "sor" else RadiusFilter(4, 0.15)
        kept = f.predict(None, src.world, {})[:, 0] == 1
        assert np.array_equal(pred, np.where(kept, 64, 7))
    lining = truth == 64
    removed = pred == 7
    assert lining.any() and (~lining).any()
    # each baseline removes the tunnel's other points far more often than its lining
    assert removed[lining].mean() < 0.01
    assert removed[~lining].mean() > 3 * removed[lining].mean() and removed[~lining].any()
    if method == "geometric":      # the hand-coded baseline finds the lining and most of the rest
        assert np.mean(pred[lining] == 64) > 0.9 and removed[~lining].mean() > 0.5


@pytest.mark.slow       # about 20 s: the evaluate command's tables and figures; in make test-slow and CI
def test_evaluate_writes_table4_and_figures(small_tunnel, tiny_model, tmp_path):
    res = evaluate(EvaluateParams(clouds=[small_tunnel], out=tmp_path, scheme="wuxi",
                                  methods=["randla", "sor:10:1", "geometric"],
                                  models={"randla": str(tiny_model)}, isolate=False))
    t = pq.read_table(tmp_path / "evaluation.parquet")
    assert t.schema.equals(EVALUATION, check_metadata=False)
    df = t.to_pandas()
    assert list(df.method) == [f"RandLA-Net (model {tiny_model.name})", "SOR (K=10, sigma=1)",
                               "geometric (robust profile)"]
    for _, r in df.iterrows():
        cm = np.array(json.loads(r.confusion))
        assert cm.sum() == r.points
        assert r.oa == pytest.approx(np.trace(cm) / cm.sum())
        assert 0 <= r.miou <= 1 and r.wall_s > 0 and r.peak_rss_mb > 0
    md = (tmp_path / "table4.md").read_text()
    assert "| approach | OA (%) | mIoU (%) |" in md and "SOR (K=10, sigma=1)" in md
    assert (tmp_path / f"confusion_{small_tunnel.stem}.png").exists()
    assert (tmp_path / f"sidebyside_{small_tunnel.stem}.png").stat().st_size > 20_000
    assert len(res["rows"]) == 3


def test_cli_errors_are_one_line_with_exit_2(tmp_path):
    r = CliRunner().invoke(app, ["denoise", str(tmp_path / "missing.laz"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "missing.laz" in r.output and "Traceback" not in r.output
    bad = tmp_path / "bad.laz"
    bad.write_bytes(b"LASF\x00\x01garbage" * 10)
    r = CliRunner().invoke(app, ["denoise", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "bad.laz" in r.output and "corrupt" in r.output
    r = CliRunner().invoke(app, ["denoise", str(bad), "--out", str(tmp_path / "o"), "--method", "nope"])
    assert r.exit_code == 2 and "method" in r.output


@pytest.mark.real
@pytest.mark.parametrize("model,oa,miou", [
    pytest.param("wuxi", 0.93, 0.87, marks=pytest.mark.slow),  # 26 s; make test-slow, CI
    ("tunnel", OA_TUNNEL, MIOU_TUNNEL)])
def test_shipped_model_on_the_real_metro_scan(real_dir, tmp_path, model, oa, miou):
    """moshnet-1-1 (real TLS, lining = classes 1..6): the shipped models, trained on synthetic
    data only, beat the method's reported OA 89.68 % / mIoU 80.06 %, and the guard passes."""
    s = denoise(DenoiseParams(input=real_dir / "moshnet-1-1.laz", out=tmp_path / "o", model=model))
    pred = read(tmp_path / "o" / s["outputs"]["labelled"]).attributes["classification"] == 64
    truth = read(real_dir / "moshnet-1-1.laz").attributes["classification"] > 0
    from tunnelclean.metrics import confusion, scores

    sc = scores(confusion(truth.astype(int), pred.astype(int), 2))
    assert sc["oa"] > oa and sc["miou"] > miou
    assert s["qa"]["status"] == "ok"


@pytest.mark.slow       # about 17 s on the real ringo scan; in make test-slow and CI
@pytest.mark.real
def test_guard_flags_the_metro_model_on_a_horseshoe_railway_tunnel(real_dir, tmp_path):
    """ringo (real horseshoe double-track railway tunnel, profile scanner): the metro-only model
    removes most of the surface, and the run says so instead of exiting quietly."""
    s = denoise(DenoiseParams(input=real_dir / "ringo.laz", out=tmp_path / "o", model="wuxi"))
    assert s["qa"]["status"] == "suspect"
    assert s["qa"]["surface_removed"] > 0.5 and s["qa"]["stations_flagged"] > 20


@pytest.mark.slow       # about 35 s (make demo runs it too); in make test-slow and CI
def test_main_job_runs_and_scores_against_its_truth(tmp_path):
    r = CliRunner().invoke(app, ["demo", "--out", str(tmp_path / "demo")])
    assert r.exit_code == 0, r.output
    assert "accuracy against the known truth" in r.output
    # the default model's four classes on the demo tunnel (README: OA, mIoU and IoU per class);
    # the lining, the surface the sections measure, is what must come out nearly whole
    oa = float(r.output.split("OA ")[1].split("%")[0])
    miou = float(r.output.split("mIoU ")[1].split("%")[0])
    lining = float(r.output.split("IoU lining ")[1].split("%")[0])
    assert oa > 95.0 and lining > 95.0 and miou > 85.0
    assert "guard:   ok" in r.output
    assert (tmp_path / "demo" / "cleaned" / "summary.json").exists()
