"""Parameters of the sections and compare flows."""
from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from tunnelclean_schemas.common import InputFile, OutputDir, Strict

__all__ = ["SectionsParams", "CompareParams"]


class SectionsParams(Strict):
    input: InputFile
    out: OutputDir
    source: str | None = None                 # raw / clean / reference...; default from the name
    compare_with: InputFile | None = None     # a second cloud fitted on the same stations
    compare_source: str | None = None
    spacing: float | None = Field(1.0, gt=0)
    chainages: list[float] | None = None
    by_ring: bool = False
    ring_field: str = "point_source_id"
    thickness: float = Field(0.1, gt=0)
    lining_only: bool = False                 # fit only lining points of the input ...
    compare_lining_only: bool = False         # ... and of --compare-with
    lining_codes: list[int] = Field(default_factory=lambda: [64])
    fit: Literal["circle", "ellipse", "both", "arcs"] = "circle"
    n_arcs: Literal[3, 5] | None = None       # arcs: elements of the chain (None: chosen by BIC)
    invert: bool = False                      # arcs: an invert arc closes the chain below
    robust: Literal["none", "soft_l1", "huber"] = "none"
    design_radius: float | None = Field(None, gt=0)
    design: InputFile | None = None           # design profile YAML (tunnelclean_schemas.design)
    exclude_angles: list[tuple[float, float]] | None = None
    centreline: Path | None = None            # reuse an axis (centreline.json) from another run
    curved: Literal["auto", "yes", "no"] = "auto"
    poor_rmse: float = Field(0.02, gt=0)
    min_points: int = Field(20, ge=3)
    plots: bool = True
    overwrite: bool = False
    run_id: str | None = None

    @model_validator(mode="after")
    def _one_station_rule(self):
        if not (self.by_ring or self.chainages or self.spacing):
            raise ValueError("give spacing, chainages or by_ring")
        return self

    @property
    def station_spacing(self) -> float | None:
        """Spacing when stations are regular (by_ring and chainages take precedence)."""
        return None if (self.by_ring or self.chainages) else self.spacing


class CompareParams(Strict):
    old: InputFile
    new: InputFile
    out: OutputDir
    threshold: float = Field(0.005, gt=0)     # |dr|, centre shift, |d_span|, |d_crown| or a
                                              # degree's |change| above this (m) raises an alert
    sigma_factor: float = Field(3.0, gt=0)    # ... and only when it exceeds this many sigma
    fit: Literal["circle", "ellipse", "arcs"] = "circle"
    source: str | None = None                 # rows of this source (default: the first source
                                              # both tables hold, e.g. clean before raw)
    station_tolerance: float = Field(0.25, gt=0)
    overwrite: bool = True
