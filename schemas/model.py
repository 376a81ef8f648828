"""Network configurations: the method's exact RandLA-Net (``paper``) and the CPU default (``cpu``),
and the network on the unrolled tunnel (:class:`UnrolledConfig`)."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from tunnelclean_schemas.common import Strict

__all__ = ["ModelConfig", "UnrolledConfig", "MODEL_PRESETS", "FEATURES", "feature_channels",
           "model_preset", "network_config"]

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


class UnrolledConfig(Strict):
    """The network on the unrolled tunnel (:mod:`tunnelclean.model.unrolled`): each tile's
    points in (chainage, angle about the centreline) cells with per-cell features, a 2D U-Net
    over the cells, and a per-point head on the cell's context and the point's own depth."""

    network: Literal["unrolled"] = "unrolled"
    cell_s: float = Field(0.05, gt=0, description="cell length along the chainage (m)")
    n_theta: int = Field(384, ge=32, description="cells per turn about the centreline")
    env_s: float = Field(0.10, gt=0, description="envelope cell length along the chainage (m)")
    env_theta: int = Field(360, ge=16, description="envelope cells per turn")
    env_q: float = Field(85.0, gt=0, lt=100, description="envelope percentile of the radius")
    env_min_points: int = Field(3, ge=1)
    env_sharp: bool = Field(True, description="keep the raw percentile outside the smoothed "
                            "envelope (box corners are not rounded off)")
    depth_edges: list[float] = Field(default_factory=lambda: [-0.03, 0.03, 0.10, 0.30, 1.0],
                                     description="depth histogram edges per cell (m)")
    depth_clip: list[float] = Field(default_factory=lambda: [-0.5, 3.0])
    multiple: int = Field(16, ge=1, description="rows padded to a multiple of this")
    shape: bool = Field(True, description="local shape channels (3 x 3 cell PCA) and offsets")
    deep: float = Field(0.10, ge=0, description="> 0: a second layer of the points deeper "
                        "than this (m) inside the envelope")
    widths: list[int] = Field(default_factory=lambda: [16, 32, 64, 128, 128])
    head: list[int] = Field(default_factory=lambda: [64, 32])
    rows: int = Field(160, ge=16, description="training crop length in cells (8 m at 5 cm)")
    points: int = Field(24_000, ge=64, description="points per training crop in the loss")
    num_classes: int = Field(4, ge=2)
    features: list[Literal["xyz"]] = Field(default_factory=lambda: ["xyz"])

    @model_validator(mode="after")
    def _shapes(self):
        if len(self.depth_clip) != 2 or self.depth_clip[0] >= self.depth_clip[1]:
            raise ValueError(f"depth_clip {self.depth_clip} must be [low, high]")
        if sorted(self.depth_edges) != list(self.depth_edges):
            raise ValueError(f"depth_edges {self.depth_edges} must increase")
        if self.multiple % (2 ** (len(self.widths) - 1)):
            raise ValueError(f"multiple {self.multiple} must be divisible by the U-Net's "
                             f"downsampling 2^{len(self.widths) - 1}")
        return self


def network_config(record_model: dict):
    """The configuration a record's ``model`` holds: the unrolled network's or RandLA-Net's."""
    if record_model.get("network") == "unrolled":
        return UnrolledConfig.model_validate(record_model)
    return ModelConfig.model_validate(record_model)


def model_preset(name: str, **overrides) -> ModelConfig:
    from tunnelclean.errors import ConfigError

    if name not in MODEL_PRESETS:
        raise ConfigError(f"unknown model preset {name!r}; choose one of {sorted(MODEL_PRESETS)}")
    return ModelConfig(**{**MODEL_PRESETS[name], **overrides})
