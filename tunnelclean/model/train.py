"""Training a network on synthetic tiles: class-weighted cross-entropy, Adam with exponential
decay, per-epoch metrics on train and validation, checkpoints that resume, early stopping. The
network is RandLA-Net (patches of voxels) or the unrolled network (crops of the unrolled tunnel,
:mod:`tunnelclean.model.unrolled`); each has a small part here that draws its training steps
and scores the validation tiles, and the loop, the record and the checkpoints are the same.

Randomness is derived from (seed, epoch, step), so a run resumed from its last checkpoint
reproduces the uninterrupted run exactly (on the same device and thread count).
"""
from __future__ import annotations

import json
import logging
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from tunnelclean._version import code_version
from tunnelclean.errors import ConfigError, TunnelcleanError
from tunnelclean.io.common import atomic_path
from tunnelclean.labels import get_scheme
from tunnelclean.metrics import confusion, scores
from tunnelclean.model.patches import PatchDataset, collate, to_device
from tunnelclean.model.labelled_tiles import check_separate, dataset_info, list_samples, load_tiles
from tunnelclean.model.predict import predict_tile
from tunnelclean.model.randlanet import count_parameters
from tunnelclean.model.store import build_network, save_model, write_record
from tunnelclean_schemas.model import UnrolledConfig, model_preset, network_config
from tunnelclean_schemas.train import DEFAULT_VOXEL, TrainParams

__all__ = ["train", "resolve_device", "class_weights", "DEFAULT_LR"]

log = logging.getLogger(__name__)

LAST = "last.pt"
#: Learning rate of each network unless set: RandLA-Net's is the method's; the unrolled
#: network's U-Net with batch norm trains steadily at 0.003 (its probe, benchmarks/).
DEFAULT_LR = {"randla": 0.01, "unrolled": 0.003}


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda asked for, but no CUDA device is available")
    return torch.device(name)


def class_weights(tiles, num_classes: int) -> np.ndarray:
    """Inverse square-root frequency weights (mean 1) against class imbalance."""
    counts = np.zeros(num_classes)
    for t in tiles:
        counts += np.bincount(t.labels, minlength=num_classes)
    freq = counts / max(counts.sum(), 1)
    w = 1.0 / np.sqrt(np.maximum(freq, 1e-6))
    return w / w.mean()


def _seed_torch(seed: int, epoch: int) -> None:
    torch.manual_seed(int(np.random.SeedSequence([seed, epoch + 1, 7]).generate_state(1)[0]))


def _evaluate(model, tiles, cfg, device, num_classes, weights, seed) -> tuple[np.ndarray, float]:
    model.eval()
    cm = np.zeros((num_classes, num_classes), dtype=np.int64)
    losses = []
    for i, tile in enumerate(tiles):
        p = predict_tile(model, tile, cfg, device=device, seed=seed + i)
        cm += confusion(tile.labels, p.argmax(1), num_classes)
        lp = np.log(np.clip(p[np.arange(len(tile)), tile.labels], 1e-7, 1))
        losses.append(-(weights[tile.labels] * lp).sum() / weights[tile.labels].sum())
    return cm, float(np.mean(losses))


class _RandLAPart:
    """RandLA-Net's part of the loop: patches of voxels, scored tile by tile."""

    def __init__(self, model, cfg, tiles, val_tiles, params, device):
        self.model, self.cfg, self.tiles, self.val_tiles = model, cfg, tiles, val_tiles
        self.params, self.device = params, device

    def steps(self, epoch: int):
        """(logits (N, C), labels (N,)) of each training step of ``epoch``."""
        p = self.params
        ds = PatchDataset(self.tiles, self.cfg, p.steps_per_epoch * p.batch_size, p.seed, epoch)
        loader = torch.utils.data.DataLoader(
            ds, batch_size=p.batch_size, shuffle=False, collate_fn=collate,
            num_workers=p.loader_workers, persistent_workers=False,
            prefetch_factor=4 if p.loader_workers else None)
        for batch in loader:
            batch = to_device(batch, self.device)
            logits = self.model(batch)
            yield logits.reshape(-1, self.cfg.num_classes), batch["labels"].reshape(-1)

    def evaluate(self, weights, seed: int):
        return _evaluate(self.model, self.val_tiles, self.cfg, self.device, self.cfg.num_classes,
                         weights, seed)


