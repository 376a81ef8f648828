"""Parameters of the denoise flow and the ``tunnelclean denoise`` command."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from tunnelclean.defaults import DEFAULT_MODEL
from tunnelclean_schemas.common import InputFile, OutputDir, SlabStride, Strict, VoxelSize, check_tiling

__all__ = ["DenoiseParams", "METHODS", "SENSOR_VOXEL"]

METHODS = ("randla", "point-transformer", "ensemble", "geometric", "sor", "radius")

#: Default voxel size (m) by sensor when the method has no training record to say.
SENSOR_VOXEL = {"photogrammetry": 0.01, "tls": 0.04}


class DenoiseParams(Strict):
    input: InputFile
    out: OutputDir
    method: Literal["randla", "point-transformer", "ensemble", "geometric", "sor", "radius"] = "randla"
    model: str = DEFAULT_MODEL          # shipped model name (tunnel, wuxi, dpt) or a model folder
    voxel: VoxelSize | None = None   # default: the model's record, else by sensor
    sensor: Literal["tls", "photogrammetry"] = "tls"
    tile_length: float = Field(40.0, gt=0)
    margin: float = Field(2.0, ge=0)
    curved: Literal["auto", "yes", "no"] = "auto"
    stream: Literal["auto", "yes", "no"] = "auto"
    chunk_size: int = Field(2_000_000, ge=10_000)
    memory_points: int = Field(60_000_000, ge=1000)   # above this, auto mode streams LAS/LAZ
    workers: int | None = Field(None, ge=1)
    dask_address: str | None = None
    device: Literal["auto", "cpu", "cuda"] = "auto"
    stride: SlabStride = 0.5                          # slab stride (fraction of a patch)
    # vote: average every slab holding a voxel; centre: each voxel from the slab it is central in
    slabs: Literal["vote", "centre"] = "vote"
    outputs: list[Literal["labelled", "clean", "noise"]] = Field(
        default_factory=lambda: ["labelled", "clean", "noise"], min_length=1)
    overwrite: bool = False
    seed: int = Field(0, ge=0)
    # baseline parameters (issue: baselines)
    sor_k: int = Field(10, ge=1)
    sor_sigma: float = Field(1.0, gt=0)
    radius_nb: int = Field(8, ge=1)
    radius_r: float = Field(0.1, gt=0)
    geometric_threshold: float = Field(0.05, gt=0)
    ensemble_model: str | None = None

    @model_validator(mode="after")
    def _tiles(self):
        check_tiling(self.tile_length, self.margin)
        return self

    @model_validator(mode="after")
    def _room(self):
        """Refuse an output disk that cannot hold the outputs, before any work."""
        from tunnelclean.io.common import check_room
        from tunnelclean.io.staging import space_needed

        check_room(self.out, space_needed(self.input, work_files=self.stream == "yes"))
        return self
