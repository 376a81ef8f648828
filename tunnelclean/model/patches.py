"""From clouds to network inputs: tiles in the tunnel frame, slab patches, per-layer indices.

A *tile* is a voxelised cloud expressed in its tunnel frame ``(s, x, z)`` and sorted by chainage.
A *patch* is a slab: ``num_points`` consecutive points in chainage order, so every patch holds a
whole cross-section (the lining's circle, the pavement, what sits between), the context that
tells a pipe from the lining. Training draws slabs at random positions; inference covers the tile
with slabs at half-patch strides and averages the class probabilities where they overlap, so every
voxel is predicted at least once (interior voxels twice).

Neighbour, pooling and upsampling indices of every layer are computed here with scipy's cKDTree,
in the data loader's worker processes, never in the training loop.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from tunnelclean_schemas.model import ModelConfig

__all__ = ["Tile", "make_tile", "slab_starts", "patch_features", "build_layers", "collate",
           "augment", "PatchDataset", "section_envelope", "SECTION_REF"]

#: Section scale (m) every patch is brought to in the ``section`` frame: a metro ring's radius.
SECTION_REF = 2.75


@dataclass
class Tile:
    """A voxelised cloud in its tunnel frame, sorted by chainage."""

    local: np.ndarray                   # (n, 3) float32: s (from tile start), x, z
    labels: np.ndarray | None           # (n,) int64 class indices (training / evaluation)
    order: np.ndarray                   # (n,) int64: row of each tile point in the caller's array
    extra: dict = field(default_factory=dict)   # name -> (n, c) float32 raw features

    def __len__(self) -> int:
        return len(self.local)


def make_tile(local: np.ndarray, labels: np.ndarray | None = None,
              extra: dict | None = None) -> Tile:
    """Sort points (already in tunnel coordinates) by chainage and shift chainage to start at 0."""
    local = np.asarray(local, dtype=np.float64)
    order = np.argsort(local[:, 0], kind="stable")
    loc = local[order]
    loc[:, 0] -= loc[0, 0]
    ex = {k: np.asarray(v, dtype=np.float32)[order].reshape(len(order), -1)
          for k, v in (extra or {}).items()}
    lab = None if labels is None else np.asarray(labels, dtype=np.int64)[order]
    return Tile(local=loc.astype(np.float32), labels=lab, order=order, extra=ex)


def slab_starts(n: int, num_points: int, stride: float = 0.5) -> np.ndarray:
    """Start indices of slabs covering ``n`` sorted points with the given fractional stride."""
    if n <= num_points:
        return np.array([0])
    step = max(1, int(num_points * stride))
    starts = np.arange(0, n - num_points + 1, step)
    if starts[-1] != n - num_points:
        starts = np.append(starts, n - num_points)
    return starts


def slab_indices(n: int, start: int, num_points: int, rng: np.random.Generator) -> np.ndarray:
    """The slab's tile indices in random order (random sampling keeps a prefix), padded by
    repetition when the tile is smaller than a patch."""
    idx = np.arange(start, min(n, start + num_points))
    if len(idx) < num_points:
        idx = np.concatenate([idx, rng.choice(idx, num_points - len(idx))])
    return rng.permutation(idx)


def _normals(xyz: np.ndarray, neigh: np.ndarray) -> np.ndarray:
    nb = xyz[neigh].astype(np.float64)
    nb -= nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    n = np.linalg.eigh(cov)[1][:, :, 0]
    # orient towards the axis (the patch frame's x = z = 0 line)
    inward = -xyz[:, 1:].astype(np.float64)
    flip = (n[:, 1:] * inward).sum(axis=1) < 0
    n[flip] *= -1
    return n.astype(np.float32)


def section_envelope(xz: np.ndarray, bins: int = 180, q: float = 85.0, close_deg: float = 0.0):
    """The outer surface of a cross-section slab, seen from its axis: per point, how far (m)
    inside the envelope it lies, and the section's scale (median envelope radius, m).

    The envelope is the ``q``-th percentile of the radius in each of ``bins`` angle sectors about
    the axis (the surface the scanner saw, robust to clutter inside and noise outside), median
    filtered over five sectors, empty sectors filled from their neighbours. It depends on neither
    the tunnel's size nor its profile family, so it tells lining from what hangs inside it.
    ``close_deg`` > 0 closes the envelope over that angle (a running maximum, then a running
    minimum): an inward dip narrower than it, such as a pipe lying on the wall that hides the
    wall behind it, is bridged by the wall on either side (the guard's use; the network's
    envelope feature keeps 0).
    """
    xz = np.asarray(xz, dtype=np.float64)
    r = np.hypot(xz[:, 0], xz[:, 1])
    th = np.arctan2(xz[:, 1], xz[:, 0])
    b = np.minimum(((th + np.pi) / (2 * np.pi) * bins).astype(np.int64), bins - 1)
    order = np.argsort(b * 1e4 + np.minimum(r, 9e3), kind="stable")   # by bin, then radius
    counts = np.bincount(b, minlength=bins)
    env = np.full(bins, np.nan)
    start = np.r_[0, np.cumsum(counts)[:-1]]
    ok = counts >= 3
    pos = start[ok] + np.floor((counts[ok] - 1) * q / 100.0).astype(np.int64)
    env[ok] = r[order[pos]]
    if not ok.any():
        return np.zeros(len(r), np.float32), float(np.median(r)) if len(r) else 1.0
    idx = np.arange(bins)
    env = np.interp(idx, idx[ok], env[ok], period=bins)
    pad = np.r_[env[-2:], env, env[:2]]
    env = np.median(np.lib.stride_tricks.sliding_window_view(pad, 5), axis=1)
    half = int(round(close_deg / 2 / (360.0 / bins)))
    if half > 0:
        win = np.lib.stride_tricks.sliding_window_view
        up = win(np.r_[env[-half:], env, env[:half]], 2 * half + 1).max(axis=1)
        env = win(np.r_[up[-half:], up, up[:half]], 2 * half + 1).min(axis=1)
    # linear interpolation between sector centres
    f = (th + np.pi) / (2 * np.pi) * bins - 0.5
    i0 = np.floor(f).astype(np.int64)
    w = f - i0
    e = env[i0 % bins] * (1 - w) + env[(i0 + 1) % bins] * w
    return (e - r).astype(np.float32), float(max(np.median(env), 1e-3))


def patch_features(cfg: ModelConfig, xyz: np.ndarray, extra: dict, neigh0: np.ndarray,
                   stats: dict | None = None, geometry: dict | None = None) -> np.ndarray:
    """Input features of a patch in ``cfg.features`` order (xyz always first). ``geometry``
    carries the patch's ``envelope`` depths (m) and section ``scale`` (m) where features use them."""
    cols = [xyz]
    stats = stats or {}
    geometry = geometry or {}
    for f in cfg.features[1:]:
        if f == "normals":
            cols.append(_normals(xyz, neigh0))
        elif f == "height":
            cols.append((xyz[:, 2:3] - np.percentile(xyz[:, 2], 1)).astype(np.float32))
        elif f == "rgb":
            rgb = extra["rgb"]
            cols.append((rgb / (65535.0 if rgb.max(initial=0) > 255 else 255.0)).astype(np.float32))
        elif f == "intensity":
            lo, hi = stats.get("intensity", (0.0, 1.0))
            cols.append(((extra["intensity"] - lo) / max(hi - lo, 1e-6)).astype(np.float32))
        elif f == "envelope":
            cols.append(np.clip(geometry["envelope"], -0.5, 2.0).reshape(-1, 1).astype(np.float32))
        elif f == "scale":
            val = np.log(geometry["scale"] / SECTION_REF)
            cols.append(np.full((len(xyz), 1), val, dtype=np.float32))
    return np.concatenate(cols, axis=1).astype(np.float32)