class _UnrolledPart:
    """The unrolled network's part: every tile unrolled once; a step is ``batch_size`` random
    crops of ``cfg.rows`` cells (mirrored at random), drawn from (seed, epoch)."""

    def __init__(self, model, cfg, tiles, val_tiles, params, device):
        from tunnelclean.model.unrolled import make_item

        self.model, self.cfg, self.params, self.device = model, cfg, params, device
        self.items = [make_item(t.local, t.labels, cfg) for t in tiles]
        self.val_items = [make_item(t.local, t.labels, cfg) for t in val_tiles]

    def steps(self, epoch: int):
        from tunnelclean.model.unrolled import crop_batch

        p, cfg, dev = self.params, self.cfg, self.device
        rng = np.random.default_rng(np.random.SeedSequence([p.seed, epoch + 1, 11]))
        for _ in range(p.steps_per_epoch):
            crops = [crop_batch(self.items, rng, cfg.rows, cfg.points) for _ in range(p.batch_size)]
            feat = self.model.cells(torch.from_numpy(np.stack([c[0] for c in crops])).to(dev))
            logits = torch.cat([self.model.points(feat[b], torch.from_numpy(c[1]).to(dev),
                                                  torch.from_numpy(c[2]).to(dev))
                                for b, c in enumerate(crops)])
            yield logits, torch.from_numpy(np.concatenate([c[3] for c in crops])).to(dev)

    def evaluate(self, weights, seed: int):
        from tunnelclean.model.unrolled import evaluate_items

        return evaluate_items(self.model, self.val_items, weights, device=self.device)


