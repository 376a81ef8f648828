"""Parameters of the train flow and the ``tunnelclean train`` command."""
from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from tunnelclean_schemas.classes import SchemeName
from tunnelclean_schemas.common import OutputDir, Strict, VoxelSize

__all__ = ["TrainParams", "DEFAULT_VOXEL"]

#: Voxel size (m) a model of each scheme is trained at, unless set: dpt is UAV photogrammetry
#: whose noise clusters are sampled at 5 cm (Table 1), wuxi is TLS.
DEFAULT_VOXEL = {"dpt": 0.05, "wuxi": 0.04, "full": 0.04}


class TrainParams(Strict):
    data: list[Path]                       # folders of synthetic samples (LAZ + manifest)
    val: list[Path]                        # separate synthetic validation folders
    out: OutputDir
    preset: Literal["cpu", "paper"] = "cpu"
    model: dict = Field(default_factory=dict)   # ModelConfig overrides (aggregator, features, ...)
    scheme: SchemeName | None = None   # default: the data's scheme
    voxel: VoxelSize | None = None
    epochs: int = Field(40, ge=1)
    steps_per_epoch: int = Field(100, ge=1)
    batch_size: int = Field(4, ge=1)
    lr: float = Field(0.01, gt=0)
    lr_decay: float = Field(0.95, gt=0, le=1)   # per epoch (exponential)
    patience: int = Field(8, ge=1)              # early stopping on validation mIoU
    max_val_tiles: int | None = Field(None, ge=1)
    seed: int = Field(0, ge=0)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    loader_workers: int = Field(1, ge=0)
    threads: int | None = Field(None, ge=1)
    max_minutes: float | None = Field(None, gt=0)   # stop after this wall time, at an epoch end
    resume: bool = True
    name: str | None = None
    init_from: str | None = None          # fine-tune: start from this model's weights
    labels: str = "codes"                 # how the data's classification maps to the scheme