def build_layers(xyz: np.ndarray, cfg: ModelConfig, workers: int = 1) -> dict:
    """Per-layer coordinates, K-neighbours, pooling neighbours and nearest-upsampling indices.

    Random sampling keeps the first ``N_i / ratio`` points of layer i (the patch arrived in random
    order); pooling max-pools each kept point over its K neighbours in layer i.
    """
    from scipy.spatial import cKDTree

    pc = np.ascontiguousarray(xyz, dtype=np.float32)
    out = {"xyz": [], "neigh": [], "pool": [], "up": []}
    for r in cfg.ratios:
        k = min(cfg.k, len(pc))
        _, nb = cKDTree(pc).query(pc, k=k, workers=workers)
        nb = nb.reshape(len(pc), k)
        m = max(1, len(pc) // r)
        sub = pc[:m]
        _, up = cKDTree(sub).query(pc, k=1, workers=workers)
        out["xyz"].append(pc)
        out["neigh"].append(nb.astype(np.int64))
        out["pool"].append(nb[:m].astype(np.int64))
        out["up"].append(np.asarray(up, dtype=np.int64).reshape(-1))
        pc = sub
    return out


def augment(xyz: np.ndarray, rng: np.random.Generator, roll_deg: float = 8.0,
            tilt_deg: float = 2.0, scale=(0.95, 1.05), jitter: float = 0.002) -> np.ndarray:
    """Tunnel-aware augmentation in the patch frame (s, x, z): roll about the axis, small tilts,
    mirror across and along the axis, isotropic scale, jitter. The pavement stays at the bottom."""
    a = np.radians(rng.uniform(-roll_deg, roll_deg))
    b = np.radians(rng.uniform(-tilt_deg, tilt_deg))
    c = np.radians(rng.uniform(-tilt_deg, tilt_deg))
    roll = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    pitch = np.array([[np.cos(b), 0, -np.sin(b)], [0, 1, 0], [np.sin(b), 0, np.cos(b)]])
    yaw = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    m = roll @ pitch @ yaw
    flip = np.diag([rng.choice([-1.0, 1.0]), rng.choice([-1.0, 1.0]), 1.0])
    m = m @ flip * rng.uniform(*scale)
    out = xyz.astype(np.float64) @ m.T
    if jitter:
        out += np.clip(rng.normal(0, jitter, out.shape), -3 * jitter, 3 * jitter)
    return out.astype(np.float32)


def make_patch(tile: Tile, start: int, cfg: ModelConfig, rng: np.random.Generator,
               train: bool, stats: dict | None = None, workers: int = 1) -> dict:
    """One network input: slab at ``start``, normalised (chainage centred), optionally augmented."""
    idx = slab_indices(len(tile), start, cfg.num_points, rng)
    xyz = tile.local[idx].astype(np.float32).copy()
    xyz[:, 0] -= 0.5 * (xyz[:, 0].min() + xyz[:, 0].max())
    geometry = {}
    if cfg.frame == "section" or "envelope" in cfg.features or "scale" in cfg.features:
        geometry["envelope"], geometry["scale"] = section_envelope(xyz[:, 1:])
    if cfg.frame == "section":
        xyz *= np.float32(SECTION_REF / geometry["scale"])
    if train:
        xyz = augment(xyz, rng)
    layers = build_layers(xyz, cfg, workers)
    extra = {k: v[idx] for k, v in tile.extra.items()}
    feats = patch_features(cfg, layers["xyz"][0], extra, layers["neigh"][0], stats, geometry)
    patch = {"features": feats, "index": idx, **layers}
    if tile.labels is not None:
        patch["labels"] = tile.labels[idx]
    return patch


def collate(patches: list[dict]) -> dict:
    """Stack patches into a batch; neighbour indices are offset to index the flattened batch."""
    b = len(patches)
    out = {"features": torch.from_numpy(np.stack([p["features"] for p in patches]))}
    nl = len(patches[0]["xyz"])
    out["xyz"], out["neigh"], out["pool"], out["up"] = [], [], [], []
    for i in range(nl):
        n_i = patches[0]["xyz"][i].shape[0]
        n_next = patches[0]["pool"][i].shape[0]
        off = (np.arange(b) * n_i)[:, None, None]
        off_up = (np.arange(b) * n_next)[:, None]
        out["xyz"].append(torch.from_numpy(np.stack([p["xyz"][i] for p in patches])))
        out["neigh"].append(torch.from_numpy(np.stack([p["neigh"][i] for p in patches]) + off))
        out["pool"].append(torch.from_numpy(np.stack([p["pool"][i] for p in patches]) + off))
        out["up"].append(torch.from_numpy(np.stack([p["up"][i] for p in patches]) + off_up))
    out["index"] = torch.from_numpy(np.stack([p["index"] for p in patches]))
    if "labels" in patches[0]:
        out["labels"] = torch.from_numpy(np.stack([p["labels"] for p in patches]))
    return out


def to_device(batch: dict, device) -> dict:
    out = {}
    for k, v in batch.items():
        if isinstance(v, list):
            out[k] = [t.to(device, non_blocking=True) for t in v]
        elif isinstance(v, torch.Tensor):
            out[k] = v.to(device, non_blocking=True)
        else:
            out[k] = v
    return out


class PatchDataset(torch.utils.data.Dataset):
    """Random training slabs. Item ``i`` of epoch ``e`` is drawn from seed (seed, e, i), so an
    epoch is the same whatever the number of loader workers, and a resumed run repeats it."""

    def __init__(self, tiles: list[Tile], cfg: ModelConfig, length: int, seed: int, epoch: int,
                 stats: dict | None = None):
        self.tiles, self.cfg, self.length = tiles, cfg, length
        self.seed, self.epoch, self.stats = seed, epoch, stats
        sizes = np.array([max(1, len(t) - cfg.num_points + 1) for t in tiles], dtype=np.float64)
        self.p = sizes / sizes.sum()

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int) -> dict:
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, i]))
        t = int(rng.choice(len(self.tiles), p=self.p))
        tile = self.tiles[t]
        start = int(rng.integers(0, max(1, len(tile) - self.cfg.num_points + 1)))
        return make_patch(tile, start, self.cfg, rng, train=True, stats=self.stats)
