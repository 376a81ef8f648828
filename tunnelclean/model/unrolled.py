"""The network on the tunnel unrolled in its section frame (issue 25), a segmentation method.

Every point of a tile in the tunnel frame ``(s, x, z)`` gets an angle ``theta`` about the
centreline (x, z are already relative to it) and a radius ``r``. The *envelope* is a robust outer
radius per (chainage, angle): the ``env_q``-th percentile of ``r`` on a coarse grid, gaps filled,
median-smoothed (``env_sharp``: the raw percentile kept where it lies outside, so box corners are
not rounded off); a point's *depth* is envelope minus ``r`` (m inside the lining's surface). A
fine grid (``cell_s`` of chainage x ``n_theta`` angle cells) holds per-cell features (counts, a
depth histogram, depth statistics, the envelope's shape; ``shape``: the local shape of each
cell's 3 x 3 neighbourhood from a PCA of its points; ``deep``: a second layer of the points
deeper than it, equipment hanging inside the section); a 2D U-Net with circular padding along
the angle gives every cell a context feature several metres wide; a per-point head joins the
cell feature (sampled bilinearly at the point's (s, theta)) with the point's own depth and
offsets, so each point gets its own label. The configuration is
:class:`tunnelclean_schemas.model.UnrolledConfig`; training is the train flow's
(:mod:`tunnelclean.model.train`, ``--network unrolled``).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tunnelclean.metrics import confusion
from tunnelclean.model.method import TrainedNetwork
from tunnelclean.progress import report
from tunnelclean_schemas.model import UnrolledConfig

__all__ = ["Unrolled", "unroll", "envelope_grid", "UNet2D", "UnrolledNet", "UnrolledItem",
           "make_item", "crop_batch", "predict_unrolled", "evaluate_items", "UnrolledMethod",
           "cell_channels", "point_channels", "build_network"]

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

#: Points per step of the point head at prediction (a step of the tile's progress).
PREDICT_CHUNK = 500_000


def cell_channels(cfg: UnrolledConfig) -> tuple:
    return (_CELL_BASE + (_CELL_SHAPE if cfg.shape else ()) + (_CELL_DEEP if cfg.deep else ())
            + _CELL_CONST)


def point_channels(cfg: UnrolledConfig) -> tuple:
    return _POINT_BASE + (_POINT_SHAPE if cfg.shape else ()) + (_POINT_DEEP if cfg.deep else ())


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


def envelope_grid(s: np.ndarray, theta: np.ndarray, r: np.ndarray, cfg: UnrolledConfig):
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


def unroll(local: np.ndarray, cfg: UnrolledConfig | None = None) -> Unrolled:
    """Grid one tile's points (tunnel frame, m) on the unrolled (chainage, angle) grid."""
    cfg = cfg or UnrolledConfig()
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

    def __init__(self, cfg: UnrolledConfig | None = None):
        super().__init__()
        cfg = cfg or UnrolledConfig()
        self.cfg = cfg
        widths, head = tuple(cfg.widths), tuple(cfg.head)
        self.unet = UNet2D(len(cell_channels(cfg)), widths)
        layers, c = [], widths[0] + len(point_channels(cfg))
        for h in head:
            layers += [nn.Linear(c, h), nn.ReLU(inplace=True)]
            c = h
        layers.append(nn.Linear(c, cfg.num_classes))
        self.head = nn.Sequential(*layers)
        self.widths, self.head_dims, self.num_classes = widths, head, cfg.num_classes

    def cells(self, grid: torch.Tensor) -> torch.Tensor:
        return self.unet(grid)

    def points(self, feat: torch.Tensor, uv: torch.Tensor, pfeat: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([sample_cells(feat, uv), pfeat], 1))

    def fuse_for_inference(self) -> None:
        """Nothing to fuse (the loader's contract with RandLA-Net)."""


def build_network(cfg: UnrolledConfig) -> UnrolledNet:
    return UnrolledNet(cfg)


@dataclass
class UnrolledItem:
    """One training tunnel, unrolled, its points sorted by fine row (a crop is a slice)."""

    grid: np.ndarray
    uv: np.ndarray
    pfeat: np.ndarray
    row: np.ndarray
    labels: np.ndarray
    name: str = ""
    cfg: UnrolledConfig = field(default_factory=UnrolledConfig)

    @property
    def n_rows(self) -> int:
        return self.grid.shape[1]


