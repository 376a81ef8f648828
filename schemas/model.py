"""Network configurations: the method's exact RandLA-Net (``paper``) and the CPU default (``cpu``)."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from tunnelclean_schemas.common import Strict

__all__ = ["ModelConfig", "MODEL_PRESETS", "FEATURES", "feature_channels", "model_preset"]

#: Input features and their channel counts. ``xyz`` (patch-normalised) is always first.
FEATURES = {"xyz": 3, "normals": 3, "rgb": 3, "intensity": 1, "height": 1, "envelope": 1,
            "scale": 1}


def feature_channels(features: list[str]) -> int:
    return sum(FEATURES[f] for f in features)


class ModelConfig(Strict):
    """RandLA-Net shape. ``dims[i]`` is layer i's d_out (its output has 2*d_out channels)."""

    aggregator: Literal["lfa", "point_transformer"] = Field(
        "lfa", description="lfa (RandLA-Net) or point_transformer")
    dims: list[int] = Field(default_factory=lambda: [16, 64, 128, 256, 512])
    ratios: list[int] = Field(default_factory=lambda: [4, 4, 4, 4, 2])
    dim_features: int = Field(8, ge=1)
    k: int = Field(16, ge=2, le=64)
    num_points: int = Field(40960, ge=64, description="points per patch")
    features: list[Literal["xyz", "normals", "rgb", "intensity", "height", "envelope", "scale"]] = \
        Field(default_factory=lambda: ["xyz"],
              description="comma list: xyz[,normals,rgb,intensity,height,envelope,scale]")
    #: "metric": patches in metres; "section": each patch scaled so its cross-section has the
    #: size of a 2.75 m metro ring (the network then sees every tunnel at one size)
    frame: Literal["metric", "section"] = Field(
        "metric", description="metric (patches in metres) or section (each patch scaled to one "
        "cross-section size)")
    num_classes: int = Field(3, ge=2)
    dropout: float = Field(0.5, ge=0, lt=1)
    bn_momentum: float = Field(0.1, gt=0, le=1)   # torch convention; Open3D-ML uses 0.01

    @model_validator(mode="after")
    def _shapes(self):
        if len(self.dims) != len(self.ratios):
            raise ValueError(f"dims {self.dims} and ratios {self.ratios} need the same length")
        if self.features[0] != "xyz":
            raise ValueError("the feature list must start with 'xyz'")
        n = self.num_points
        for r in self.ratios:
            n //= r
            if n < 1:
                raise ValueError(f"num_points {self.num_points} too small for ratios {self.ratios}")
        return self

    @property
    def in_channels(self) -> int:
        return feature_channels(self.features)

    @property
    def num_layers(self) -> int:
        return len(self.dims)


MODEL_PRESETS = {
    # the method's configuration (Open3D-ML's RandLANet with 5 layers)
    "paper": dict(dims=[16, 64, 128, 256, 512], ratios=[4, 4, 4, 4, 2], dim_features=8, k=16,
                  num_points=40960, bn_momentum=0.01),
    # trains a good model on two CPU cores in under an hour (see README, "Model")
    "cpu": dict(dims=[16, 32, 64, 128], ratios=[4, 4, 4, 4], dim_features=8, k=16,
                num_points=8192),
}


def model_preset(name: str, **overrides) -> ModelConfig:
    from tunnelclean.errors import ConfigError

    if name not in MODEL_PRESETS:
        raise ConfigError(f"unknown model preset {name!r}; choose one of {sorted(MODEL_PRESETS)}")
    return ModelConfig(**{**MODEL_PRESETS[name], **overrides})
