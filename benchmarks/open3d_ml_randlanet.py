"""Load Open3D-ML's RandLANet (the copy inside the open3d wheel) without its compiled ops.

The open3d 0.20 wheel's ``open3d.ml.torch`` loads a CUDA-built ops library that a CPU build of
torch cannot load; RandLANet's layers and forward pass are plain torch and need none of it. This
executes ``open3d/_ml3d/torch/models/randlanet.py`` unchanged, with its package-relative imports
(base model, batcher, augmentation, losses, data processing, registry) bound to small stand-ins:
the network that runs is Open3D-ML's own code. Benchmark use only.
"""
from __future__ import annotations

import re
import types
from pathlib import Path

import numpy as np
from torch import nn

__all__ = ["load_open3d_randlanet", "copy_weights"]


class _Cfg(dict):
    __getattr__ = dict.get


class _BaseModel(nn.Module):
    def __init__(self, **kwargs):
        super().__init__()
        self.cfg = _Cfg(kwargs)
        self.rng = np.random.default_rng(kwargs.get("seed"))
        self.device = "cpu"


class _Stub:
    def __init__(self, *a, **k):
        pass

    def __getattr__(self, name):
        return lambda *a, **k: None


def load_open3d_randlanet():
    import open3d

    src_path = Path(open3d.__file__).parent / "_ml3d" / "torch" / "models" / "randlanet.py"
    src = src_path.read_text()
    src = re.sub(r"^from \.+[\w.]* import .*$", "", src, flags=re.M)
    ns = {"__name__": "open3d_ml_randlanet", "BaseModel": _BaseModel, "DefaultBatcher": _Stub,
          "SemsegAugmentation": _Stub, "filter_valid_label": None, "DataProcessing": _Stub(),
          "MODEL": _Stub()}
    mod = types.ModuleType("open3d_ml_randlanet")
    mod.__dict__.update(ns)
    exec(compile(src, str(src_path), "exec"), mod.__dict__)
    return mod.RandLANet, str(src_path)


def copy_weights(o3d_model: nn.Module, ours: nn.Module) -> None:
    """Copy Open3D-ML weights into ours (1x1 convolutions become linear layers)."""
    theirs = o3d_model.state_dict()
    mapped = {}
    for k, v in theirs.items():
        nk = k
        nk = nk.replace("fc1.", "head.").replace(".conv.", ".lin.").replace(".batch_norm.", ".bn.")
        nk = re.sub(r"\.lse(\d)\.mlp\.", r".lse\1.", nk)
        nk = nk.replace("score_fn.0.", "score.")
        if v.ndim == 4:
            v = v[:, :, 0, 0]
            if k.startswith("decoder."):      # ConvTranspose2d stores (in, out)
                v = v.t()
        mapped[nk] = v.contiguous()
    ours.load_state_dict(mapped, strict=True)