def make_item(local: np.ndarray, labels: np.ndarray, cfg: UnrolledConfig | None = None,
              name: str = "") -> UnrolledItem:
    cfg = cfg or UnrolledConfig()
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


def predict_steps(n: int, chunk: int = PREDICT_CHUNK) -> int:
    """The steps of one tile's prediction that :func:`report` counts: the unroll, the grid's
    network, then the point head in chunks of ``chunk`` points."""
    return 2 + -(-n // chunk)


@torch.inference_mode()
def predict_unrolled(model: UnrolledNet, u: Unrolled, chunk: int = PREDICT_CHUNK,
                     device: str | torch.device = "cpu") -> np.ndarray:
    """Class probabilities ``(n, C)`` of a whole tile's points (float32, input order); reports
    its steps (the unroll, done before, counts as the first)."""
    model.eval()
    n = len(u.uv)
    total = predict_steps(n, chunk)
    feat = model.cells(torch.from_numpy(u.grid)[None].to(device))[0]
    report(2, total)
    out = np.empty((n, model.num_classes), np.float32)
    for a in range(0, n, chunk):
        logits = model.points(feat, torch.from_numpy(u.uv[a:a + chunk]).to(device),
                              torch.from_numpy(u.pfeat[a:a + chunk]).to(device))
        out[a:a + chunk] = torch.softmax(logits, 1).cpu().numpy()
        report(2 + a // chunk + 1, total)
    return out


def evaluate_items(model: UnrolledNet, items: list[UnrolledItem], weights: np.ndarray,
                   every: int = 1, device: str | torch.device = "cpu") -> tuple[np.ndarray, float]:
    """Confusion matrix and class-weighted loss of every ``every``-th point of ``items``."""
    k = model.num_classes
    cm = np.zeros((k, k), np.int64)
    wt = torch.tensor(weights, dtype=torch.float32, device=device)
    losses = []
    model.eval()
    with torch.inference_mode():
        for it in items:
            feat = model.cells(torch.from_numpy(it.grid)[None].to(device))[0]
            sel = slice(None, None, every)
            logits = model.points(feat, torch.from_numpy(it.uv[sel]).to(device),
                                  torch.from_numpy(it.pfeat[sel]).to(device))
            lab = torch.from_numpy(it.labels[sel]).to(device)
            cm += confusion(it.labels[sel], logits.argmax(1).cpu().numpy(), k)
            losses.append(float(F.cross_entropy(logits, lab, weight=wt)))
    return cm, float(np.mean(losses)) if losses else float("nan")


# --- as a segmentation method ---------------------------------------------------------------------

class UnrolledMethod(TrainedNetwork):
    """The unrolled network from a model folder, behind the
    :class:`tunnelclean.denoise.methods.SegmentationMethod` contract: it scores a tile's voxels
    at the voxel size it was trained at, like RandLA-Net; stray points far from the tile's bulk
    (which would stretch its grid) are noise."""

    def __init__(self, spec):
        from tunnelclean.errors import ModelFileError

        self._load(spec)
        if not isinstance(self.model, UnrolledNet):
            raise ModelFileError(self.model_dir, f"is a RandLA-Net model, not what --method "
                                 f"{spec.method} needs", "pass a model the train flow made "
                                 "with --network unrolled, or --method randla")
        self.cfg = self.model.cfg
        self.features = ("xyz",)

    def predict(self, local: np.ndarray, world: np.ndarray, extra: dict, seed: int = 0) -> np.ndarray:
        from tunnelclean.geometry.axis import near_bulk

        local = np.asarray(local, dtype=np.float64)
        near = near_bulk(local)
        out = np.zeros((len(local), self.scheme.num_classes), np.float32)
        out[:, self.scheme.classes.index(self.scheme.fold["noise"])] = 1.0
        if near.any():
            # in float32 (the routes' frames agree to 1e-14 m, not bit for bit) and in one
            # canonical order (by s, x, z), so the sums over each cell add the same numbers in
            # the same order whichever route handed the points over: the labels are identical
            idx = np.flatnonzero(near)
            pts = local[idx].astype(np.float32)
            order = np.lexsort((pts[:, 2], pts[:, 1], pts[:, 0]))
            total = predict_steps(len(idx))
            report(0, total)
            u = unroll(pts[order], self.cfg)
            report(1, total)
            out[idx[order]] = predict_unrolled(self.model, u, device=self.device)
        return out
