"""The network on the unrolled tunnel (issue 25): its grid and per-point map, training through
the train flow with the same record, checkpoints and exact resume as RandLA-Net, and runs through
the denoise routes as a registered method."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import tiny_train_val

from tunnelclean.denoise.runners import denoise
from tunnelclean.errors import ModelFileError
from tunnelclean.io import read
from tunnelclean.model.store import load_model
from tunnelclean.model.train import train
from tunnelclean.model.unrolled import UnrolledNet, predict_unrolled, unroll
from tunnelclean_schemas.denoise import DenoiseParams
from tunnelclean_schemas.model import UnrolledConfig
from tunnelclean_schemas.train import TrainParams

#: A small grid and network: 10 cm cells, 64 per turn, two U-Net levels.
TINY = dict(cell_s=0.1, n_theta=64, env_s=0.2, env_theta=64, widths=[8, 16], head=[16],
            multiple=2, rows=32, points=3000)


def _ring(rng, n=20_000, length=4.0, radius=2.75):
    s = rng.random(n) * length
    th = rng.random(n) * 2 * np.pi
    return np.stack([s, radius * np.cos(th), radius * np.sin(th)], 1)


def test_depth_is_the_distance_inside_the_envelope(rng):
    """On a ring of 2.75 m with points hung 0.2 and 0.6 m inside it, the depth channel of each
    point is its distance inside the lining (within the envelope's own spread)."""
    ring = _ring(rng)
    inner = ring[:300].copy()
    inner[:, 1:] *= (2.75 - 0.2) / 2.75
    deeper = ring[300:600].copy()
    deeper[:, 1:] *= (2.75 - 0.6) / 2.75
    u = unroll(np.concatenate([ring, inner, deeper]), UnrolledConfig(**TINY))
    n = len(ring)
    assert np.abs(u.depth[:n]).max() < 0.02
    assert u.depth[n:n + 300] == pytest.approx(0.2, abs=0.02)
    assert u.depth[n + 300:] == pytest.approx(0.6, abs=0.02)
    assert u.scale == pytest.approx(2.75, abs=0.01)


def test_every_point_gets_its_own_label_in_input_order(rng):
    """The per-point head: permuting the input permutes the output (no voxel or cell decides a
    point's row), and a point hung inside the ring does not take its cell's neighbours' scores."""
    torch.manual_seed(0)
    model = UnrolledNet(UnrolledConfig(**TINY)).eval()
    pts = _ring(rng, 5000)
    pts[:50, 1:] *= 0.7
    p = predict_unrolled(model, unroll(pts, model.cfg))
    perm = rng.permutation(len(pts))
    q = predict_unrolled(model, unroll(pts[perm], model.cfg))
    assert p.shape == (len(pts), 4) and np.allclose(p.sum(1), 1, atol=1e-5)
    assert np.allclose(q, p[perm], atol=1e-5)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return tiny_train_val(tmp_path_factory.mktemp("unrolled-data"), 8.0, 0.04, seed=5)


def _params(data, out, **kw):
    base = dict(network="unrolled", data=[data / "train"], val=[data / "val"], out=out,
                model=TINY, epochs=2, steps_per_epoch=8, batch_size=2, voxel=0.05,
                loader_workers=0, threads=1, seed=2)
    return TrainParams(**{**base, **kw})


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    """Three epochs in one run, and the same run stopped after two and resumed."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("unrolled-models")
    a = train(_params(data, root / "a", epochs=3))
    train(_params(data, root / "b", epochs=2))
    b = train(_params(data, root / "b", epochs=3))
    return root, a, b


def test_unrolled_network_trains_with_the_train_flows_record(trained):
    root, a, _ = trained
    rec = json.loads((root / "a" / "record.json").read_text())
    assert rec["network"] == "unrolled" and rec["model"]["network"] == "unrolled"
    assert rec["lr"] == 0.003 and rec["preset"] is None
    assert rec["trained_on"] == "synthetic data only" and rec["scheme"] == "wuxi"
    assert [h["epoch"] for h in rec["history"]] == [0, 1, 2]
    for key in ("train_loss", "train_oa", "train_miou", "val_loss", "val_oa", "val_miou"):
        assert all(np.isfinite(h[key]) for h in rec["history"]), key
    assert rec["history"][-1]["train_loss"] < rec["history"][0]["train_loss"]
    for f in ("model.pt", "last.pt", "metrics.csv", "metrics.parquet", "training.png"):
        assert (root / "a" / f).exists(), f
    model, _ = load_model(root / "a")
    assert isinstance(model, UnrolledNet) and model.cfg.n_theta == 64


def test_resumed_unrolled_training_equals_the_uninterrupted_run(trained):
    root, a, b = trained
    assert [h["epoch"] for h in b["history"]] == [0, 1, 2]
    sa = torch.load(root / "a" / "last.pt", weights_only=True)["model"]
    sb = torch.load(root / "b" / "last.pt", weights_only=True)["model"]
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    assert a["history"][-1]["val_miou"] == b["history"][-1]["val_miou"]


def test_unrolled_method_runs_through_denoise_in_memory_and_streamed(trained, data, tmp_path):
    """--method unrolled with a model the train flow made: every point labelled with a code of
    the model's scheme, the record names the method and weights, the tile reports its steps as
    it goes, and the streamed route (slab by slab) writes the same labels as the in-memory one."""
    root, _, _ = trained
    f = sorted((data / "val").glob("*.laz"))[0]
    runs = {}
    for stream in ("no", "yes"):
        out = tmp_path / f"run-{stream}"
        events = []
        s = denoise(DenoiseParams(input=f, out=out, method="unrolled", model=str(root / "a"),
                                  stream=stream, chunk_size=20_000), progress=events.append)
        # within the tile, its steps (unroll, grid, point head) come as it runs, in order
        steps = [(e.done, e.total) for e in events if e.stage == "slabs"]
        assert [d for d, _ in steps] == list(range(steps[0][1] + 1)) and steps[0][1] >= 3
        runs[stream] = read(next(out.glob("*.labelled.laz"))).attributes["classification"]
        assert s["method"]["method"] == "unrolled" and s["method"]["voxel"] == 0.05
        assert s["qa"]["status"] in ("ok", "suspect")
    assert len(runs["no"]) == len(read(f).xyz)
    assert set(np.unique(runs["no"])) <= {64, 7}            # the wuxi scheme's lining / other
    assert np.array_equal(runs["no"], runs["yes"])


def test_each_network_refuses_the_others_model(trained, data, tmp_path, tiny_model):
    root, _, _ = trained
    f = sorted((data / "val").glob("*.laz"))[0]
    with pytest.raises(ModelFileError, match="unrolled-network model.*--method unrolled"):
        denoise(DenoiseParams(input=f, out=tmp_path / "x", method="randla", model=str(root / "a")))
    with pytest.raises(ModelFileError, match="RandLA-Net model.*--network unrolled"):
        denoise(DenoiseParams(input=f, out=tmp_path / "y", method="unrolled",
                              model=str(tiny_model)))
