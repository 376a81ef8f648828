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

Bounds (a design is a tunnel's cross-section, and its polyline has a vertex every 2 mm): every
number finite; coordinates within +-:data:`MAX_COORD` m of the centreline; a circle's radius at
most :data:`MAX_CIRCLE_RADIUS` m, an arc's at most :data:`MAX_ARC_RADIUS` m (a flat invert arc
may be large); angles within +-:data:`MAX_ANGLE_DEG` degrees, an arc turning at most one full
turn; a line at most :data:`MAX_LINE_LENGTH` m; at most :data:`MAX_ELEMENTS` elements and
:data:`MAX_CHAIN_LENGTH` m of curve per chain. The file itself is bounded before it is parsed
(:func:`load_design`): at most :data:`MAX_FILE_BYTES`, :data:`MAX_ALIASES` YAML aliases and
:data:`MAX_NODES` values once aliases are expanded, nested at most :data:`MAX_DEPTH` deep.
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator, model_validator

from tunnelclean_schemas.common import Strict

__all__ = ["DesignArc", "DesignLine", "DesignElement", "DesignProfile", "load_design",
           "MAX_COORD", "MAX_CIRCLE_RADIUS", "MAX_ARC_RADIUS", "MAX_ANGLE_DEG", "MAX_LINE_LENGTH",
           "MAX_ELEMENTS", "MAX_CHAIN_LENGTH", "MAX_FILE_BYTES", "MAX_ALIASES", "MAX_NODES",
           "MAX_DEPTH", "DESIGN_KEYS"]

#: Coordinates (m) within this distance of the centreline: the widest tunnels span about 30 m,
#: and the centre of a flat arc lies at most about its radius away.
MAX_COORD = 200.0
#: Largest radius (m) of a circular design: a 100 m tunnel.
MAX_CIRCLE_RADIUS = 50.0
#: Largest radius (m) of one arc of a chain: flat invert and roof arcs of wide tunnels.
MAX_ARC_RADIUS = 100.0
#: Arc angles (degrees) within +- this: two turns either way of the +x axis.
MAX_ANGLE_DEG = 720.0
#: Longest line element (m).
MAX_LINE_LENGTH = 200.0
#: Most elements in a profile or an envelope (real profiles have a handful).
MAX_ELEMENTS = 1000
#: Most curve (m) in one chain: 500,000 polyline vertices at 2 mm.
MAX_CHAIN_LENGTH = 1000.0
#: Largest design file (bytes); real ones are under 2 kB.
MAX_FILE_BYTES = 256 * 1024
#: Most YAML aliases (``*name``) in a design file.
MAX_ALIASES = 100
#: Most YAML values (scalars, lists, mappings) in a design file, aliases expanded.
MAX_NODES = 50_000
#: Deepest nesting of lists and mappings in a design file.
MAX_DEPTH = 20

#: A coordinate in the section frame (m): finite, within +-MAX_COORD.
Coord = Annotated[float, Field(ge=-MAX_COORD, le=MAX_COORD, allow_inf_nan=False)]
#: An arc angle (degrees): finite, within +-MAX_ANGLE_DEG.
Angle = Annotated[float, Field(ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG, allow_inf_nan=False)]


class DesignArc(Strict):
    """A circular arc from ``start_deg`` to ``end_deg`` about (cx, cy) (counter-clockwise when
    end > start), turning at most 360 degrees."""

    cx: Coord
    cy: Coord
    radius: float = Field(gt=0, le=MAX_ARC_RADIUS, allow_inf_nan=False)
    start_deg: Angle
    end_deg: Angle

    @model_validator(mode="after")
    def _one_turn(self):
        if abs(self.end_deg - self.start_deg) > 360.0:
            raise ValueError(f"an arc turns at most 360 degrees (this one turns "
                             f"{abs(self.end_deg - self.start_deg):g}): split it or check "
                             "start_deg / end_deg")
        return self

    @property
    def length(self) -> float:
        """Arc length (m)."""
        return self.radius * math.radians(abs(self.end_deg - self.start_deg))


