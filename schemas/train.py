"""Parameters of the train flow and the ``tunnelclean train`` command."""
from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from tunnelclean_schemas.classes import SchemeName
from tunnelclean_schemas.common import OutputDir, Strict, VoxelSize

__all__ = ["TrainParams", "EnsembleTrainParams", "DEFAULT_VOXEL"]

#: Voxel size (m) a model of each scheme is trained at, unless set: dpt is UAV photogrammetry
#: whose noise clusters are sampled at 5 cm (Table 1), wuxi is TLS.
DEFAULT_VOXEL = {"dpt": 0.05, "wuxi": 0.04, "full": 0.04}


class TrainParams(Strict):
    """One training run. Each field's description is its ``--help`` text on the command line."""

    data: list[Path] = Field(description="synthetic training folder(s) (LAZ samples + manifest)")
    val: list[Path] = Field(description="separate synthetic validation folder(s)")
    out: OutputDir = Field(description="model folder, e.g. data/models/NAME")
    network: Literal["randla", "unrolled"] = Field(
        "randla", description="randla (RandLA-Net on voxel patches) or unrolled (the 2D network "
        "on the tunnel unrolled in its section frame)")
    preset: Literal["cpu", "paper"] = Field(
        "cpu", description="RandLA-Net: cpu (fast, shipped default) or paper (the method's)")
    model: dict = Field(default_factory=dict,
                        description="ModelConfig (randla) or UnrolledConfig (unrolled) overrides")
    scheme: SchemeName | None = Field(None, description="class scheme (default: the data's)")
    voxel: VoxelSize | None = Field(None, description="voxel size (m); default per scheme")
    epochs: int = Field(40, ge=1, description="most epochs")
    steps_per_epoch: int = Field(100, ge=1, description="training steps per epoch")
    batch_size: int = Field(4, ge=1, description="patches per step")
    lr: float | None = Field(None, gt=0, description="learning rate (default: 0.01 for randla, "
                             "the method's; 0.003 for unrolled)")
    lr_decay: float = Field(0.95, gt=0, le=1, description="exponential decay per epoch")
    patience: int = Field(8, ge=1, description="early stopping: epochs without val mIoU gain")
    max_val_tiles: int | None = Field(None, ge=1, description="validate on at most this many "
                                      "samples")
    seed: int = Field(0, ge=0, description="seed of the patch draws and the initial weights")
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="auto, cpu or cuda")
    loader_workers: int = Field(1, ge=0, description="data-loader processes")
    threads: int | None = Field(None, ge=1, description="torch threads")
    max_minutes: float | None = Field(None, gt=0, description="stop at an epoch end after this "
                                      "wall time (minutes)")
    resume: bool = Field(True, description="resume from the folder's last checkpoint (--no-resume: "
                         "start over even if one exists)")
    name: str | None = Field(None, description="the model's name (default: the folder's)")
    init_from: str | None = Field(None, description="fine-tune: start from this model (e.g. "
                                  "wuxi) on your own labelled clouds")
    labels: str = Field("codes", description="label mapping of the data, e.g. "
                        "'0:other,1-6:lining'")


class EnsembleTrainParams(Strict):
    """The stacked-ensemble baseline, trained on the same synthetic data as the network."""

    data: list[Path] = Field(description="synthetic training folder(s)")
    val: list[Path] = Field(description="synthetic validation folder(s)")
    out: OutputDir = Field(description="model folder, e.g. data/models/ensemble-wuxi")
    scheme: SchemeName | None = Field(None, description="class scheme (default: the data's)")
    voxel: VoxelSize | None = Field(None, description="voxel size (m); default per scheme")
    n_train: int = Field(20_000, ge=100, description="training points for the stack")
    n_search: int = Field(6_000, ge=100, description="points for each base model's grid search")
    seed: int = Field(0, ge=0, description="seed of the subsamples and the models")
