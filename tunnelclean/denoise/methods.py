"""Segmentation methods behind one interface, so the denoise pipeline runs any of them.

``method.predict(local, world, extra)`` returns class probabilities (n, C) under the method's
class scheme for the voxels of one tile; ``local`` are tunnel-frame coordinates (s, x, z).
Methods are built once per process and cached (:func:`get_method`): a Dask worker loads the
model once, not once per tile.
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tunnelclean.defaults import DEFAULT_MODEL
from tunnelclean.labels import ClassScheme, get_scheme
from tunnelclean_schemas.model import ModelConfig

__all__ = ["MethodSpec", "get_method", "NetworkMethod"]


@dataclass(frozen=True)
class MethodSpec:
    """A small, hashable description of a method (what tasks pass around, never a model)."""

    method: str = "randla"
    model: str = DEFAULT_MODEL
    device: str = "auto"
    stride: float = 0.5
    options: str = "{}"          # JSON of method-specific parameters

    @property
    def opts(self) -> dict:
        return json.loads(self.options)


class NetworkMethod:
    """RandLA-Net or its Point Transformer variant, from a model folder."""

    def __init__(self, spec: MethodSpec):
        import torch

        from tunnelclean.model.store import (MODELS_DIR, WEIGHTS, load_model, resolve_model_dir,
                                             weights_sha256)
        from tunnelclean.model.train import resolve_device

        self.device = resolve_device(spec.device)
        _match_dask_threads()
        name = str(spec.model)
        if spec.method == "point-transformer" and not Path(name).exists() \
                and (MODELS_DIR / f"{name}-pt").is_dir():  # --model wuxi: the shipped wuxi-pt
            name = f"{name}-pt"
        self.model_dir = resolve_model_dir(name)
        self.model, self.record = load_model(self.model_dir, device=self.device)
        self.model.fuse_for_inference()
        self.cfg = ModelConfig.model_validate(self.record["model"])
        want = {"randla": "lfa", "point-transformer": "point_transformer"}[spec.method]
        if self.cfg.aggregator != want:
            from tunnelclean.errors import ModelFileError

            raise ModelFileError(self.model_dir, f"is a {self.cfg.aggregator} network, "
                                 f"not what --method {spec.method} needs")
        self.scheme: ClassScheme = get_scheme(self.record["scheme"])
        self.voxel = float(self.record["voxel"])
        self.stride = spec.stride
        self.name = spec.method
        self.weights = self.model_dir / WEIGHTS
        h = self.record.get("weights_sha256") or weights_sha256(self.weights)  # checked on load
        self.describe = {"method": spec.method, "model": self.record.get("name", str(spec.model)),
                         "model_dir": str(self.model_dir), "weights_sha256": h,
                         "scheme": self.scheme.name, "voxel": self.voxel,
                         "val_miou": self.record.get("val_miou")}
        self._torch = torch

    def predict(self, local: np.ndarray, world: np.ndarray, extra: dict, seed: int = 0) -> np.ndarray:
        from tunnelclean.errors import ModelFileError, ModelOutputError
        from tunnelclean.model.data import make_tile
        from tunnelclean.model.predict import predict_tile

        tile = make_tile(local, extra=extra)
        try:
            p = predict_tile(self.model, tile, self.cfg, device=self.device, stride=self.stride,
                             seed=seed)
        except ModelOutputError as exc:
            raise ModelFileError(self.weights, str(exc), "re-install the shipped model or train "
                                 "it again") from None
        out = np.empty_like(p)
        out[tile.order] = p
        return out


def _match_dask_threads() -> None:
    """Inside a Dask worker, use as many torch threads as the worker has task threads: worker
    processes share the machine's cores, and oversubscribed thread pools run far slower."""
    import sys

    if "distributed" not in sys.modules:      # not in a worker; importing it costs about 1 s
        return
    try:
        from distributed import get_worker

        w = get_worker()
    except (ImportError, ValueError):
        return
    import torch

    torch.set_num_threads(max(1, int(getattr(w.state, "nthreads", 1))))


@functools.lru_cache(maxsize=4)
def get_method(spec: MethodSpec):
    """The method for ``spec``, built once per process."""
    if spec.method in ("randla", "point-transformer"):
        return NetworkMethod(spec)
    from tunnelclean.baselines import build_baseline

    return build_baseline(spec)