class DesignLine(Strict):
    """A straight segment from (x0, y0) to (x1, y1), at most MAX_LINE_LENGTH long."""

    x0: Coord
    y0: Coord
    x1: Coord
    y1: Coord

    @model_validator(mode="after")
    def _short(self):
        if self.length > MAX_LINE_LENGTH:
            raise ValueError(f"a line is at most {MAX_LINE_LENGTH:g} m long (this one is "
                             f"{self.length:.1f} m)")
        return self

    @property
    def length(self) -> float:
        """Segment length (m)."""
        return math.hypot(self.x1 - self.x0, self.y1 - self.y0)


class DesignElement(Strict):
    """One element of a chain: exactly one of ``arc`` or ``line``."""

    arc: DesignArc | None = None
    line: DesignLine | None = None

    @model_validator(mode="after")
    def _one(self):
        if (self.arc is None) == (self.line is None):
            raise ValueError("each profile element is one 'arc' or one 'line'")
        return self

    @property
    def length(self) -> float:
        return (self.arc or self.line).length


#: A chain of elements: at most MAX_ELEMENTS.
Chain = Annotated[list[DesignElement], Field(max_length=MAX_ELEMENTS)]


class DesignProfile(Strict):
    name: str = Field("design", max_length=200)
    centre: tuple[Coord, Coord] = (0.0, 0.0)   # a point (x, y), not a [lo, hi] range
    circle: float | None = Field(None, gt=0, le=MAX_CIRCLE_RADIUS, allow_inf_nan=False)
    profile: Chain | None = None
    envelope: Chain | None = None   # a closed chain: the clearance envelope
    # m between one element's end and the next start
    join_tolerance: float = Field(0.001, gt=0, le=0.1, allow_inf_nan=False)
    # shift the design (and its centre and envelope) to fit the run's points best: for a
    # centreline that is not the design's axis (one fitted to the cloud); the shift is reported
    align: bool = False

    @field_validator("*", mode="after")
    @classmethod
    def _ordered_ranges(cls, v, info):
        """Replaces Strict's [lo, hi] check: a design holds points (``centre``), no ranges."""
        return v

    @model_validator(mode="after")
    def _shape(self):
        if (self.circle is None) == (not self.profile):
            raise ValueError("give either 'circle' (a radius) or 'profile' (a list of arcs and "
                             "lines), not both")
        for what in ("profile", "envelope"):
            total = sum(el.length for el in getattr(self, what) or [])
            if total > MAX_CHAIN_LENGTH:
                raise ValueError(f"{what}: {total:,.0f} m of curve (at most "
                                 f"{MAX_CHAIN_LENGTH:g} m); a tunnel section is tens of metres "
                                 "round")
        return self


#: The keys a design file may hold at its top level.
DESIGN_KEYS = frozenset(DesignProfile.model_fields)


