"""Building blocks shared by the parameter models."""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Union

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator

from tunnelclean.geometry.up import up_axis_vector

__all__ = ["Strict", "Range", "sample", "Fraction", "Positive", "NonNeg", "VoxelSize",
           "VOXEL_RANGE", "check_metres", "InputFile", "OutputDir", "SlabStride", "MIN_STRIDE", "check_tiling",
           "MIN_TILE_LENGTH", "MAX_TILE_OVERLAP", "UpAxis", "UP_HELP"]

Positive = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
Fraction = Annotated[float, Field(ge=0, le=1)]

#: Voxel sizes (m) a run accepts: below 1 mm no scan holds detail and the grid explodes; above
#: 0.5 m one voxel spans the lining's thickness and the surroundings, so the cloud collapses
#: into one class.
VOXEL_RANGE = (0.001, 0.5)


def check_metres(v: float, bounds: tuple[float, float], what: str, why: str) -> float:
    """``v`` (m) within ``bounds``, or a ValueError naming ``what`` and saying ``why``."""
    lo, hi = bounds
    if not lo <= v <= hi:           # also refuses NaN
        raise ValueError(f"{what} {v:g} m is outside {lo:g} to {hi:g} m (1 mm to 50 cm): {why}")
    return v


def _voxel_size(v: float) -> float:
    return check_metres(v, VOXEL_RANGE, "voxel size",
                        "smaller explodes the voxel count, larger merges the lining with its "
                        "surroundings; typical sizes are 0.01 (photogrammetry) to 0.08 m (TLS)")


#: A voxel size in metres, within :data:`VOXEL_RANGE`.
VoxelSize = Annotated[float, AfterValidator(_voxel_size)]

def _up_axis(v: str) -> str:
    up_axis_vector(v)
    return v.strip().lower()


#: The up direction of a cloud's coordinates (:func:`up_axis_vector`).
UpAxis = Annotated[str, AfterValidator(_up_axis)]
UP_HELP = ("the cloud's up axis: z (georeferenced and most scanners), y (many photogrammetry "
           "and mesh exports), x, -x, -y, -z or three numbers such as 0,1,0")

def _input_file(p: Path) -> Path:
    from tunnelclean.io.common import check_not_a_directory

    return check_not_a_directory(p)


def _output_dir(p: Path) -> Path:
    from tunnelclean.io.common import check_output_dir

    return check_output_dir(p)


#: A point-cloud file: a folder is refused at once (InputFileError, "is a directory").
InputFile = Annotated[Path, AfterValidator(_input_file)]
#: An output folder: one under a file is refused at once (OutputLocationError).
OutputDir = Annotated[Path, AfterValidator(_output_dir)]

#: Smallest slab stride (fraction of a patch): each voxel is predicted about 1 / stride times.
MIN_STRIDE = 0.05


def _stride(v: float) -> float:
    if not MIN_STRIDE <= v <= 1:
        raise ValueError(f"slab stride {v:g} is outside {MIN_STRIDE:g} to 1: the network predicts "
                         f"every voxel about 1/stride times, and more than {1 / MIN_STRIDE:.0f} "
                         "passes only multiply the work (0.5: twice, 1: once)")
    return v


#: A slab stride as a fraction of a patch, within MIN_STRIDE..1.
SlabStride = Annotated[float, AfterValidator(_stride)]

#: Shortest tile (m): about one lining ring, the least context a tile can give the network.
MIN_TILE_LENGTH = 1.0
#: Most tiles a point may be segmented in: (tile length + 2 margins) / tile length.
MAX_TILE_OVERLAP = 5.0


def check_tiling(tile_length: float, margin: float) -> None:
    """Refuse tiles so short that the plan explodes: one network pass per tile (a 5 km tunnel in
    1 mm tiles is 5 million passes), and every point segmented in each tile that overlaps it."""
    if not tile_length >= MIN_TILE_LENGTH:
        raise ValueError(
            f"tile length {tile_length:g} m is below {MIN_TILE_LENGTH:g} m: every tile costs a "
            f"network pass, {1 / tile_length:,.0f} per metre of tunnel at this length, and holds "
            "less than a lining ring of context; use 10 to 40 m (default 40)")
    overlap = (tile_length + 2 * margin) / tile_length
    if not overlap <= MAX_TILE_OVERLAP:
        raise ValueError(
            f"tile length {tile_length:g} m with {margin:g} m margins segments every point in "
            f"{overlap:,.0f} tiles (at most {MAX_TILE_OVERLAP:g}); use a tile length of at least "
            f"{2 * margin / (MAX_TILE_OVERLAP - 1):g} m (default 40) or smaller margins")


#: A number fixed for every sample, or ``[lo, hi]``: drawn uniformly per sample.
Range = Union[float, tuple[float, float]]
#: The same, non-negative / between 0 and 1.
NonNegRange = Union[NonNeg, tuple[NonNeg, NonNeg]]
FractionRange = Union[Fraction, tuple[Fraction, Fraction]]
PositiveRange = Union[Positive, tuple[Positive, Positive]]


class Strict(BaseModel):
    """Base of every parameter model: unknown keys are errors, values are validated on assignment."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)

    @field_validator("*", mode="after")
    @classmethod
    def _ordered_ranges(cls, v, info):
        if isinstance(v, tuple) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v):
            if v[0] > v[1]:
                raise ValueError(f"{info.field_name}: range [{v[0]}, {v[1]}] has lo > hi")
        return v


def sample(value: Range, rng: np.random.Generator) -> float:
    """A fixed value, or a uniform draw from ``[lo, hi]``."""
    if isinstance(value, (tuple, list)):
        lo, hi = value
        return float(lo) if lo == hi else float(rng.uniform(lo, hi))
    return float(value)
