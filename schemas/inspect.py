"""Parameters of the inspect flow (one inspection campaign of one tunnel, end to end) and of the
inbox watcher that triggers it."""
from __future__ import annotations

import typing

import re
from pathlib import Path
from typing import Annotated, Literal

from pydantic import AfterValidator, Field, field_validator, model_validator

from tunnelclean_schemas.common import OutputDir, Strict
from tunnelclean_schemas.denoise import RunOptions
from tunnelclean.defaults import DEFAULT_REPORT_POINTS

__all__ = ["InspectParams", "WatchParams", "STAGES", "SafeName", "SAFE_NAME", "epoch_order"]

#: A tunnel or epoch name: it becomes one folder under ``runs/`` (and the inbox watcher's events
#: carry it into a deployment run), so letters, digits, ``_``, ``-`` and ``.`` only, starting with
#: a letter or digit: never ``..``, a separator, a hidden name (``.cache``) or an option (``-x``).
SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")


def _safe_name(v: str) -> str:
    if not SAFE_NAME.fullmatch(v) or v.endswith("."):
        raise ValueError(
            f"{v!r} cannot name a folder under runs/: use up to 100 letters, digits, '_', '-' "
            "and '.', starting with a letter or digit and not ending in '.', e.g. metro-line-2")
    return v


#: A folder name under ``runs/`` (tunnel, epoch); see :data:`SAFE_NAME`.
SafeName = Annotated[str, AfterValidator(_safe_name)]


def epoch_order(label: str) -> tuple:
    """The sort key of an epoch label: its runs of digits compared as numbers, so that dates
    written without leading zeros keep their order (2026-6 before 2026-12; as text, 2026-12
    sorts first and every change would be measured backwards), as do epoch2 and epoch10."""
    parts = re.split(r"(\d+)", str(label))
    return tuple((0, int(t), "") if t.isdigit() else (1, 0, t.lower()) for t in parts if t)

StageName = Literal["axis", "tile", "voxel", "inference", "merge", "outputs", "sections", "compare",
                    "report"]
#: The inspect flow's stages, in order (``--refresh``, ``tunnelclean run STAGE``).
STAGES: tuple[str, ...] = typing.get_args(StageName)


class InspectParams(RunOptions):
    """One inspection: every option of a denoise run (:class:`RunOptions`, declared once), the
    tunnel and epoch it files under, and the sections, comparison and report."""

    input: Path = Field(description="the scan (or a folder holding one)")
    tunnel: SafeName = Field("tunnel", description="tunnel id (runs/<tunnel>/<epoch>/<run id>)")
    epoch: SafeName | None = Field(None, description="inspection epoch label (default: the "
                                   "scan's date, UTC)")
    runs: OutputDir = Field(Path("runs"), description="root of the run folders and the stage "
                            "cache")
    section_spacing: float = Field(1.0, gt=0, description="station spacing along the axis (m)")
    section_thickness: float = Field(0.1, gt=0, description="slice thickness along the axis (m)")
    by_ring: bool = Field(False, description="one section per ring (point_source_id)")
    fit: Literal["auto", "circle", "ellipse", "both", "arcs"] = Field(
        "auto", description="auto (the tunnel's first inspection chooses from the sections' "
        "shape, a design decides when given; later epochs keep it), circle, ellipse, both or "
        "arcs")
    alignment: Path | None = Field(None, description="the tunnel's reference alignment: a "
                                   "centreline.json or a text file of 'x y z' / 'chainage x y "
                                   "z' points (default: the first inspection's centreline)")
    n_arcs: Literal[3, 5] | None = Field(None, description="arcs: elements of the chain "
                                         "(default: chosen by BIC)")
    design_radius: float | None = Field(None, gt=0, description="design radius (m)")
    design: Path | None = Field(None, description="design profile YAML "
                                "(tunnelclean_schemas.design)")
    alert_threshold: float = Field(0.005, gt=0, description="epoch change alert threshold (m)")
    report_points: int = Field(DEFAULT_REPORT_POINTS, ge=1_000, le=2_000_000,
                               description="points drawn at most in each 3D view of "
                               "report.html (about 17 bytes each)")
    refresh: list[str] = Field(default_factory=list, description="stage(s) to recompute "
                               "despite the cache, e.g. inference")

    @field_validator("refresh")
    @classmethod
    def _known(cls, v):
        bad = [s for s in v if s not in STAGES]
        if bad:
            raise ValueError(f"unknown stage(s) {bad}; stages: {', '.join(STAGES)}")
        return v

    @model_validator(mode="after")
    def _clean_kept(self):
        """The sections are cut from the clean cloud: an inspection always writes it."""
        if "clean" not in self.outputs:
            raise ValueError("an inspection cuts its sections from the clean cloud: keep clean "
                             f"in --outputs (given: {','.join(self.outputs)})")
        return self


class WatchParams(Strict):
    inbox: Path                               # folder that receives new scans
    tunnel: SafeName = "tunnel"               # carried by each event into an inspection
    patterns: list[str] = Field(default_factory=lambda: ["*.laz", "*.las", "*.ply", "*.xyz"])
    state: Path | None = None                 # where seen files are remembered (default: inbox)
    min_age_s: float = Field(5.0, ge=0)       # a file must be this old (finished copying)


class RerunParams(Strict):
    """``tunnelclean run STAGE --from RUN``: one stage of an earlier inspection run again."""

    stage: StageName = Field(description="stage to run again: " + ", ".join(STAGES))
    from_run: Path = Field(description="an earlier run folder (holds run.json)")
    sets: list[str] = Field(default_factory=list, description="change a parameter, e.g. "
                            "--set section_spacing=0.5 (repeat for more)")
    epoch: SafeName | None = Field(None, description="file the new run under another epoch")
