"""The design profile of a tunnel, from a YAML file: a chain of arcs and lines in the section
frame (x across, left positive; y up; metres, origin on the centreline), or a circle.

Example (a horseshoe 8.5 m wide, crown arc about the centreline)::

    name: ringo design
    centre: [0.0, 0.0]        # pole of the deviation angles (default: the origin)
    align: false              # true: shift the design onto the run's points (reported)
    profile:                  # counter-clockwise, each element starting where the last ended
      - arc: {cx: -4.25, cy: 0.0, radius: 8.5, start_deg: -19.2, end_deg: 0.0}
      - arc: {cx: 0.0, cy: 0.0, radius: 4.25, start_deg: 0.0, end_deg: 180.0}
      - arc: {cx: 4.25, cy: 0.0, radius: 8.5, start_deg: 180.0, end_deg: 199.2}
    envelope:                 # optional clearance envelope: no lining point may lie inside
      - line: {x0: 2.0, y0: -2.0, x1: 2.0, y1: 2.5}
      - line: {x0: 2.0, y0: 2.5, x1: -2.0, y1: 2.5}
      - line: {x0: -2.0, y0: 2.5, x1: -2.0, y1: -2.0}

or just ``circle: 2.75`` (a circle of that radius about ``centre``).
"""
from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator

from tunnelclean_schemas.common import Positive, Strict

__all__ = ["DesignArc", "DesignLine", "DesignElement", "DesignProfile", "load_design"]


class DesignArc(Strict):
    """A circular arc from ``start_deg`` to ``end_deg`` about (cx, cy) (counter-clockwise when
    end > start)."""

    cx: float
    cy: float
    radius: Positive
    start_deg: float
    end_deg: float


class DesignLine(Strict):
    """A straight segment from (x0, y0) to (x1, y1)."""

    x0: float
    y0: float
    x1: float
    y1: float


class DesignElement(Strict):
    """One element of a chain: exactly one of ``arc`` or ``line``."""

    arc: DesignArc | None = None
    line: DesignLine | None = None

    @model_validator(mode="after")
    def _one(self):
        if (self.arc is None) == (self.line is None):
            raise ValueError("each profile element is one 'arc' or one 'line'")
        return self


class DesignProfile(Strict):
    name: str = "design"
    centre: tuple[float, float] = (0.0, 0.0)
    circle: Positive | None = None            # radius of a circular design
    profile: list[DesignElement] | None = None
    envelope: list[DesignElement] | None = None   # a closed chain: the clearance envelope
    join_tolerance: float = Field(0.001, gt=0)    # m between one element's end and the next start
    # shift the design (and its centre and envelope) to fit the run's points best: for a
    # centreline that is not the design's axis (one fitted to the cloud); the shift is reported
    align: bool = False

    @model_validator(mode="after")
    def _shape(self):
        if (self.circle is None) == (not self.profile):
            raise ValueError("give either 'circle' (a radius) or 'profile' (a list of arcs and "
                             "lines), not both")
        return self


def load_design(path: str | Path) -> DesignProfile:
    """A design profile YAML file, validated; a bad file raises ConfigError naming it."""
    import yaml

    from tunnelclean.errors import ConfigError, MissingFileError

    p = Path(path)
    if not p.is_file():
        raise MissingFileError(p, "no such design profile file")
    try:
        data = yaml.safe_load(p.read_text())
        return DesignProfile.model_validate(data)
    except Exception as exc:
        raise ConfigError(f"{p}: invalid design profile: {exc}".replace("\n", "; ")) from None