def _document_problem(text: str) -> str | None:
    """Why a YAML text is too big to be a design (too many aliases, values or levels), read
    from its parse events before anything is built; None when it is within bounds."""
    import yaml

    aliases = nodes = 0
    sizes: dict[str, int] = {}          # anchor -> values under it (its subtree)
    stack: list[list] = []              # open collections: [anchor, values so far]
    for ev in yaml.parse(text, Loader=_loader()):
        if isinstance(ev, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_ALIASES:
                return f"more than {MAX_ALIASES} YAML aliases (a design needs a few at most)"
            n = sizes.get(ev.anchor, 1)
        elif isinstance(ev, yaml.ScalarEvent):
            n = 1
            if ev.anchor:
                sizes[ev.anchor] = 1
        elif isinstance(ev, yaml.CollectionStartEvent):
            stack.append([ev.anchor, 1])
            nodes += 1
            if len(stack) > MAX_DEPTH:
                return f"lists and mappings nested more than {MAX_DEPTH} deep"
            continue
        elif isinstance(ev, yaml.CollectionEndEvent):
            anchor, n = stack.pop()
            if anchor:
                sizes[anchor] = n
            if stack:
                stack[-1][1] += n
            continue
        else:
            continue
        nodes += n
        if stack:
            stack[-1][1] += n
        if nodes > MAX_NODES:
            return (f"more than {MAX_NODES:,} values (aliases expanded); a design profile "
                    f"has at most {MAX_ELEMENTS} elements")
    return None


def _loader():
    """PyYAML's safe loader, libyaml's where installed (20 times faster)."""
    import yaml

    return getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _yaml_problem(exc) -> str:
    """A YAML error as its kind and place, without the file's text (which it would quote)."""
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    problem = getattr(exc, "problem", None) or "unreadable"
    # it may quote a name of the file (an alias, a tag): keep only grammar tokens
    problem = re.sub(r"'([^']*)'", lambda m: m.group(0) if len(m.group(1)) <= 2
                     or m.group(1).startswith("<") else "(a name)", problem)
    return f"not valid YAML{where} ({problem})"


def _key(part) -> str:
    """A location's key as shown in a message: short, printable."""
    s = str(part)
    s = "".join(c if c.isprintable() else "?" for c in s)
    return s if len(s) <= 40 else s[:37] + "..."


def _validation_problems(exc, limit: int = 5) -> str:
    """A pydantic error as ``where: what`` items, without the offending values."""
    parts = []
    for e in exc.errors(include_url=False, include_input=False)[:limit]:
        loc = ".".join(_key(p) for p in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    more = exc.error_count() - limit
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def load_design(path: str | Path) -> DesignProfile:
    """A design profile YAML file, validated; a bad file raises ConfigError naming the file and
    the problem (never quoting its content). The document is bounded before it is built."""
    import yaml
    from pydantic import ValidationError

    from tunnelclean.errors import ConfigError, MissingFileError

    p = Path(path)
    if not p.is_file():
        raise MissingFileError(p, "no such design profile file")

    def bad(problem: str) -> ConfigError:
        return ConfigError(f"{p}: invalid design profile: {problem}")

    with open(p, "rb") as f:
        raw = f.read(MAX_FILE_BYTES + 1)
    if len(raw) > MAX_FILE_BYTES:
        raise bad(f"the file is larger than {MAX_FILE_BYTES // 1024} KiB (design files are a "
                  "few kB); is it the design profile YAML?")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise bad("not a text file (not UTF-8); give the design profile YAML") from None
    if "\x00" in text:
        raise bad("a binary file, not YAML; give the design profile YAML")
    try:
        problem = _document_problem(text)
        if problem:
            raise bad(problem)
        data = yaml.load(text, Loader=_loader())      # safe: the SafeLoader's types only
    except yaml.YAMLError as exc:
        raise bad(_yaml_problem(exc)) from None
    if not isinstance(data, dict):
        kind = {list: "a list", str: "a single text", type(None): "nothing"}.get(
            type(data), "a single value")
        raise bad(f"the file holds {kind}, not a mapping with 'circle' or 'profile'")
    keys = {str(k) for k in data}
    if not keys & {"circle", "profile"}:
        raise bad("no 'circle' or 'profile' key: not a design profile (see "
                  "tunnelclean_schemas.design for the format)")
    unknown = keys - DESIGN_KEYS
    if len(unknown) > max(2, len(keys) // 2):
        raise bad(f"{len(unknown)} of its {len(keys)} top-level keys are not design keys "
                  f"({', '.join(sorted(DESIGN_KEYS))}); is it a design profile?")
    try:
        return DesignProfile.model_validate(data)
    except ValidationError as exc:
        raise bad(_validation_problems(exc)) from None
