"""A segmentation network on the tunnel unrolled in its section frame (prototype of issue 25).

Every point of a tile in the tunnel frame ``(s, x, z)`` gets an angle ``theta`` about the
centreline (x, z are already relative to it) and a radius ``r``. The *envelope* is a robust outer
radius per (chainage, angle): the ``q``-th percentile of ``r`` on a coarse grid (0.25 m x 2 deg),
gaps filled, median-smoothed; a point's *depth* is envelope minus ``r`` (m inside the lining's
surface). A fine grid (5 cm of chainage x ``n_theta`` angle cells) holds per-cell features (counts,
a depth histogram, depth statistics, the envelope's shape); a small 2D U-Net with circular padding
along the angle gives every cell a context feature several metres wide; a per-point head joins the
cell feature (sampled bilinearly at the point's (s, theta)) with the point's own depth and offsets,
so each point gets its own label and the map back is exact (no voxels).

Round 2 options of :class:`GridConfig`: ``shape`` adds the local shape of each cell's 3 x 3
neighbourhood (a PCA of the points' 3D coordinates from summed moments: the normal's radial and
axial components, linearity, planarity, thickness) and per point its offset from that plane and
from the cell's median depth; ``env_sharp`` keeps the raw percentile where it lies outside the
median-filtered envelope, so box corners are not rounded off; ``deep`` (m) adds a second layer
of the same grid holding only the points deeper than it (equipment hanging inside the section):
its count, depth statistics and local shape, and per point its offsets from them.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["GridConfig", "VARIANTS", "Unrolled", "unroll", "envelope_grid", "UNet2D",
           "UnrolledNet", "UnrolledItem", "make_item", "crop_batch", "train_unrolled",
           "predict_unrolled", "tunnel_local", "UnrolledMethod", "cell_channels", "point_channels",
           "grid_config", "count_parameters"]

log = logging.getLogger(__name__)

#: Per-cell input channels, in order (the constant-along-chainage ones last: see crop_batch).
_CELL_BASE = ("occupied", "count", "h_out", "h_surf", "h_2_10", "h_10_30", "h_30_100",
              "h_100", "d_mean", "d_min", "d_max", "d_std", "z_mean", "env_log", "env_z", "env_x")
_CELL_SHAPE = ("n_radial", "n_axial", "linearity", "planarity", "thickness", "shape_ok")
_CELL_CONST = ("sin", "cos", "log_scale")
#: Per-point input channels of the head, in order.
_POINT_BASE = ("depth", "depth_fine", "d_minus_min", "d_minus_mean", "r", "z", "x", "off_s",
               "off_t", "count")
_POINT_SHAPE = ("d_minus_median", "plane_off")
_CELL_DEEP = ("deep_count", "deep_mean", "deep_std", "deep_min") + tuple(
    "deep_" + c for c in _CELL_SHAPE)
_POINT_DEEP = ("d_minus_deep_mean", "deep_plane_off")
#: Channels whose sign flips under the across mirror (x -> -x).
_CELL_ODD = ("env_x", "cos")
_POINT_ODD = ("x", "off_t")
#: Section scale (m) a metro ring's radius: features are relative to it (as the RandLA route).
SECTION_REF = 2.75


@dataclass(frozen=True)
class GridConfig:
    """Cells and envelope of the unrolled grid (metres, angle cells per turn)."""

    cell_s: float = 0.05          # fine cells along the chainage (m)
    n_theta: int = 384            # fine cells per turn (0.94 deg; 4.5 cm of arc at 2.75 m)
    env_s: float = 0.25           # envelope cells along the chainage (m)
    env_theta: int = 180          # envelope cells per turn (2 deg)
    env_q: float = 85.0           # envelope percentile of r per envelope cell
    env_min_points: int = 3
    depth_edges: tuple = (-0.03, 0.03, 0.10, 0.30, 1.0)   # histogram bins (m)
    depth_clip: tuple = (-0.5, 3.0)
    multiple: int = 16            # rows padded to a multiple (the U-Net's downsampling)
    env_sharp: bool = False       # max(median-filtered, raw percentile): corners not rounded
    shape: bool = False           # local shape channels (3 x 3 cell PCA) and point offsets
    deep: float = 0.0             # > 0: a second layer of the points deeper than this (m)


#: The configurations the probe screens (round 1 = ``base``).
VARIANTS = {
    "base": GridConfig(),
    "shape": GridConfig(shape=True),
    "shape-sharp": GridConfig(shape=True, env_s=0.10, env_theta=360, env_sharp=True),
    "sharp": GridConfig(env_s=0.10, env_theta=360, env_sharp=True),
    "shape-deep": GridConfig(shape=True, deep=0.10),
    "shape-sharp-deep": GridConfig(shape=True, env_s=0.10, env_theta=360, env_sharp=True,
                                   deep=0.10),
}


def cell_channels(cfg: GridConfig) -> tuple:
    return (_CELL_BASE + (_CELL_SHAPE if cfg.shape else ()) + (_CELL_DEEP if cfg.deep else ())
            + _CELL_CONST)


def point_channels(cfg: GridConfig) -> tuple:
    return _POINT_BASE + (_POINT_SHAPE if cfg.shape else ()) + (_POINT_DEEP if cfg.deep else ())


def grid_config(d: dict) -> GridConfig:
    """A GridConfig from its ``asdict`` (tuples restored)."""
    return GridConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


@dataclass
class Unrolled:
    """One tile unrolled: the cell grid, and per point its cell coordinates and head features."""

    grid: np.ndarray          # (C, n_s, n_theta) float32
    uv: np.ndarray            # (n, 2) float32: row, column in cell-centre units
    pfeat: np.ndarray         # (n, P) float32
    row: np.ndarray           # (n,) int32 fine row of each point
    col: np.ndarray           # (n,) int32 fine column
    depth: np.ndarray         # (n,) float32 m inside the envelope
    scale: float              # median envelope radius (m)
    s0: float                 # chainage of row 0's start (m)


def _fill_periodic(row: np.ndarray) -> np.ndarray:
    ok = np.isfinite(row)
    idx = np.arange(len(row))
    return np.interp(idx, idx[ok], row[ok], period=len(row))


def envelope_grid(s: np.ndarray, theta: np.ndarray, r: np.ndarray, cfg: GridConfig):
    """The envelope on the coarse grid ``(rows, env_theta)`` (m): the ``env_q`` percentile of
    ``r`` per cell with enough points; rows at least half full are filled along the angle,
    the rest of the gaps along the chainage; median filtered (3 rows x 5 angle cells)."""
    from scipy.ndimage import median_filter

    T = cfg.env_theta
    rows = np.floor(s / cfg.env_s).astype(np.int64)
    R = int(rows.max()) + 1 if len(rows) else 1
    cols = np.minimum(((theta + np.pi) / (2 * np.pi) * T).astype(np.int64), T - 1)
    cell = rows * T + cols
    order = np.lexsort((r, cell))
    counts = np.bincount(cell, minlength=R * T)
    start = np.r_[0, np.cumsum(counts)[:-1]]
    ok = counts >= cfg.env_min_points
    env = np.full(R * T, np.nan)
    pos = start[ok] + np.floor((counts[ok] - 1) * cfg.env_q / 100.0).astype(np.int64)
    env[ok] = r[order[pos]]
    env = env.reshape(R, T)
    if not np.isfinite(env).any():
        med = float(np.median(r)) if len(r) else 1.0
        return np.full((R, T), med), med
    valid = np.isfinite(env)
    raw = env.copy()
    full = valid.mean(axis=1) >= 0.5
    for i in np.flatnonzero(full):
        env[i] = _fill_periodic(env[i])
    good = np.flatnonzero(full) if full.any() else np.flatnonzero(valid.any(axis=1))
    if not full.any():
        for i in good:
            env[i] = _fill_periodic(env[i])
    miss = ~np.isfinite(env)
    if miss.any():
        ridx = np.arange(R)
        for j in np.flatnonzero(miss.any(axis=0)):
            env[miss[:, j], j] = np.interp(ridx[miss[:, j]], good, env[good, j])
    pad = np.pad(env, ((1, 1), (0, 0)), mode="edge")
    pad = np.pad(pad, ((0, 0), (2, 2)), mode="wrap")
    env = median_filter(pad, size=(3, 5), mode="nearest")[1:-1, 2:-2]
    if cfg.env_sharp:
        env = np.fmax(env, raw)                 # raw is NaN where the cell had too few points
    return env, float(np.median(env))


def _bilinear_env(env: np.ndarray, fr: np.ndarray, fc: np.ndarray) -> np.ndarray:
    """Envelope at fractional (row, column) cell-centre coordinates: clamped rows, wrapped columns."""
    R, T = env.shape
    fr = np.clip(fr, 0, R - 1)
    r0 = np.minimum(np.floor(fr).astype(np.int64), max(R - 2, 0))
    wr = fr - r0
    r1 = np.minimum(r0 + 1, R - 1)
    c0 = np.floor(fc).astype(np.int64)
    wc = fc - c0
    c0 %= T
    c1 = (c0 + 1) % T
    return ((env[r0, c0] * (1 - wc) + env[r0, c1] * wc) * (1 - wr)
            + (env[r1, c0] * (1 - wc) + env[r1, c1] * wc) * wr)


def _box3(a: np.ndarray, n_s: int, T: int) -> np.ndarray:
    """Sums over each cell's 3 x 3 neighbourhood of ``a (k, n_s * T)``: circular along the
    angle, zero beyond the first and last rows."""
    g = a.reshape(-1, n_s, T)
    g = g + np.roll(g, 1, axis=2) + np.roll(g, -1, axis=2)
    out = g.copy()
    out[:, 1:] += g[:, :-1]
    out[:, :-1] += g[:, 1:]
    return out.reshape(a.shape)


def _shape_features(p: np.ndarray, cell: np.ndarray, n_s: int, T: int, th_c: np.ndarray,
                    min_points: int = 4):
    """Local shape per fine cell from the PCA of its 3 x 3 neighbourhood's points ``p (n, 3)``
    (s, x, z; m), from summed first and second moments. Returns the cell channels
    ``(6, M)`` (|n . radial|, |n . axis|, linearity, planarity, thickness / 5 cm, ok) and per
    point its signed offset from the neighbourhood's plane (m, + outward)."""
    M = n_s * T
    if not len(p):
        return np.zeros((len(_CELL_SHAPE), M)), np.zeros(0)
    c0 = p.mean(axis=0)
    q = p - c0
    mom = [np.bincount(cell, minlength=M).astype(np.float64)]
    mom += [np.bincount(cell, weights=q[:, i], minlength=M) for i in range(3)]
    pairs = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    mom += [np.bincount(cell, weights=q[:, i] * q[:, j], minlength=M) for i, j in pairs]
    mom = _box3(np.stack(mom), n_s, T)
    n = mom[0]
    ok = n >= min_points
    out = np.zeros((len(_CELL_SHAPE), M))
    normal = np.zeros((M, 3))
    mean = np.zeros((M, 3))
    if ok.any():
        k = n[ok]
        mu = mom[1:4, ok].T / k[:, None]
        cov = np.empty((len(k), 3, 3))
        for (i, j), m in zip(pairs, mom[4:, ok]):
            cov[:, i, j] = cov[:, j, i] = m / k - mu[:, i] * mu[:, j]
        lam, vec = np.linalg.eigh(cov)                  # ascending
        lam = np.maximum(lam, 0.0)
        l1 = np.maximum(lam[:, 2], 1e-12)
        nv = vec[:, :, 0]
        radial = np.stack([np.zeros(ok.sum()), np.cos(th_c[ok]), np.sin(th_c[ok])], axis=1)
        nr = (nv * radial).sum(1)
        nv *= np.where(nr < 0, -1.0, 1.0)[:, None]          # outward
        out[0, ok] = np.abs(nr)
        out[1, ok] = np.abs(nv[:, 0])
        out[2, ok] = (lam[:, 2] - lam[:, 1]) / l1
        out[3, ok] = (lam[:, 1] - lam[:, 0]) / l1
        out[4, ok] = np.minimum(np.sqrt(lam[:, 0]) / 0.05, 3.0)
        out[5, ok] = 1.0
        normal[ok], mean[ok] = nv, mu
    plane_off = ((q - mean[cell]) * normal[cell]).sum(1)
    return out, np.clip(plane_off, -0.5, 0.5)


