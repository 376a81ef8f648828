"""Parameters of the denoise flow and the ``tunnelclean denoise`` command."""
from __future__ import annotations

from pathlib import Path
from typing import Literal, get_args

from pydantic import Field, model_validator

from tunnelclean.defaults import DEFAULT_MODEL
from tunnelclean_schemas.common import (UP_HELP, InputFile, OutputDir, SlabStride, Strict, UpAxis,
                                        VoxelSize, check_tiling)
from tunnelclean_schemas.methods import BUILTIN, FILTER_OPTIONS, MethodName

__all__ = ["RunOptions", "DenoiseParams", "DemoParams", "MethodName", "METHODS", "SENSOR_VOXEL", "BASELINE_DEFAULTS",
           "Engine", "ENGINES", "check_engine"]

#: The shipped segmentation methods (the ``--method`` help); a run may use any method of the
#: table (:mod:`tunnelclean_schemas.methods`), one registered later included.
METHODS: tuple[str, ...] = tuple(e.name for e in BUILTIN)

#: Where a command runs: ``local`` (this process, no server) or ``prefect`` (the flow, with a
#: Prefect server and a Dask task runner). Every command's ``--engine`` takes one of these.
Engine = Literal["local", "prefect"]
ENGINES: tuple[str, ...] = get_args(Engine)


def check_engine(engine: str) -> str:
    """``engine`` when it is one of :data:`ENGINES`, else ConfigError saying which exist."""
    if engine not in ENGINES:
        from tunnelclean.errors import ConfigError

        raise ConfigError(f"--engine {engine!r}: no such engine; choose local (this process, no "
                          "server) or prefect (the Prefect flow)")
    return engine


#: Default voxel size (m) by sensor when the method has no training record to say.
SENSOR_VOXEL = {"photogrammetry": 0.01, "tls": 0.04}


class RunOptions(Strict):
    """What every run that segments a cloud takes (``denoise``, ``inspect``): the method, the
    tiles and streaming, the outputs, the baselines' parameters. Declared once here; each
    field's description is its ``--help`` text on the command line."""

    method: MethodName = Field("randla", description=", ".join(METHODS))
    model: str = Field(DEFAULT_MODEL, description="shipped model (tunnel: any tunnel, 4 classes; "
                       "wuxi: metro lining/other; dpt: road pavement/lining/noise, the paper's) "
                       "or a model folder")
    voxel: VoxelSize | None = Field(None, description="voxel size (m); default from the model "
                                    "(its training record), else by sensor")
    sensor: Literal["tls", "photogrammetry"] = Field(
        "tls", description="tls or photogrammetry (voxel default without a model)")
    tile_length: float = Field(40.0, gt=0, description="tile length along the axis (m)")
    margin: float = Field(2.0, ge=0, description="context margin each side of a tile (m)")
    curved: Literal["auto", "yes", "no"] = Field(
        "auto", description="axis: auto, yes (curved) or no (straight)")
    stream: Literal["auto", "yes", "no"] = Field(
        "auto", description="auto, yes or no: bounded-memory streaming for LAS/LAZ")
    chunk_size: int = Field(2_000_000, ge=10_000, description="points per streamed chunk")
    memory_points: int = Field(60_000_000, ge=1000,
                               description="above this many points, auto mode streams LAS/LAZ")
    workers: int | None = Field(None, ge=1, description="Dask workers (prefect engine)")
    dask_address: str | None = Field(None, description="existing Dask scheduler, tcp://host:8786")
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="auto, cpu or cuda")
    stride: SlabStride = Field(0.5, description="slab stride as a fraction of a patch "
                               "(1 = no overlap)")
    slabs: Literal["vote", "centre"] = Field(
        "vote", description="vote (average the slabs holding a voxel) or centre (each voxel from "
        "the slab it is central in: with --stride 0.75, a third less inference)")
    up: UpAxis = Field("z", description=UP_HELP)
    outputs: list[Literal["labelled", "clean", "noise"]] = Field(
        default_factory=lambda: ["labelled", "clean", "noise"], min_length=1,
        description="which clouds to write, comma list of labelled, clean, noise")
    seed: int = Field(0, ge=0, description="seed of the slab sampling (tile i uses seed + i)")
    # baseline parameters
    sor_k: int = Field(10, ge=1, description="SOR: neighbours")
    sor_sigma: float = Field(1.0, gt=0, description="SOR: standard-deviation ratio")
    radius_nb: int = Field(8, ge=1, description="radius filter: minimum neighbours")
    radius_r: float = Field(0.1, gt=0, description="radius filter: radius (m)")
    geometric_threshold: float = Field(0.05, gt=0,
                                       description="geometric: residual threshold (m)")
    ensemble_model: str | None = Field(None, description="ensemble: model file")
    trust_pickle: bool = Field(False, description="ensemble: load an older model folder's pickle "
                               "(ensemble.joblib), which runs whatever code it holds")

    @model_validator(mode="after")
    def _tiles(self):
        check_tiling(self.tile_length, self.margin)
        return self


class DenoiseParams(RunOptions):
    """One denoise run. Each field's description is its ``--help`` text on the command line."""

    input: InputFile = Field(description="point cloud (LAS/LAZ, E57, PLY, PCD, XYZ/TXT/CSV, NPZ, "
                             "Parquet)")
    out: OutputDir = Field(description="output folder")
    overwrite: bool = Field(False, description="replace an existing output folder's files")

    @model_validator(mode="after")
    def _input_outside_out(self):
        """Refuse an output folder that holds the input: --overwrite replaces the folder's
        contents, and the input would be among them."""
        inp, out = Path(self.input).resolve(), Path(self.out).resolve()
        if inp.is_relative_to(out):
            raise ValueError(f"the output folder {self.out} holds the input {self.input}; "
                             "choose another --out (outputs replace what the folder holds)")
        return self

    @model_validator(mode="after")
    def _room(self):
        """Refuse an output disk that cannot hold the outputs, before any work."""
        from tunnelclean.io.common import check_room
        from tunnelclean.io.publish import space_needed

        check_room(self.out, space_needed(self.input, work_files=self.stream == "yes"))
        return self


#: The baselines' parameters when a method spec or an evaluation token leaves them out.
BASELINE_DEFAULTS = {k: DenoiseParams.model_fields[k].default for k in FILTER_OPTIONS}


class DemoParams(Strict):
    """``tunnelclean demo``: the main job on its embedded default tunnel."""

    out: OutputDir = Field(Path("out/demo"), description="output folder")
    seed: int = Field(7, ge=0, description="seed of the embedded synthetic tunnel")
    model: str = Field(DEFAULT_MODEL, description="model to clean it with")
