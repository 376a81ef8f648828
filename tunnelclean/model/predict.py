"""Predicting a whole tile: slabs at half-patch strides, class probabilities averaged where they
overlap (voting), so every voxel gets a prediction. The next batch's neighbour indices are built
on a helper thread while the network runs on the current one (both release the GIL)."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

from tunnelclean_schemas.model import ModelConfig
from tunnelclean.errors import ModelOutputError
from tunnelclean.model.patches import Tile, collate, make_patch, slab_starts, to_device
from tunnelclean.progress import report

__all__ = ["predict_tile"]


@torch.inference_mode()
def predict_tile(model: torch.nn.Module, tile: Tile, cfg: ModelConfig, device="cpu",
                 batch_size: int = 4, stride: float = 0.5, seed: int = 0,
                 stats: dict | None = None, assign: str = "vote") -> np.ndarray:
    """Class probabilities ``(len(tile), C)`` in tile order (float32).

    ``assign="vote"`` averages every slab that holds a point; ``"centre"`` takes each point from
    the one slab in whose middle it lies (the rest of that slab is context), so each point is
    predicted once and the stride sets only how much context its slab gives it."""
    n = len(tile)
    probs = np.zeros((n, cfg.num_classes), dtype=np.float32)
    votes = np.zeros(n, dtype=np.float32)
    starts = slab_starts(n, cfg.num_points, stride)
    owner = _owners(n, starts, cfg.num_points) if assign == "centre" else None
    groups = [starts[a:a + batch_size] for a in range(0, len(starts), batch_size)]
    # one generator per slab: results do not depend on batching or threading
    seeds = np.random.SeedSequence([seed, n]).spawn(len(starts))

    def build(g_index):
        first = g_index * batch_size
        return [make_patch(tile, int(s), cfg, np.random.default_rng(seeds[first + j]), train=False,
                           stats=stats, workers=1) for j, s in enumerate(groups[g_index])]

    with ThreadPoolExecutor(max_workers=1) as pool:
        nxt = pool.submit(build, 0) if groups else None
        for g in range(len(groups)):
            patches = nxt.result()
            nxt = pool.submit(build, g + 1) if g + 1 < len(groups) else None
            batch = to_device(collate(patches), device)
            p = torch.softmax(model(batch).float(), dim=-1).cpu().numpy()
            _check_finite(p)
            for b, patch in enumerate(patches):
                idx = patch["index"]
                if owner is not None:
                    mine = owner[idx] == g * batch_size + b
                    probs[idx[mine]] = p[b][mine]
                    continue
                np.add.at(probs, idx, p[b])
                np.add.at(votes, idx, 1.0)
            report(min((g + 1) * batch_size, len(starts)), len(starts))
    if owner is not None:
        return probs
    return probs / np.maximum(votes, 1)[:, None]


def _owners(n: int, starts: np.ndarray, num_points: int) -> np.ndarray:
    """Per sorted point, the slab whose centre is nearest (a slab always holds its owned points)."""
    centres = starts + 0.5 * min(n, num_points)
    cut = 0.5 * (centres[1:] + centres[:-1])
    return np.searchsorted(cut, np.arange(n), side="right")


def _check_finite(p: np.ndarray) -> None:
    """NaN or infinite scores would label every point by argmax's tie-break: refuse them."""
    finite = np.isfinite(p).all(axis=-1)
    if not finite.all():
        raise ModelOutputError(
            f"the network's class scores are NaN or infinite for {int((~finite).sum()):,} of "
            f"{finite.size:,} points of a batch: its weights are damaged or its training diverged")
