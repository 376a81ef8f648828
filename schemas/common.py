"""Building blocks shared by the parameter models."""
from __future__ import annotations

from typing import Annotated, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

__all__ = ["Strict", "Range", "sample", "Fraction", "Positive", "NonNeg"]

Positive = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
Fraction = Annotated[float, Field(ge=0, le=1)]

#: A number fixed for every sample, or ``[lo, hi]``: drawn uniformly per sample.
Range = Union[float, tuple[float, float]]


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