def _plot(history: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    for key, a in zip(("loss", "oa", "miou"), ax):
        a.plot(ep, [h[f"train_{key}"] for h in history], "o-", label="train")
        a.plot(ep, [h[f"val_{key}"] for h in history], "s-", label="validation")
        a.set_xlabel("epoch")
        a.set_title({"loss": "loss", "oa": "overall accuracy", "miou": "mIoU"}[key])
        a.grid(alpha=0.3)
        a.legend()
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def _write_log(history: list[dict], out: Path) -> None:
    import pandas as pd

    df = pd.DataFrame(history)
    with atomic_path(out / "metrics.csv") as tmp:
        df.to_csv(tmp, index=False)
    with atomic_path(out / "metrics.parquet") as tmp:
        df.to_parquet(tmp, index=False)


def _trained_on(params: TrainParams, info: dict, base_rec: dict | None) -> str:
    """What the weights have seen: "synthetic data only" while every step (and the starting
    model's, when fine-tuning) used the generator's own labels (each training folder holds the
    generator's manifest: ``info``, :func:`dataset_info`); otherwise the user's clouds."""
    synthetic = params.labels == "codes" and all(f.get("preset") for f in info["folders"])
    if base_rec is None:
        return "synthetic data only" if synthetic else f"labelled clouds {[str(d) for d in params.data]}"
    if synthetic and str(base_rec.get("trained_on", "")).startswith("synthetic data only"):
        return f"synthetic data only (fine-tuned from {base_rec.get('name', params.init_from)})"
    return f"fine-tuned from {params.init_from} on {[str(d) for d in params.data]}"


def _scheme_of_model(name_or_path: str | None) -> str | None:
    """The class scheme a model to fine-tune from was trained in (its record), or None."""
    if not name_or_path:
        return None
    from tunnelclean.model.store import read_json_record, resolve_model_dir

    try:
        return read_json_record(resolve_model_dir(name_or_path)).get("scheme")
    except TunnelcleanError:
        return None          # load_model below says what is wrong with it


def _check_same_setup(out: Path, network: str, cfg, voxel: float, train_files, val_files) -> None:
    """Resuming continues the run the folder holds: the same network, configuration, voxel and
    data, or the record would describe epochs that were trained on something else."""
    from tunnelclean.model.store import read_json_record

    try:
        prev = read_json_record(out)
    except TunnelcleanError:
        return                             # no record yet: the checkpoint load checks the shapes
    now = {"network": network, "model": cfg.model_dump(mode="json"), "voxel": voxel,
           "train_files": [p.name for p in train_files], "val_files": [p.name for p in val_files]}
    differ = [k for k, v in now.items() if k in prev and prev[k] != v]
    if differ:
        raise ConfigError(f"{out}: holds a training run of another setup ({', '.join(differ)} "
                          "differ from this command's); resuming needs the same network, "
                          "configuration, voxel and data: pass --no-resume to start over in it, "
                          "or another --out")


def train(params: TrainParams, progress=None) -> dict:
    """Train (or resume) and return the training record; writes weights, record, log and plot."""
    t_start = time.perf_counter()
    out = Path(params.out)
    if params.threads:
        torch.set_num_threads(params.threads)
    device = resolve_device(params.device)
    hashes: dict[str, str] = {}              # every sample's content hash, read once
    info = dataset_info(params.data, hashes)
    vinfo = dataset_info(params.val, hashes)
    scheme_name = params.scheme or info["scheme"] or _scheme_of_model(params.init_from)
    if scheme_name is None:
        raise ConfigError("cannot tell the class scheme of the data (labelled clouds, not the "
                          "generator's folders); pass --scheme, e.g. --scheme wuxi, or "
                          "--init-from a model of that scheme")
    if vinfo["scheme"] not in (None, scheme_name):
        raise ConfigError(f"validation data is scheme {vinfo['scheme']!r}, training {scheme_name!r}")
    scheme = get_scheme(scheme_name)
    init = base_rec = None
    network = params.network
    if params.init_from:
        from tunnelclean.model.store import load_model

        base, base_rec = load_model(params.init_from, scheme=scheme_name)
        init = base.state_dict()
        cfg = network_config(base_rec["model"])
        network = "unrolled" if isinstance(cfg, UnrolledConfig) else "randla"
        if params.network == "unrolled" and network != "unrolled":
            raise ConfigError(f"--init-from {params.init_from} is a RandLA-Net model: an unrolled "
                              "network cannot start from its weights")
        voxel = params.voxel or base_rec["voxel"]
    elif network == "unrolled":
        cfg = UnrolledConfig(**{**params.model, "num_classes": scheme.num_classes})
        voxel = params.voxel or DEFAULT_VOXEL[scheme_name]
    else:
        cfg = model_preset(params.preset, num_classes=scheme.num_classes, **params.model)
        voxel = params.voxel or DEFAULT_VOXEL[scheme_name]
    lr = params.lr or DEFAULT_LR[network]
    train_files = list_samples(params.data)
    val_files = list_samples(params.val)[: params.max_val_tiles]
    repeats = check_separate(train_files, val_files, hashes)
    if params.resume and (out / LAST).exists():
        _check_same_setup(out, network, cfg, voxel, train_files, val_files)
    out.mkdir(parents=True, exist_ok=True)     # after the checks: a refused run leaves no folder
    t0 = time.perf_counter()
    workers = max(1, min(os.cpu_count() or 1, 4))
    tiles = load_tiles(train_files, scheme, voxel, cfg.features, workers=workers,
                       labels_spec=params.labels)
    val_tiles = load_tiles(val_files, scheme, voxel, cfg.features, workers=workers,
                           labels_spec=params.labels)
    load_s = time.perf_counter() - t0
    weights = class_weights(tiles, scheme.num_classes)
    wt = torch.tensor(weights, dtype=torch.float32, device=device)

    _seed_torch(params.seed, -1)          # initial weights from the run's seed
    model = build_network(cfg).to(device)
    if init is not None:
        model.load_state_dict(init)
    part = (_UnrolledPart if network == "unrolled" else _RandLAPart)(
        model, cfg, tiles, val_tiles, params, device)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=params.lr_decay)
    history: list[dict] = []
    best, best_epoch, bad, start_epoch = -1.0, -1, 0, 0
    prior_wall = 0.0
    last = out / LAST
    if params.resume and last.exists():
        ck = torch.load(last, map_location=device, weights_only=True)
        try:
            model.load_state_dict(ck["model"])
        except RuntimeError:
            raise ConfigError(f"{last}: a checkpoint of another network configuration; pass "
                              "--no-resume to start over in this folder, or another --out") from None
        opt.load_state_dict(ck["optim"])
        sched.load_state_dict(ck["sched"])
        history = [dict(h) for h in ck["history"]]
        best, best_epoch, bad = float(ck["best"]), int(ck["best_epoch"]), int(ck["bad"])
        start_epoch = int(ck["epoch"]) + 1
        prior_wall = float(ck.get("wall_s", 0.0))
        log.info("resuming from epoch %d (best val mIoU %.4f)", start_epoch, best)

    record = {
        "name": params.name or out.name, "scheme": scheme.name, "classes": list(scheme.classes),
        "codes": list(scheme.codes), "network": network, "model": cfg.model_dump(mode="json"),
        "preset": params.preset if network == "randla" else None, "lr": lr,
        "features": list(cfg.features), "voxel": voxel, "seed": params.seed,
        "params": params.model_dump(mode="json"), "train_data": info, "val_data": vinfo,
        "train_files": [p.name for p in train_files], "val_files": [p.name for p in val_files],
        "repeated_samples": repeats,
        "n_train_voxels": int(sum(len(t) for t in tiles)),
        "n_val_voxels": int(sum(len(t) for t in val_tiles)),
        "class_weights": weights.tolist(), "parameters": count_parameters(model),
        "code_version": code_version(), "device": str(device), "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "cpus": os.cpu_count()},
        "trained_on": _trained_on(params, info, base_rec),
    }
    if base_rec is not None:     # the lineage: what the starting weights were and what they cost
        record["init_from"] = {k: base_rec.get(k) for k in (
            "name", "weights_sha256", "trained_on", "train_data", "best_epoch", "val_miou", "wall_s")}
        record["init_from"]["epochs"] = len(base_rec.get("history") or [])
        record["init_from"]["arg"] = params.init_from
    stopped = "epochs"
    for epoch in range(start_epoch, params.epochs):
        te = time.perf_counter()
        _seed_torch(params.seed, epoch)
        model.train()
        cm = np.zeros((scheme.num_classes,) * 2, dtype=np.int64)
        loss_sum = 0.0
        for logits, labels in part.steps(epoch):
            loss = F.cross_entropy(logits, labels, weight=wt)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            loss_sum += float(loss.detach())
            cm += confusion(labels.cpu().numpy(), logits.argmax(-1).cpu().numpy(),
                            scheme.num_classes)
        sched.step()
        tr = scores(cm, list(scheme.classes))
        vcm, vloss = part.evaluate(weights, params.seed)
        va = scores(vcm, list(scheme.classes))
        row = {"epoch": epoch, "lr": opt.param_groups[0]["lr"],
               "train_loss": loss_sum / max(1, params.steps_per_epoch), "train_oa": tr["oa"],
               "train_miou": tr["miou"], "val_loss": vloss, "val_oa": va["oa"],
               "val_miou": va["miou"], "epoch_s": time.perf_counter() - te}
        row.update({f"train_iou_{k}": v for k, v in tr["iou"].items()})
        row.update({f"val_iou_{k}": v for k, v in va["iou"].items()})
        history.append(row)
        improved = va["miou"] > best
        if improved:
            best, best_epoch, bad = va["miou"], epoch, 0
            save_model(out, model, {**record, "best_epoch": epoch, "val_miou": best,
                                    "val_confusion": vcm.tolist()})
        else:
            bad += 1
        wall = prior_wall + time.perf_counter() - t_start
        with atomic_path(last) as tmp:
            torch.save({"model": model.state_dict(), "optim": opt.state_dict(),
                        "sched": sched.state_dict(), "epoch": epoch, "best": best,
                        "best_epoch": best_epoch, "bad": bad, "history": history, "wall_s": wall},
                       tmp)
        _write_log(history, out)
        _plot(history, out / "training.png", f"{record['name']}: {scheme.name} scheme, " + (
            f"preset {params.preset}" if network == "randla" else "unrolled network"))
        if progress:
            progress(row)
        log.info("epoch %d: train mIoU %.4f, val mIoU %.4f (%.0f s)", epoch, tr["miou"], va["miou"],
                 row["epoch_s"])
        if bad >= params.patience:
            stopped = "early stopping"
            break
        if params.max_minutes and wall / 60.0 >= params.max_minutes:
            stopped = "time budget"
            break
    wall = prior_wall + time.perf_counter() - t_start
    final = {**record, "history": history, "best_epoch": best_epoch, "val_miou": best,
             "stopped": stopped, "wall_s": wall, "load_s": load_s}
    if (out / "record.json").exists():
        prev = json.loads((out / "record.json").read_text())
        final["val_confusion"] = prev.get("val_confusion")
    write_record(out, final)
    return final