def unroll(local: np.ndarray, cfg: GridConfig = GridConfig()) -> Unrolled:
    """Grid one tile's points (tunnel frame, m) on the unrolled (chainage, angle) grid."""
    local = np.asarray(local, dtype=np.float64)
    s, x, z = local[:, 0], local[:, 1], local[:, 2]
    s0 = float(s.min()) if len(s) else 0.0
    s = s - s0
    r = np.hypot(x, z)
    th = np.arctan2(z, x)
    env_c, scale = envelope_grid(s, th, r, cfg)
    T, Te = cfg.n_theta, cfg.env_theta
    tfrac = (th + np.pi) / (2 * np.pi)
    env_p = _bilinear_env(env_c, s / cfg.env_s - 0.5, tfrac * Te - 0.5)
    depth = np.clip(env_p - r, *cfg.depth_clip)

    # fine grid
    fr = s / cfg.cell_s
    row = np.floor(fr).astype(np.int64)
    n_s = int(row.max()) + 1 if len(row) else 1
    n_s = int(math.ceil(n_s / cfg.multiple) * cfg.multiple)
    fc = tfrac * T
    col = np.minimum(fc.astype(np.int64), T - 1)
    cell = row * T + col
    M = n_s * T
    cnt = np.bincount(cell, minlength=M).astype(np.float64)
    occ = cnt > 0
    safe = np.maximum(cnt, 1)
    med = float(np.median(cnt[occ])) if occ.any() else 1.0
    countn = np.where(occ, np.log1p(cnt) - np.log1p(med), 0.0)
    nb = len(cfg.depth_edges) + 1
    b = np.searchsorted(np.asarray(cfg.depth_edges), depth)
    hist = np.bincount(cell * nb + b, minlength=M * nb).reshape(M, nb) / safe[:, None]
    d_mean = np.bincount(cell, weights=depth, minlength=M) / safe
    d_sq = np.bincount(cell, weights=depth * depth, minlength=M) / safe
    d_std = np.sqrt(np.maximum(d_sq - d_mean ** 2, 0.0))
    d_min = np.full(M, np.inf)
    np.minimum.at(d_min, cell, depth)
    d_max = np.full(M, -np.inf)
    np.maximum.at(d_max, cell, depth)
    d_min[~occ] = 0.0
    d_max[~occ] = 0.0
    z_mean = np.bincount(cell, weights=z, minlength=M) / safe / scale
    # the envelope at the fine cells' centres: the section's shape
    rr, cc = np.meshgrid((np.arange(n_s) + 0.5) * cfg.cell_s / cfg.env_s - 0.5,
                         (np.arange(T) + 0.5) / T * Te - 0.5, indexing="ij")
    env_f = _bilinear_env(env_c, rr.ravel(), cc.ravel())
    th_c = np.tile((np.arange(T) + 0.5) / T * 2 * np.pi - np.pi, n_s)
    chans = [occ.astype(np.float64), countn, *hist.T, d_mean, d_min, d_max, d_std, z_mean,
             np.log(env_f / scale), env_f * np.sin(th_c) / scale, env_f * np.cos(th_c) / scale]
    pts = [depth, np.clip(depth, -0.1, 0.1) * 10.0, depth - d_min[cell], depth - d_mean[cell],
           r / scale, z / scale, x / scale, fr - row - 0.5, fc - col - 0.5, countn[cell]]
    if cfg.shape:
        sxz = np.stack([s, x, z], axis=1)
        shp, plane_off = _shape_features(sxz, cell, n_s, T, th_c)
        chans += list(shp)
        order = np.lexsort((depth, cell))
        start = np.r_[0, np.cumsum(cnt.astype(np.int64))[:-1]]
        d_med = np.zeros(M)
        d_med[occ] = depth[order[start[occ] + (cnt[occ].astype(np.int64) - 1) // 2]]
        pts += [np.clip(depth - d_med[cell], -0.5, 0.5), plane_off * 10.0]
    if cfg.deep:
        deep = depth > cfg.deep
        dcell, dd = cell[deep], depth[deep]
        dcnt = np.bincount(dcell, minlength=M).astype(np.float64)
        dsafe = np.maximum(dcnt, 1)
        dmean = np.bincount(dcell, weights=dd, minlength=M) / dsafe
        dstd = np.sqrt(np.maximum(np.bincount(dcell, weights=dd * dd, minlength=M) / dsafe
                                  - dmean ** 2, 0.0))
        dmin = np.full(M, np.inf)
        np.minimum.at(dmin, dcell, dd)
        dmin[dcnt == 0] = 0.0
        pts_deep = (sxz if cfg.shape else np.stack([s, x, z], axis=1))[deep]
        dshp, doff = _shape_features(pts_deep, dcell, n_s, T, th_c)
        chans += [np.log1p(dcnt), dmean, dstd, dmin, *dshp]
        poff = np.zeros(len(depth))
        poff[deep] = doff
        pts += [np.where(deep, np.clip(depth - dmean[cell], -1.0, 1.0), 0.0), poff * 10.0]
    chans += [np.sin(th_c), np.cos(th_c), np.full(M, np.log(scale / SECTION_REF))]
    grid = np.stack(chans).reshape(len(chans), n_s, T).astype(np.float32)
    pfeat = np.empty((len(depth), len(pts)), np.float32)
    for i, a in enumerate(pts):
        pfeat[:, i] = a
    uv = np.stack([fr - 0.5, fc - 0.5], axis=1).astype(np.float32)
    return Unrolled(grid=grid, uv=uv, pfeat=pfeat, row=row.astype(np.int32),
                    col=col.astype(np.int32), depth=depth.astype(np.float32), scale=scale, s0=s0)


# --- the network ------------------------------------------------------------------------------

class CircConv(nn.Module):
    """3x3 convolution, circular along the angle (last axis), zero-padded along the chainage."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, padding=0, bias=False)

    def forward(self, x):
        x = F.pad(x, (1, 1, 0, 0), mode="circular")
        return self.conv(F.pad(x, (0, 0, 1, 1)))


class Block(nn.Sequential):
    def __init__(self, cin: int, cout: int):
        super().__init__(CircConv(cin, cout), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                         CircConv(cout, cout), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class UNet2D(nn.Module):
    """Encoder-decoder over the unrolled grid: ``widths`` per level, max-pool down, nearest up."""

    def __init__(self, cin: int, widths=(16, 32, 64, 128, 128)):
        super().__init__()
        self.enc = nn.ModuleList()
        c = cin
        for w in widths:
            self.enc.append(Block(c, w))
            c = w
        self.dec = nn.ModuleList(Block(widths[i + 1] + widths[i], widths[i])
                                 for i in reversed(range(len(widths) - 1)))

    def forward(self, x):
        skips = []
        for i, blk in enumerate(self.enc):
            if i:
                x = F.max_pool2d(x, 2)
            x = blk(x)
            skips.append(x)
        for j, blk in enumerate(self.dec):
            skip = skips[-2 - j]
            x = F.interpolate(x, size=skip.shape[-2:], mode="nearest")
            x = blk(torch.cat([x, skip], 1))
        return x


def sample_cells(feat: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples ``(n, C)`` of ``feat (C, H, W)`` at ``uv (n, 2)`` (row, column in
    cell-centre units): rows clamped, columns wrapped (the angle is periodic)."""
    C, H, W = feat.shape
    flat = feat.reshape(C, H * W)
    fr = uv[:, 0].clamp(0, H - 1)
    r0 = fr.floor().clamp(max=max(H - 2, 0))
    wr = (fr - r0)[None]
    r0 = r0.long()
    r1 = (r0 + 1).clamp(max=H - 1)
    fc = uv[:, 1]
    c0f = fc.floor()
    wc = (fc - c0f)[None]
    c0 = c0f.long() % W
    c1 = (c0 + 1) % W
    g = lambda rr, cc: flat.index_select(1, rr * W + cc)     # noqa: E731
    return (((g(r0, c0) * (1 - wc) + g(r0, c1) * wc) * (1 - wr)
             + (g(r1, c0) * (1 - wc) + g(r1, c1) * wc) * wr)).T


class UnrolledNet(nn.Module):
    """U-Net over cells plus a per-point MLP head -> class logits per point."""

    def __init__(self, num_classes: int = 4, widths=(16, 32, 64, 128, 128), head=(64, 32),
                 cfg: GridConfig = GridConfig()):
        super().__init__()
        self.cfg = cfg
        self.unet = UNet2D(len(cell_channels(cfg)), widths)
        layers, c = [], widths[0] + len(point_channels(cfg))
        for h in head:
            layers += [nn.Linear(c, h), nn.ReLU(inplace=True)]
            c = h
        layers.append(nn.Linear(c, num_classes))
        self.head = nn.Sequential(*layers)
        self.widths, self.head_dims, self.num_classes = tuple(widths), tuple(head), num_classes

    def cells(self, grid: torch.Tensor) -> torch.Tensor:
        return self.unet(grid)

    def points(self, feat: torch.Tensor, uv: torch.Tensor, pfeat: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([sample_cells(feat, uv), pfeat], 1))


def count_parameters(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))


# --- data and training --------------------------------------------------------------------------

@dataclass
class UnrolledItem:
    """One training tunnel, unrolled, its points sorted by fine row (a crop is a slice)."""

    grid: np.ndarray
    uv: np.ndarray
    pfeat: np.ndarray
    row: np.ndarray
    labels: np.ndarray
    name: str = ""
    cfg: GridConfig = field(default_factory=GridConfig)

    @property
    def n_rows(self) -> int:
        return self.grid.shape[1]


def make_item(local: np.ndarray, labels: np.ndarray, cfg: GridConfig = GridConfig(),
              name: str = "") -> UnrolledItem:
    u = unroll(local, cfg)
    order = np.argsort(u.row, kind="stable")
    return UnrolledItem(grid=u.grid, uv=u.uv[order], pfeat=u.pfeat[order], row=u.row[order],
                        labels=np.asarray(labels, np.int64)[order], name=name, cfg=cfg)


def _mirror_cols(T: int) -> np.ndarray:
    return (T // 2 - 1 - np.arange(T)) % T


def crop_batch(items: list[UnrolledItem], rng: np.random.Generator, rows: int, points: int,
               augment: bool = True):
    """One training example: a random ``rows``-row crop of a random tunnel (drawn by length),
    up to ``points`` of its points; mirrored along and across at random."""
    w = np.array([it.n_rows for it in items], float)
    it = items[int(rng.choice(len(items), p=w / w.sum()))]
    H = min(rows, it.n_rows)
    a = int(rng.integers(0, it.n_rows - H + 1))
    lo, hi = np.searchsorted(it.row, [a, a + H])
    idx = np.arange(lo, hi) if hi - lo <= points else np.sort(rng.choice(np.arange(lo, hi), points,
                                                                         replace=False))
    cch, pch = cell_channels(it.cfg), point_channels(it.cfg)
    grid = it.grid[:, a:a + H].copy()
    uv = it.uv[idx].copy()
    uv[:, 0] -= a
    pf = it.pfeat[idx].copy()
    T = grid.shape[2]
    if augment and rng.random() < 0.5:         # along: s -> -s
        grid = grid[:, ::-1].copy()
        uv[:, 0] = H - 1 - uv[:, 0]
        pf[:, pch.index("off_s")] *= -1
    if augment and rng.random() < 0.5:         # across: x -> -x (theta -> pi - theta)
        grid = grid[:, :, _mirror_cols(T)].copy()
        for c in _CELL_ODD:
            grid[cch.index(c)] *= -1
        uv[:, 1] = (T // 2 - 1 - uv[:, 1]) % T
        for c in _POINT_ODD:
            pf[:, pch.index(c)] *= -1
    if H < rows:
        grid = np.pad(grid, ((0, 0), (0, rows - H), (0, 0)))
        k = cch.index(_CELL_CONST[0])
        grid[k:, H:] = grid[k:, :1]
    return grid, uv, pf, it.labels[idx]


def class_weights(items: list[UnrolledItem], num_classes: int) -> np.ndarray:
    """Inverse square-root frequency weights (mean 1), as the RandLA route's."""
    counts = np.zeros(num_classes)
    for it in items:
        counts += np.bincount(it.labels, minlength=num_classes)
    w = 1.0 / np.sqrt(np.maximum(counts / max(counts.sum(), 1), 1e-6))
    return w / w.mean()


def _confusion(t: np.ndarray, p: np.ndarray, k: int) -> np.ndarray:
    return np.bincount(t * k + p, minlength=k * k).reshape(k, k)


def miou_of(cm: np.ndarray) -> float:
    tp = np.diag(cm).astype(float)
    union = cm.sum(0) + cm.sum(1) - tp
    ok = union > 0
    return float((tp[ok] / union[ok]).mean()) if ok.any() else float("nan")


@torch.inference_mode()
def predict_unrolled(model: UnrolledNet, u: Unrolled, chunk: int = 500_000) -> np.ndarray:
    """Class probabilities ``(n, C)`` of a whole tile's points (float32, input order)."""
    model.eval()
    feat = model.cells(torch.from_numpy(u.grid)[None])[0]
    n = len(u.uv)
    out = np.empty((n, model.num_classes), np.float32)
    for a in range(0, n, chunk):
        logits = model.points(feat, torch.from_numpy(u.uv[a:a + chunk]),
                              torch.from_numpy(u.pfeat[a:a + chunk]))
        out[a:a + chunk] = torch.softmax(logits, 1).numpy()
    return out


def _eval_items(model, items, num_classes, every: int = 1) -> np.ndarray:
    cm = np.zeros((num_classes, num_classes), np.int64)
    model.eval()
    with torch.inference_mode():
        for it in items:
            feat = model.cells(torch.from_numpy(it.grid)[None])[0]
            sel = slice(None, None, every)
            logits = model.points(feat, torch.from_numpy(it.uv[sel]), torch.from_numpy(it.pfeat[sel]))
            cm += _confusion(it.labels[sel], logits.argmax(1).numpy(), num_classes)
    return cm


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
    model = UnrolledNet(num_classes, tc.widths, tc.head, train[0].cfg)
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
            cm += _confusion(lab.numpy(), logits.argmax(1).numpy(), num_classes)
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
                            "num_classes": num_classes, "grid": asdict(model.cfg)}, checkpoint)
        epoch += 1
    curve["wall_s"] = time.perf_counter() - t0
    curve["steps"] = step
    curve["passes"] = seen_rows / total_rows
    curve["best_val_miou"] = best
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    return model, curve


# --- as a segmentation method ---------------------------------------------------------------------

def tunnel_local(world: np.ndarray):
    """The tunnel frame of a whole cloud as every denoise route fits it (axis sample, centreline)."""
    from tunnelclean.geometry.axis import axis_sample_step, fit_centreline

    cl = fit_centreline(world[:: axis_sample_step(len(world))])
    return cl.to_local(world)


@dataclass
class UnrolledMethod:
    """The unrolled network behind the :class:`tunnelclean.denoise.methods.SegmentationMethod`
    contract (it sees every point: ``voxel`` None)."""

    model: UnrolledNet
    record: dict | None = None
    features: tuple = ("xyz",)
    voxel: float | None = None

    def __post_init__(self):
        from tunnelclean.labels import get_scheme

        self.scheme = get_scheme("full")

    def describe(self) -> dict:
        return {"method": "unrolled", "grid": asdict(self.model.cfg),
                "widths": list(self.model.widths),
                "parameters": count_parameters(self.model)}

    def predict(self, local: np.ndarray, world: np.ndarray, extra: dict, seed: int = 0) -> np.ndarray:
        from tunnelclean.geometry.axis import near_bulk

        near = near_bulk(local)
        out = np.zeros((len(local), self.scheme.num_classes), np.float32)
        out[:, self.scheme.index("noise")] = 1.0
        if near.any():
            out[near] = predict_unrolled(self.model, unroll(local[near], self.model.cfg))
        return out
