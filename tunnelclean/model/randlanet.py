"""RandLA-Net (Hu et al., TPAMI 2022) in channel-last layout, with a swappable aggregation.

Same layers and parameter count as Open3D-ML's RandLANet; tensors are ``(B, N, C)`` and
``(B, N, K, C)`` so every shared MLP is one matrix product, neighbour gathers are flat index
lookups, and the score layer of attentive pooling is split so its neighbour-feature half runs on
N points before the gather instead of N*K after it (the same arithmetic, fewer operations).

Inputs (all built by the data loader, :mod:`tunnelclean.model.patches`):
``features (B, N, C_in)``, and per layer i: ``xyz[i] (B, N_i, 3)``, ``neigh[i] (B, N_i, K)``,
``pool[i] (B, N_{i+1}, K)``, ``up[i] (B, N_i)``; indices are already offset by ``b * N_i`` so
they index the flattened batch.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from tunnelclean_schemas.model import ModelConfig

__all__ = ["RandLANet", "count_parameters", "Dense"]


class Dense(nn.Module):
    """Shared MLP: linear + batch norm (over all leading dims) + LeakyReLU(0.2)."""

    def __init__(self, cin: int, cout: int, bn: bool = True, act: bool = True):
        super().__init__()
        self.lin = nn.Linear(cin, cout)
        self.bn = nn.BatchNorm1d(cout, eps=1e-6) if bn else None
        self.act = act

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.finish(self.lin(x))

    def finish(self, y: torch.Tensor) -> torch.Tensor:
        """Batch norm and activation of an already computed linear output."""
        if self.bn is not None:
            shape = y.shape
            y = self.bn(y.reshape(-1, shape[-1])).reshape(shape)
        # in place when no gradient is needed (inference): one allocation less per layer
        return F.leaky_relu(y, 0.2, inplace=not torch.is_grad_enabled()) if self.act else y

    @torch.no_grad()
    def fuse_(self) -> None:
        """Fold an eval-mode batch norm into the linear layer (inference only)."""
        if self.bn is None:
            return
        bn = self.bn
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        self.lin.weight.mul_(scale[:, None])
        self.lin.bias.copy_((self.lin.bias - bn.running_mean) * scale + bn.bias)
        self.bn = None


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows of flattened ``x (B, N, C)`` at batch-offset ``idx (B, M, K)`` -> ``(B, M, K, C)``."""
    b, m, k = idx.shape
    return x.reshape(-1, x.shape[-1]).index_select(0, idx.reshape(-1)).reshape(b, m, k, -1)


