"""Synthesize: files and sidecars; serial, process pool and the Prefect flow on Dask agree byte
for byte; the CLI refuses to overwrite."""
from __future__ import annotations

import json
from pathlib import Path

import laspy
import numpy as np
import pytest
from typer.testing import CliRunner

from tunnelclean.synth.batch import synthesize_local
from tunnelclean_cli import app
from tunnelclean_schemas.synth import SynthesizeParams

OVR = {"length": 4.0, "resolution": 0.05}


def _bytes(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.laz"))} | {
        p.name: json.loads(p.read_text()) for p in sorted(folder.glob("dpt_*.json"))}


def test_sample_files_and_sidecar(tmp_path):
    m = synthesize_local(SynthesizeParams(preset="dpt", n=1, out=tmp_path, seed=3, workers=1,
                                          overrides=OVR))
    laz = tmp_path / m["samples"][0]["laz"]
    las = laspy.read(laz)
    side = json.loads(laz.with_suffix(".json").read_text())
    assert len(las.points) == side["n_points"] == m["total_points"]
    assert set(np.unique(las.classification)) <= {2, 7, 64}
    assert "component" in las.point_format.extra_dimension_names
    assert side["seed"] == 3 and side["index"] == 0
    assert side["truth"]["recipe"]["profile"]["kind"] == "ellipse"
    assert side["class_counts"] == {str(k): int(v) for k, v in
                                    zip(*np.unique(las.classification, return_counts=True))}
    assert m["samples"][0]["sha256"].startswith("sha256:")
    assert not list(tmp_path.glob("*.partial*"))


def test_serial_and_process_pool_write_identical_files(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    ma = synthesize_local(SynthesizeParams(preset="dpt", n=3, out=a, seed=9, workers=1, overrides=OVR))
    mb = synthesize_local(SynthesizeParams(preset="dpt", n=3, out=b, seed=9, workers=2, overrides=OVR))
    assert _bytes(a) == _bytes(b)
    assert ma["dataset_hash"] == mb["dataset_hash"]


@pytest.mark.server
def test_flow_on_dask_matches_serial(tmp_path, prefect_server):
    from tunnelclean_flows.synthesize import run_synthesize

    serial, dask = tmp_path / "serial", tmp_path / "dask"
    ms = synthesize_local(SynthesizeParams(preset="dpt", n=3, out=serial, seed=4, workers=1,
                                           overrides=OVR))
    md = run_synthesize(SynthesizeParams(preset="dpt", n=3, out=dask, seed=4, workers=2, overrides=OVR))
    assert md["n"] == 3 and md["dataset_hash"] == ms["dataset_hash"]
    assert _bytes(serial) == _bytes(dask)


def test_cli_synthesize_and_refuse_overwrite(tmp_path):
    runner = CliRunner()
    args = ["synthesize", "--preset", "wuxi", "--n", "2", "--out", str(tmp_path), "--workers", "1",
            "--set", "length=3", "--set", "resolution=0.05"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert len(list(tmp_path.glob("wuxi_*.laz"))) == 2
    before = (tmp_path / "wuxi_00000.laz").read_bytes()
    r = runner.invoke(app, args)
    assert r.exit_code == 2 and "already exist" in r.output and "--overwrite" in r.output
    assert (tmp_path / "wuxi_00000.laz").read_bytes() == before
    r = runner.invoke(app, ["synthesize", "--preset", "wuxi", "--n", "1", "--out", str(tmp_path / "x"),
                            "--set", "noise.ratio_lining=-1"])
    assert r.exit_code == 2 and "ratio_lining" in r.output
