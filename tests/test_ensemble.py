"""The stacked-ensemble baseline and its train-ensemble command."""
from __future__ import annotations

import json

import numpy as np
import pytest
from tunnelclean_cli import app
from tunnelclean_schemas.denoise import DenoiseParams
from typer.testing import CliRunner

from tunnelclean.denoise import denoise
from tunnelclean.io import read


@pytest.fixture(scope="module")
def ensemble_data(tmp_path_factory):
    from tunnelclean_schemas.synth import SynthesizeParams

    from tunnelclean.synth.batch import synthesize_local

    root = tmp_path_factory.mktemp("ens")
    ov = {"length": 6.0, "resolution": 0.05, "density.mode": "uniform"}
    for name, n, seed in (("train", 2, 21), ("val", 1, 22)):
        synthesize_local(SynthesizeParams(preset="wuxi", n=n, out=root / name, seed=seed,
                                          workers=1, overrides=ov))
    return root


@pytest.mark.slow       # about 40 s: trains an ensemble; in make test-slow and CI
def test_train_ensemble_command_builds_a_method_that_tells_lining_from_clutter(ensemble_data,
                                                                               tmp_path):
    out = tmp_path / "ens"
    r = CliRunner().invoke(app, ["train-ensemble", "--data", str(ensemble_data / "train"),
                                 "--val", str(ensemble_data / "val"), "--out", str(out),
                                 "--n-train", "3000", "--n-search", "600", "--voxel", "0.08"])
    assert r.exit_code == 0, r.output
    rec = json.loads((out / "record.json").read_text())
    assert rec["scheme"] == "wuxi" and rec["voxel"] == 0.08
    assert rec["trained_on"] == "synthetic data only"
    assert rec["val_miou"] > 0.6                              # chance is about 0.35
    # used as a denoise method on a tunnel it did not see: well above chance on both classes
    val = sorted((ensemble_data / "val").glob("*.laz"))[0]
    s = denoise(DenoiseParams(input=val, out=tmp_path / "run", method="ensemble", model=str(out)))
    truth = read(val).attributes["classification"]
    pred = read(tmp_path / "run" / s["outputs"]["labelled"]).attributes["classification"]
    lining = truth == 64
    kept, removed = np.mean(pred[lining] == 64), np.mean(pred[~lining] != 64)
    assert kept > 0.5 and removed > 0.5 and kept + removed > 1.3


def test_an_ensemble_whose_file_was_replaced_is_refused(tmp_path):
    """A copy of the shipped ensemble loads; with its arrays file replaced, it is refused."""
    import shutil

    from conftest import REPO
    from tunnelclean.baselines.ensemble import FILE, EnsembleMethod
    from tunnelclean.errors import ModelFileError

    out = tmp_path / "ens"
    shutil.copytree(REPO / "data" / "models" / "ensemble-wuxi", out)
    assert EnsembleMethod(out).scheme.name == "wuxi"
    (out / FILE).write_bytes((out / FILE).read_bytes()[:-10] + b"0123456789")
    with pytest.raises(ModelFileError, match="checksum"):
        EnsembleMethod(out)