class AttentivePooling(nn.Module):
    """Softmax scores over the K neighbours, weighted sum, shared MLP."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.score = nn.Linear(cin, cin)
        self.mlp = Dense(cin, cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, N, K, C); LocalFeatureAggregation uses an equivalent split form (_pool)
        w = torch.softmax(self.score(x), dim=2)
        return self.mlp((w * x).sum(dim=2))


class LocalFeatureAggregation(nn.Module):
    """Dilated residual block: two rounds of local spatial encoding + attentive pooling."""

    def __init__(self, d_in: int, d_out: int):
        super().__init__()
        h = d_out // 2
        self.h = h
        self.mlp1 = Dense(d_in, h)
        self.lse1 = Dense(10, h)           # [dist, centre - neighbour, centre, neighbour]
        self.pool1 = AttentivePooling(d_out, h)
        self.lse2 = Dense(h, h)
        self.pool2 = AttentivePooling(d_out, d_out)
        self.mlp2 = Dense(d_out, 2 * d_out, act=False)
        self.shortcut = Dense(d_in, 2 * d_out, act=False)

    @staticmethod
    def _pool(pool: AttentivePooling, x: torch.Tensor, idx: torch.Tensor, r: torch.Tensor):
        """Attentive pooling of ``cat(gather(x), r)`` without forming the concatenation: the
        score layer's x half runs on N points before the gather, and the softmax-weighted sums
        are taken per half (softmax is per channel, so the halves are independent)."""
        h = x.shape[-1]
        w = pool.score.weight
        s = gather(F.linear(x, w[:, :h]), idx) + F.linear(r, w[:, h:], pool.score.bias)
        a = torch.softmax(s, dim=2)
        g = gather(x, idx)
        pooled = torch.cat([(a[..., :h] * g).sum(dim=2), (a[..., h:] * r).sum(dim=2)], dim=-1)
        return pool.mlp(pooled)

    def _encode_positions(self, xyz, idx):
        """lse1 of [dist, centre - nb, centre, nb]: split by linearity into a per-point term
        (W_rel + W_centre) xyz, a gathered per-point term (W_nb - W_rel) xyz and the distance
        term, so no (B, N, K, 10) tensor and no 10-wide product over N*K rows is formed."""
        w, b = self.lse1.lin.weight, self.lse1.lin.bias
        w_d, w_r, w_c, w_n = w[:, :1], w[:, 1:4], w[:, 4:7], w[:, 7:10]
        nb = gather(xyz, idx)                                   # (B, N, K, 3)
        dist = torch.linalg.vector_norm(xyz.unsqueeze(2) - nb, dim=-1, keepdim=True)
        own = F.linear(xyz, w_r + w_c, b).unsqueeze(2)          # (B, N, 1, h)
        other = gather(F.linear(xyz, w_n - w_r), idx)           # (B, N, K, h)
        return self.lse1.finish(own + other + dist * w_d[:, 0])

    def forward(self, xyz, feat, idx):
        x = self.mlp1(feat)                                     # (B, N, h)
        r = self._encode_positions(xyz, idx)                    # (B, N, K, h)
        x = self._pool(self.pool1, x, idx, r)                   # (B, N, h)
        x = self._pool(self.pool2, x, idx, self.lse2(r))       # (B, N, d_out)
        return F.leaky_relu(self.mlp2(x) + self.shortcut(feat), 0.01)


class VectorAttention(nn.Module):
    """Point Transformer layer (Zhao et al. 2021): vector self-attention over K neighbours.

    y_i = sum_j softmax_j(gamma(q_i - k_j + delta_ij)) * (v_j + delta_ij),
    delta_ij = theta(p_i - p_j).
    """

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.q = nn.Linear(cin, cout)
        self.k = nn.Linear(cin, cout)
        self.v = nn.Linear(cin, cout)
        self.pos = nn.Sequential(nn.Linear(3, 3), nn.ReLU(), nn.Linear(3, cout))
        self.gamma = nn.Sequential(nn.Linear(cout, cout), nn.ReLU(), nn.Linear(cout, cout))
        self.out = Dense(cout, cout)

    def forward(self, xyz, feat, idx):
        q = self.q(feat)
        kv = torch.cat([self.k(feat), self.v(feat)], dim=-1)
        nb = gather(kv, idx)
        c = q.shape[-1]
        k, v = nb[..., :c], nb[..., c:]
        delta = self.pos(xyz.unsqueeze(2) - gather(xyz, idx))
        w = torch.softmax(self.gamma(q.unsqueeze(2) - k + delta), dim=2)
        return self.out((w * (v + delta)).sum(dim=2))


class PointTransformerAggregation(nn.Module):
    """The Point Transformer variant: vector attention in place of LocSE + attentive pooling."""

    def __init__(self, d_in: int, d_out: int):
        super().__init__()
        h = d_out // 2
        self.mlp1 = Dense(d_in, h)
        self.att1 = VectorAttention(h, h)
        self.att2 = VectorAttention(h, d_out)
        self.mlp2 = Dense(d_out, 2 * d_out, act=False)
        self.shortcut = Dense(d_in, 2 * d_out, act=False)

    def forward(self, xyz, feat, idx):
        x = self.mlp1(feat)
        x = self.att1(xyz, x, idx)
        x = self.att2(xyz, x, idx)
        return F.leaky_relu(self.mlp2(x) + self.shortcut(feat), 0.01)


class RandLANet(nn.Module):
    """Encoder of aggregation blocks with random sampling, nearest-neighbour decoder with skips."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        block = LocalFeatureAggregation if cfg.aggregator == "lfa" else PointTransformerAggregation
        self.fc0 = nn.Linear(cfg.in_channels, cfg.dim_features)
        self.bn0 = nn.BatchNorm1d(cfg.dim_features, eps=1e-6)
        self.encoder = nn.ModuleList()
        enc_dims = []
        d = cfg.dim_features
        for i, d_out in enumerate(cfg.dims):
            self.encoder.append(block(d, d_out))
            d = 2 * d_out
            if i == 0:
                enc_dims.append(d)
            enc_dims.append(d)
        self.mlp = Dense(d, d)
        self.decoder = nn.ModuleList()
        for i in range(cfg.num_layers):
            skip = enc_dims[-i - 2]
            self.decoder.append(Dense(skip + d, skip))
            d = skip
        self.head = nn.Sequential(Dense(d, 64), Dense(64, 32), nn.Dropout(cfg.dropout),
                                  Dense(32, cfg.num_classes, bn=False, act=False))
        for m in self.modules():
            if isinstance(m, nn.BatchNorm1d):
                m.momentum = cfg.bn_momentum

    def forward(self, batch: dict) -> torch.Tensor:
        """Class scores ``(B, N, num_classes)``."""
        x = self.fc0(batch["features"])
        shape = x.shape
        x = F.leaky_relu(self.bn0(x.reshape(-1, shape[-1])).reshape(shape), 0.2)
        skips = []
        for i, blk in enumerate(self.encoder):
            x = blk(batch["xyz"][i], x, batch["neigh"][i])
            if i == 0:
                skips.append(x)
            x = gather(x, batch["pool"][i]).max(dim=2).values      # random sampling + max pool
            skips.append(x)
        x = self.mlp(x)
        for i, dec in enumerate(self.decoder):
            up = batch["up"][-i - 1]                                 # (B, N_prev)
            x = x.reshape(-1, x.shape[-1]).index_select(0, up.reshape(-1)).reshape(
                up.shape[0], up.shape[1], -1)
            x = dec(torch.cat([skips[-i - 2], x], dim=-1))
        return self.head(x)

    @torch.no_grad()
    def fuse_for_inference(self) -> "RandLANet":
        """Fold every batch norm into its linear layer; call on an eval-mode model only."""
        if self.training:
            raise RuntimeError("fuse_for_inference needs an eval-mode model")
        for m in self.modules():
            if isinstance(m, Dense):
                m.fuse_()
        bn = self.bn0
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        self.fc0.weight.mul_(scale[:, None])
        self.fc0.bias.copy_((self.fc0.bias - bn.running_mean) * scale + bn.bias)
        self.bn0 = nn.Identity()
        return self


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
