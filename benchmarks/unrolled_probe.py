"""The probe's own parts of the unrolled network (issue 25): its grid variants, its training on
raw points for a wall-clock budget (cosine learning rate), and the tunnel frame it unrolls in.
The network, the grid and the per-point map are the product's
(:mod:`tunnelclean.model.unrolled`, trained by the train flow with ``--network unrolled``); the
probe trained on every point of a tunnel, the product on its voxels.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

from tunnelclean.model.randlanet import count_parameters
from tunnelclean.model.unrolled import (UnrolledItem, UnrolledNet, cell_channels,  # noqa: F401
                                        crop_batch, evaluate_items, make_item, point_channels,
                                        predict_unrolled, unroll)
from tunnelclean.model.train import class_weights
from tunnelclean.metrics import confusion, scores
from tunnelclean_schemas.model import UnrolledConfig

__all__ = ["VARIANTS", "TrainConfig", "train_unrolled", "tunnel_local", "grid_config",
           "UnrolledItem", "UnrolledNet", "make_item", "cell_channels", "point_channels",
           "predict_unrolled", "unroll"]

log = logging.getLogger(__name__)

#: The configurations the probe screened (round 1 = ``base``; round 2 trained the last, which
#: is the product's default :class:`UnrolledConfig`).
_ROUND1 = dict(env_s=0.25, env_theta=180, env_sharp=False, shape=False, deep=0.0)
VARIANTS = {
    "base": UnrolledConfig(**_ROUND1),
    "shape": UnrolledConfig(**{**_ROUND1, "shape": True}),
    "shape-sharp": UnrolledConfig(**{**_ROUND1, "shape": True, "env_s": 0.10, "env_theta": 360,
                                     "env_sharp": True}),
    "sharp": UnrolledConfig(**{**_ROUND1, "env_s": 0.10, "env_theta": 360, "env_sharp": True}),
    "shape-deep": UnrolledConfig(**{**_ROUND1, "shape": True, "deep": 0.10}),
    "shape-sharp-deep": UnrolledConfig(),
}


def grid_config(ck: dict) -> UnrolledConfig:
    """The configuration of a probe checkpoint (its grid, widths, head and class count)."""
    grid = {k: list(v) if isinstance(v, tuple) else v for k, v in ck.get("grid", {}).items()}
    return UnrolledConfig(**{**_ROUND1, **grid, "widths": list(ck["widths"]),
                             "head": list(ck["head"]), "num_classes": ck["num_classes"]})


def miou_of(cm: np.ndarray) -> float:
    return float(scores(cm, [str(i) for i in range(len(cm))])["miou"])


def _eval_items(model, items, num_classes, every: int = 1) -> np.ndarray:
    return evaluate_items(model, items, np.ones(num_classes), every)[0]


@dataclass
class TrainConfig:
    rows: int = 160               # crop length in fine rows (8 m at 5 cm)
    batch: int = 2                # crops per step
    points: int = 24_000          # points per crop in the loss
    lr: float = 3e-3
    lr_min: float = 1e-4
    weight_decay: float = 1e-4
    budget_s: float = 1800.0      # wall budget of the optimisation (s), cosine schedule over it
    budget_steps: int = 0         # > 0: a step budget instead (cosine over steps; screening)
    steps_per_epoch: int = 100
    val_every: int = 2            # val: every k-th point of each val tunnel
    seed: int = 0
    widths: tuple = (16, 32, 64, 128, 128)
    head: tuple = (64, 32)


def train_unrolled(train: list[UnrolledItem], val: list[UnrolledItem], tc: TrainConfig,
                   num_classes: int = 4, log_fn=print, checkpoint=None) -> tuple[UnrolledNet, dict]:
    """Train on random crops for ``tc.budget_s`` seconds of wall time (cosine learning rate over
    it); evaluate on ``val`` after each epoch; keep the best-val weights. Returns (model, curve)."""
    torch.manual_seed(tc.seed)
    rng = np.random.default_rng(tc.seed)
    model = UnrolledNet(train[0].cfg.model_copy(update={"widths": list(tc.widths),
                                                         "head": list(tc.head),
                                                         "num_classes": num_classes}))
    opt = torch.optim.Adam(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    wt = torch.tensor(class_weights(train, num_classes), dtype=torch.float32)
    curve = {"epochs": [], "params": count_parameters(model), "train_config": asdict(tc),
             "class_weights": wt.tolist()}
    best, best_state = -1.0, None
    t0 = time.perf_counter()
    step, epoch, seen_rows = 0, 0, 0
    total_rows = sum(it.n_rows for it in train)
    done = False
    while not done:
        model.train()
        cm = np.zeros((num_classes, num_classes), np.int64)
        losses, te = [], time.perf_counter()
        for _ in range(tc.steps_per_epoch):
            frac = (step / tc.budget_steps if tc.budget_steps
                    else min((time.perf_counter() - t0) / tc.budget_s, 1.0))
            lr = tc.lr_min + 0.5 * (tc.lr - tc.lr_min) * (1 + math.cos(math.pi * frac))
            for g in opt.param_groups:
                g["lr"] = lr
            crops = [crop_batch(train, rng, tc.rows, tc.points) for _ in range(tc.batch)]
            grid = torch.from_numpy(np.stack([c[0] for c in crops]))
            feat = model.cells(grid)
            logits = torch.cat([model.points(feat[b], torch.from_numpy(c[1]), torch.from_numpy(c[2]))
                                for b, c in enumerate(crops)])
            lab = torch.from_numpy(np.concatenate([c[3] for c in crops]))
            loss = F.cross_entropy(logits, lab, weight=wt)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            cm += confusion(lab.numpy(), logits.argmax(1).numpy(), num_classes)
            step += 1
            seen_rows += tc.rows * tc.batch
            if (step >= tc.budget_steps if tc.budget_steps
                    else time.perf_counter() - t0 >= tc.budget_s):
                done = True
                break
        train_s = time.perf_counter() - te
        tv = time.perf_counter()
        vcm = _eval_items(model, val, num_classes, tc.val_every)
        vm = miou_of(vcm)
        rec = {"epoch": epoch, "step": step, "wall_s": time.perf_counter() - t0,
               "lr": lr, "train_loss": float(np.mean(losses)), "train_miou": miou_of(cm),
               "val_miou": vm, "passes": seen_rows / total_rows, "epoch_train_s": train_s,
               "val_s": time.perf_counter() - tv}
        curve["epochs"].append(rec)
        log_fn(f"epoch {epoch:3d} step {step:5d} {rec['wall_s']:7.0f} s  lr {lr:.2e}  "
               f"loss {rec['train_loss']:.4f}  train mIoU {100 * rec['train_miou']:.2f}  "
               f"val mIoU {100 * vm:.2f}  passes {rec['passes']:.2f}  "
               f"({train_s / max(len(losses), 1):.2f} s/step, val {rec['val_s']:.0f} s)")
        if vm > best:
            best = vm
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            curve["best_epoch"] = epoch
            if checkpoint is not None:
                torch.save({"state": best_state, "widths": tc.widths, "head": tc.head,
                            "num_classes": num_classes, "grid": model.cfg.model_dump()}, checkpoint)
        epoch += 1
    curve["wall_s"] = time.perf_counter() - t0
    curve["steps"] = step
    curve["passes"] = seen_rows / total_rows
    curve["best_val_miou"] = best
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    return model, curve


def tunnel_local(world: np.ndarray):
    """The tunnel frame of a whole cloud as every denoise route fits it (axis sample, centreline)."""
    from tunnelclean.geometry.axis import axis_sample_step, fit_centreline

    cl = fit_centreline(world[:: axis_sample_step(len(world))])
    return cl.to_local(world)
