"""RandLA-Net: parameter count, layer-by-layer shapes and index maps, inference fusing, a tiny
model that learns, resume equals an uninterrupted run, safe model files."""
from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

from conftest import tiny_train_val
from tunnelclean.errors import ConfigError, ModelFileError
from tunnelclean.model.patches import build_layers, collate, make_patch, make_tile
from tunnelclean.model.randlanet import RandLANet, count_parameters
from tunnelclean.model.store import load_model, save_model, write_record
from tunnelclean.model.train import train
from tunnelclean.synth.batch import synthesize_local
from tunnelclean_schemas.model import ModelConfig, model_preset
from tunnelclean_schemas.synth import SynthesizeParams
from tunnelclean_schemas.train import TrainParams

TINY = dict(dims=[8, 16], ratios=[4, 4], dim_features=4, k=8, num_points=1024)


def test_paper_preset_has_the_reference_parameter_count():
    n = count_parameters(RandLANet(model_preset("paper", num_classes=3)))
    assert abs(n - 4_994_739) / 4_994_739 < 0.01
    assert n == 4_994_739   # the same layers as Open3D-ML's RandLANet


def test_layer_indices_shapes_and_meaning(rng):
    cfg = ModelConfig(**TINY, num_classes=2)
    xyz = rng.random((1024, 3)).astype(np.float32)
    L = build_layers(xyz, cfg)
    sizes = [len(p) for p in L["xyz"]]
    assert sizes == [1024, 256]
    for i, n in enumerate(sizes):
        pc = L["xyz"][i]
        nb = L["neigh"][i]
        assert nb.shape == (n, cfg.k) and nb.min() >= 0 and nb.max() < n
        # neighbours are the k nearest (brute force on a few points)
        for p in (0, n // 2, n - 1):
            d = np.linalg.norm(pc - pc[p], axis=1)
            assert np.allclose(np.sort(d)[: cfg.k], np.sort(d[nb[p]]), atol=1e-6)
        m = n // cfg.ratios[i]
        assert np.array_equal(L["pool"][i], nb[:m])            # pooling = kept points' neighbours
        sub = pc[:m]
        up = L["up"][i]
        assert up.shape == (n,)
        brute = np.argmin(((pc[:, None] - sub[None]) ** 2).sum(-1), axis=1)
        assert np.allclose(((pc - sub[up]) ** 2).sum(1), ((pc - sub[brute]) ** 2).sum(1))
        if i + 1 < len(sizes):
            assert np.array_equal(L["xyz"][i + 1], sub)       # random sampling keeps a prefix


def _tile(rng, n=3000):
    s = rng.random(n) * 6
    th = rng.random(n) * 2 * np.pi
    lining = rng.random(n) < 0.7
    r = np.where(lining, 2.75, rng.uniform(1.0, 2.4, n))
    local = np.stack([s, r * np.cos(th), r * np.sin(th)], 1)
    return make_tile(local, np.where(lining, 0, 1))


def test_batch_offsets_gather_each_sample_separately(rng):
    cfg = ModelConfig(**TINY, num_classes=2)
    tile = _tile(rng)
    patches = [make_patch(tile, s, cfg, np.random.default_rng(s), train=False) for s in (0, 900)]
    batch = collate(patches)
    feats = batch["features"].reshape(-1, cfg.in_channels)
    for b, p in enumerate(patches):
        got = feats[batch["neigh"][0][b].reshape(-1)].numpy()
        want = p["features"][p["neigh"][0].reshape(-1)]
        assert np.array_equal(got, want)


@pytest.mark.parametrize("agg", ["lfa", "point_transformer"])
def test_forward_shapes_and_fused_inference(rng, agg):
    cfg = ModelConfig(**TINY, num_classes=3, aggregator=agg)
    torch.manual_seed(0)
    model = RandLANet(cfg)
    batch = collate([make_patch(_tile(rng), 0, cfg, rng, train=False) for _ in range(2)])
    model.train()
    for _ in range(3):          # move batch-norm statistics off their initial values
        model(batch)
    model.eval()
    with torch.no_grad():
        ref = model(batch)
        assert ref.shape == (2, cfg.num_points, 3)
        fused = model.fuse_for_inference()(batch)
    assert torch.allclose(ref, fused, atol=1e-4, rtol=1e-4)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    return tiny_train_val(tmp_path_factory.mktemp("tinydata"), 6.0, 0.05, seed=1)


def _params(tiny_data, out, **kw):
    base = dict(data=[tiny_data / "train"], val=[tiny_data / "val"], out=out, model=TINY,
                epochs=2, steps_per_epoch=6, batch_size=2, voxel=0.05, loader_workers=0,
                threads=1, seed=3)
    base.update(kw)
    return TrainParams(**base)


def test_tiny_model_overfits_a_tiny_set(tiny_data, tmp_path):
    """A 4.5 k-parameter network on one 6 m tile: the loss falls and mIoU climbs well above
    chance (about 0.35 for two imbalanced classes) within 72 steps."""
    import shutil

    torch.set_num_threads(1)
    same = tmp_path / "same"
    same.mkdir()
    first = sorted((tiny_data / "train").glob("*.laz"))[0]
    one = tmp_path / "one"
    one.mkdir()
    shutil.copy(first, one / first.name)
    # validate on the very tile it trains on, its points in another order: an identical file
    # would be refused as validation that is training data
    import laspy

    las = laspy.read(first)
    las.points = las.points[np.random.default_rng(0).permutation(len(las.points))]
    las.write(same / "copy.laz")
    rec = train(_params(tiny_data, tmp_path / "m", data=[one], val=[same], epochs=6,
                        steps_per_epoch=12, lr=0.01, voxel=0.08, scheme="wuxi"))
    hist = rec["history"]
    assert hist[-1]["train_loss"] < 0.7 * hist[0]["train_loss"]
    assert max(h["train_miou"] for h in hist[-2:]) > 0.75
    assert rec["val_miou"] > 0.6
    for f in ("model.pt", "record.json", "metrics.csv", "metrics.parquet", "training.png", "last.pt"):
        assert (tmp_path / "m" / f).exists(), f
    record = json.loads((tmp_path / "m" / "record.json").read_text())
    assert record["scheme"] == "wuxi" and record["voxel"] == 0.08
    # copies without the generator's manifest: the record cannot vouch that they are synthetic
    assert len(record["history"]) == 6 and record["trained_on"].startswith("labelled clouds")
    assert record["weights_sha256"] == _sha(tmp_path / "m" / "model.pt")   # the final record too
    import pandas as pd

    log = pd.read_csv(tmp_path / "m" / "metrics.csv")
    for split in ("train", "val"):  # per-class IoU of both splits, their mean is the mIoU
        iou = log[[f"{split}_iou_lining", f"{split}_iou_other"]].mean(axis=1)
        assert np.allclose(iou, log[f"{split}_miou"])


def test_training_record_names_its_data(tiny_data, tmp_path):
    rec = train(_params(tiny_data, tmp_path / "m", epochs=1, steps_per_epoch=2))
    assert rec["trained_on"] == "synthetic data only"
    assert rec["train_data"]["folders"][0]["dataset_hash"].startswith("sha256:")
    assert rec["val_files"] == ["wuxi_00000.laz"] and rec["n_val_voxels"] > 0


# about 25 s; test_unrolled resumes the same train loop in the default set
@pytest.mark.slow       # in make test-slow and CI
def test_resume_equals_uninterrupted(tiny_data, tmp_path):
    torch.set_num_threads(1)
    a = train(_params(tiny_data, tmp_path / "a", epochs=2))
    train(_params(tiny_data, tmp_path / "b", epochs=1))
    b = train(_params(tiny_data, tmp_path / "b", epochs=2))        # resumes at epoch 1
    assert [h["epoch"] for h in b["history"]] == [0, 1]
    sa = torch.load(tmp_path / "a" / "last.pt", weights_only=True)["model"]
    sb = torch.load(tmp_path / "b" / "last.pt", weights_only=True)["model"]
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    assert a["history"][-1]["val_miou"] == b["history"][-1]["val_miou"]


def test_model_files_are_checked(tiny_data, tmp_path):
    cfg = ModelConfig(**TINY, num_classes=2)
    out = tmp_path / "m"
    save_model(out, RandLANet(cfg), {"model": cfg.model_dump(), "scheme": "wuxi", "voxel": 0.05})
    model, rec = load_model(out)
    assert rec["scheme"] == "wuxi" and not model.training
    with pytest.raises(ModelFileError, match="scheme"):
        load_model(out, scheme="dpt")
    (out / "model.pt").write_bytes(b"not a torch file")
    with pytest.raises(ModelFileError, match="model.pt"):
        load_model(out)
    # an arbitrary pickle is refused (weights_only), not executed
    import pickle

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    (out / "model.pt").write_bytes(pickle.dumps(Evil()))
    with pytest.raises(ModelFileError, match="SHA-256"):
        load_model(out)
    rec = json.loads((out / "record.json").read_text())     # even with a matching hash
    rec["weights_sha256"] = hashlib.sha256((out / "model.pt").read_bytes()).hexdigest()
    (out / "record.json").write_text(json.dumps(rec))
    with pytest.raises(ModelFileError, match="cannot load weights"):
        load_model(out)
    with pytest.raises(ModelFileError, match="no such model"):
        load_model(tmp_path / "nothing")


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_damaged_weights_are_refused_before_loading(tmp_path, caplog):
    cfg = ModelConfig(**TINY, num_classes=2)
    out = tmp_path / "m"
    save_model(out, RandLANet(cfg), {"model": cfg.model_dump(), "scheme": "wuxi", "voxel": 0.05})
    rec = json.loads((out / "record.json").read_text())
    assert rec["weights_sha256"] == _sha(out / "model.pt")
    # a later record without the hash (training's final record) keeps it
    write_record(out, {k: v for k, v in rec.items() if k != "weights_sha256"})
    assert json.loads((out / "record.json").read_text())["weights_sha256"] == rec["weights_sha256"]
    good = (out / "model.pt").read_bytes()
    mid = len(good) // 2
    (out / "model.pt").write_bytes(good[:mid] + b"\xff" * 2000 + good[mid + 2000:])
    with pytest.raises(ModelFileError, match="weights do not match the SHA-256 in record.json") as e:
        load_model(out)
    assert str(out / "model.pt") in str(e.value)
    # a record from before hashes were recorded loads, with a warning
    (out / "model.pt").write_bytes(good)
    (out / "record.json").write_text(json.dumps({k: v for k, v in rec.items()
                                                 if k != "weights_sha256"}))
    with caplog.at_level("WARNING", logger="tunnelclean.model.store"):
        model, _ = load_model(out)
    assert "weights_sha256" in caplog.text and "model.pt" in caplog.text
    assert not model.training


@pytest.mark.parametrize("name", ["tunnel", "tunnel-unrolled", "wuxi", "dpt", "wuxi-pt", "dpt-pt"])
def test_shipped_models_record_their_weights_hash(name):
    from tunnelclean.model.store import MODELS_DIR

    rec = json.loads((MODELS_DIR / name / "record.json").read_text())
    assert rec["weights_sha256"] == _sha(MODELS_DIR / name / "model.pt")


def test_non_finite_network_outputs_are_refused(tmp_path, rng):
    from tunnelclean.denoise.methods import MethodSpec
    from tunnelclean.model.method import NetworkMethod
    from tunnelclean.errors import ModelOutputError
    from tunnelclean.model.predict import predict_tile

    cfg = ModelConfig(**TINY, num_classes=2)
    model = RandLANet(cfg)
    with torch.no_grad():
        for prm in model.parameters():
            prm.fill_(float("nan"))
    tile = _tile(rng, n=1500)
    with pytest.raises(ModelOutputError, match="NaN or infinite"):
        predict_tile(model.eval(), tile, cfg)
    # through the denoise method: the error names the weights file
    out = tmp_path / "nan-model"
    save_model(out, model, {"model": cfg.model_dump(), "scheme": "wuxi", "voxel": 0.05})
    method = NetworkMethod(MethodSpec(model=str(out), device="cpu"))
    with pytest.raises(ModelFileError, match="NaN or infinite") as e:
        method.predict(tile.local, tile.local.astype(np.float64), {})
    assert str(out / "model.pt") in str(e.value)


def test_train_refuses_validation_that_is_training_data(tiny_data, tmp_path):
    with pytest.raises(ConfigError, match="validation"):
        train(_params(tiny_data, tmp_path / "x", val=[tiny_data / "train"]))


def test_train_refuses_validation_identical_to_training_under_other_names(tiny_data, tmp_path):
    """The same preset and seed in another folder (or a preset extending another, drawing the
    same tunnel) gives identical samples under other paths: still training data."""
    synthesize_local(SynthesizeParams(preset="wuxi", n=1, out=tmp_path / "again", seed=1,
                                      workers=1, overrides={"length": 6.0, "resolution": 0.05,
                                                            "density.mode": "uniform"}))
    with pytest.raises(ConfigError, match="1 validation sample.*identical to training"):
        train(_params(tiny_data, tmp_path / "x", val=[tmp_path / "again"]))


def test_repeated_training_samples_are_counted(tiny_data, tmp_path, caplog):
    from tunnelclean.model.labelled_tiles import check_separate, list_samples

    files = list_samples([tiny_data / "train"])
    copy = tmp_path / "copy.laz"
    copy.write_bytes(files[0].read_bytes())
    with caplog.at_level("WARNING"):
        rep = check_separate(files + [copy], list_samples([tiny_data / "val"]))
    assert rep == {"train": 1, "val": 0}
    assert "count twice" in caplog.text


def test_optional_input_features(rng):
    """normals (unit, oriented towards the axis) and height above the lowest surface."""

    cfg = ModelConfig(**TINY, num_classes=2, features=["xyz", "normals", "height", "intensity"])
    assert cfg.in_channels == 8
    tile = _tile(rng)
    tile.extra["intensity"] = rng.uniform(500, 1500, (len(tile), 1)).astype(np.float32)
    p = make_patch(tile, 0, cfg, rng, train=False, stats={"intensity": (500.0, 1500.0)})
    f = p["features"]
    assert f.shape == (cfg.num_points, 8)
    n = f[:, 3:6]
    assert np.allclose(np.linalg.norm(n, axis=1), 1, atol=1e-4)
    xyz = f[:, :3]
    on_lining = np.hypot(xyz[:, 1], xyz[:, 2]) > 2.7
    inward = -(n[on_lining, 1] * xyz[on_lining, 1] + n[on_lining, 2] * xyz[on_lining, 2])
    assert np.mean(inward > 0) > 0.99
    assert f[:, 6].min() >= -0.5 and np.percentile(f[:, 6], 1) == pytest.approx(0, abs=1e-3)
    assert 0 <= f[:, 7].min() and f[:, 7].max() <= 1
    out = RandLANet(cfg)(collate([p]))
    assert out.shape == (1, cfg.num_points, 2)


def test_fine_tuning_on_synthetic_data_records_its_lineage(tiny_data, tmp_path):
    """A model fine-tuned from a synthetic-only model on more synthetic data stays "synthetic
    data only" and names the weights it started from and what they cost."""
    train(_params(tiny_data, tmp_path / "a", epochs=1, steps_per_epoch=2))
    first = json.loads((tmp_path / "a" / "record.json").read_text())
    rec = train(_params(tiny_data, tmp_path / "b", epochs=1, steps_per_epoch=2,
                        init_from=str(tmp_path / "a")))
    assert rec["trained_on"] == "synthetic data only (fine-tuned from a)"
    lin = rec["init_from"]
    assert lin["weights_sha256"] == first["weights_sha256"] == _sha(tmp_path / "a" / "model.pt")
    assert lin["epochs"] == 1 and lin["wall_s"] == pytest.approx(first["wall_s"])
    assert lin["train_data"]["folders"][0]["dataset_hash"] == first["train_data"]["folders"][0][
        "dataset_hash"]
