"""The trained network as a segmentation method (:class:`tunnelclean.denoise.methods.SegmentationMethod`):
RandLA-Net or its Point Transformer variant, loaded from a model folder."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from tunnelclean.errors import ConfigError, ModelFileError, ModelOutputError
from tunnelclean.labels import ClassScheme, get_scheme
from tunnelclean.model.patches import make_tile
from tunnelclean.model.predict import predict_tile
from tunnelclean.model.store import (MODELS_DIR, WEIGHTS, load_model, resolve_model_dir,
                                     weights_sha256)
from tunnelclean.model.train import resolve_device
from tunnelclean_schemas.methods import method_entry
from tunnelclean_schemas.model import ModelConfig

__all__ = ["TrainedNetwork", "NetworkMethod"]


class TrainedNetwork:
    """What every trained network method does with its model folder: resolve it (a shipped name
    resolves to the method's sibling where one is shipped: ``-pt`` for the Point Transformer
    variant, ``-unrolled`` for the unrolled network), load and check it, describe it."""

    def _load(self, spec) -> None:
        self.device = resolve_device(spec.device)
        _match_dask_threads()
        name = str(spec.model)
        sibling = method_entry(spec.method).settings.get("sibling")
        if sibling and not Path(name).exists() and (MODELS_DIR / f"{name}{sibling}").is_dir():
            name = f"{name}{sibling}"
        self.model_dir = resolve_model_dir(name)
        self.model, self.record = load_model(self.model_dir, device=self.device)
        self.scheme: ClassScheme = get_scheme(self.record["scheme"])
        self.voxel = float(self.record["voxel"])
        self.name = spec.method
        self.weights = self.model_dir / WEIGHTS
        self._model_name = self.record.get("name", str(spec.model))
        self._weights_sha256 = self.record.get("weights_sha256") or weights_sha256(self.weights)

    def describe(self) -> dict:
        return {"method": self.name, "model": self._model_name,
                "model_dir": str(self.model_dir), "weights_sha256": self._weights_sha256,
                "scheme": self.scheme.name, "voxel": self.voxel,
                "val_miou": self.record.get("val_miou")}


class NetworkMethod(TrainedNetwork):
    """RandLA-Net or its Point Transformer variant, from a model folder (``spec``: a
    :class:`tunnelclean.denoise.methods.MethodSpec`). The method's entry in the table
    (:mod:`tunnelclean_schemas.methods`) says which aggregator its network must have and the
    suffix of its shipped siblings (``-pt``: ``--model wuxi`` loads the shipped wuxi-pt)."""

    def __init__(self, spec):
        settings = method_entry(spec.method).settings
        if "aggregator" not in settings:
            raise ConfigError(f"method {spec.method!r} is not a network: its entry names no "
                              "aggregator")
        self._load(spec)
        if self.record["model"].get("network") == "unrolled":
            raise ModelFileError(self.model_dir, f"is an unrolled-network model, not what "
                                 f"--method {spec.method} needs", "pass --method unrolled")
        self.model.fuse_for_inference()
        self.cfg = ModelConfig.model_validate(self.record["model"])
        want = settings["aggregator"]
        if self.cfg.aggregator != want:
            raise ModelFileError(self.model_dir, f"is a {self.cfg.aggregator} network, "
                                 f"not what --method {spec.method} needs")
        self.features = tuple(self.cfg.features)
        self.stride = spec.stride
        self.slabs = spec.slabs

    def predict(self, local: np.ndarray, world: np.ndarray, extra: dict, seed: int = 0) -> np.ndarray:
        tile = make_tile(local, extra=extra)
        try:
            p = predict_tile(self.model, tile, self.cfg, device=self.device, stride=self.stride,
                             assign=self.slabs, seed=seed)
        except ModelOutputError as exc:
            raise ModelFileError(self.weights, str(exc), "re-install the shipped model or train "
                                 "it again") from None
        out = np.empty_like(p)
        out[tile.order] = p
        return out


def _match_dask_threads() -> None:
    """Inside a Dask worker, use as many torch threads as the worker has task threads: worker
    processes share the machine's cores, and oversubscribed thread pools run far slower."""
    if "distributed" not in sys.modules:      # not in a worker; importing it costs about 1 s
        return
    try:
        from distributed import get_worker

        w = get_worker()
    except (ImportError, ValueError):
        return
    torch.set_num_threads(max(1, int(getattr(w.state, "nthreads", 1))))
