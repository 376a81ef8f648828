"""Parameters of the sections and compare flows."""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import math

from pydantic import Field, field_validator, model_validator

from tunnelclean_schemas.common import UP_HELP, InputFile, OutputDir, Strict, UpAxis

__all__ = ["SectionsParams", "CompareParams"]


class SectionsParams(Strict):
    input: InputFile = Field(description="cloud: raw, labelled or clean output of denoise")
    out: OutputDir = Field(description="output folder (sections.parquet, plots)")
    source: str | None = Field(None, description="label of the input (raw / clean / reference; "
                               "default from the file name)")
    compare_with: InputFile | None = Field(None, description="second cloud fitted on the same "
                                           "stations (Table 3: raw vs clean)")
    compare_source: str | None = Field(None, description="label of --compare-with")
    spacing: float | None = Field(1.0, gt=0, description="station spacing along the axis (m)")
    chainages: list[float] | None = Field(None, description="explicit stations (m), e.g. 10,12.5,20")
    by_ring: bool = Field(False, description="one section per ring (--ring-field)")
    ring_field: str = Field("point_source_id", description="ring attribute for --by-ring")
    thickness: float = Field(0.1, gt=0, le=10.0, description="slab thickness (m, at most 10)")
    lining_only: bool = Field(False, description="fit only lining points of the input")
    compare_lining_only: bool = Field(False, description="fit only lining points of --compare-with")
    lining_codes: list[int] = Field(default_factory=lambda: [64],
                                    description="classification codes that are lining")
    fit: Literal["auto", "circle", "ellipse", "both", "arcs"] = Field(
        "auto", description="auto (circle for a circular tunnel, arcs otherwise; a design "
        "decides when given), circle, ellipse, both (circle and ellipse) or arcs (a "
        "tangent-continuous chain of arcs: horseshoe, NATM, box...)")
    n_arcs: Literal[3, 5] | None = Field(None, description="arcs: 3 or 5 elements (default: "
                                         "chosen per section by BIC)")
    invert: bool = Field(False, description="arcs: an invert arc closes the chain below")
    robust: Literal["none", "soft_l1", "huber"] = Field(
        "none", description="none, soft_l1 or huber (for raw clouds)")
    design_radius: float | None = Field(None, gt=0, description="design radius (m) to compare with")
    design: InputFile | None = Field(None, description="design profile YAML (arcs and lines, or a "
                                     "circle): deviation.parquet measures from it")
    exclude_angles: list[tuple[float, float]] | None = Field(
        None, description="angle windows to drop (degrees, -180 to 180, counter-clockwise from "
        "the left axis), e.g. -135:-45,80:100; lo > hi wraps round 180, e.g. 100:-100")
    centreline: Path | None = Field(None, description="the reference frame: a centreline.json "
                                    "of another run, or an alignment file of centreline points "
                                    "('x y z' or 'chainage x y z' per line)")
    levels_from: InputFile | None = Field(
        None, description="sections.parquet of the reference epoch, cut in the same frame "
        "(--centreline): where this scan's own extreme (a wall's widest level, the crown's apex) "
        "lies more than 0.25 m from the reference's, measure there instead (a nearly straight "
        "wall), so that both epochs measure one chord")
    up: UpAxis = Field("z", description=UP_HELP)
    curved: Literal["auto", "yes", "no"] = Field("auto", description="fit a curved axis: auto, "
                                                 "yes or no")
    poor_rmse: float = Field(0.02, gt=0, description="RMSE (m) above which a fit is flagged poor")
    min_points: int = Field(20, ge=3, description="fewest points a section is fitted on")
    plots: bool = True
    overwrite: bool = Field(False, description="replace an earlier run's outputs")
    run_id: str | None = None

    @field_validator("chainages")
    @classmethod
    def _finite_chainages(cls, v):
        if v is not None and not all(math.isfinite(c) for c in v):
            raise ValueError("chainages must be finite numbers (m)")
        return v

    @field_validator("exclude_angles")
    @classmethod
    def _angle_windows(cls, v):
        for lo, hi in v or []:
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError(f"angle window {lo}:{hi}: give finite degrees")
            if not (-180.0 <= lo <= 180.0 and -180.0 <= hi <= 180.0):
                raise ValueError(f"angle window {lo}:{hi}: degrees run from -180 to 180")
            if lo == hi:
                raise ValueError(f"angle window {lo}:{hi} is empty")
        return v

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
    old: InputFile = Field(description="sections.parquet of the earlier inspection")
    new: InputFile = Field(description="sections.parquet of the later inspection")
    out: OutputDir = Field(Path("."), description="output folder")
    threshold: float = Field(0.005, gt=0, description="alert when a change (|dr|, centre shift, "
                             "|d_span|, |d_crown| or a degree's change) exceeds this (m) ...")
    sigma_factor: float = Field(3.0, gt=0, description="... and this many combined sigma")
    fit: Literal["circle", "ellipse", "arcs"] | None = Field(
        None, description="circle, ellipse or arcs (default: the fit both tables hold, arcs "
        "before circle before ellipse)")
    source: str | None = Field(None, description="rows of this source (default: the first "
                               "source both tables hold, e.g. clean before raw)")
    station_tolerance: float = Field(0.25, gt=0, description="stations this close (m) are the "
                                     "same station")
    overwrite: bool = True
