"""Parameters of the synthetic tunnel generator (the method's Table 1 and beyond).

Lengths in metres, angles in degrees. Any number written as ``[lo, hi]`` is drawn uniformly for
each sample (domain randomisation); a plain number is the same for every sample.
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal, Union

from pydantic import AfterValidator, Field, model_validator

from tunnelclean_data import DATA_DIR
from tunnelclean_schemas.classes import SchemeName
from tunnelclean_schemas.common import (Fraction, FractionRange, NonNeg, NonNegRange, Positive,
                            PositiveRange, Range, Strict, check_metres)

__all__ = [
    "Arc", "ProfileParams", "AlignmentParams", "PoseParams", "DensityParams", "CavityParams",
    "NoiseParams", "JointParams", "TrackParams", "WalkwayParams", "CableParams", "PipeParams",
    "FixtureParams", "AncillaryParams", "DeformationParams", "RockParams", "CatenaryParams",
    "HangingParams", "Variant", "SynthParams", "SynthesizeParams",
    "load_preset", "apply_overrides", "PRESET_DIR", "RESOLUTION_RANGE", "Resolution",
]

PRESET_DIR = DATA_DIR / "configs"

#: Sampling steps (m) a sample accepts: below 1 mm no scanner resolves more and a 40 m tunnel
#: holds billions of points; above 0.5 m a 2.75 m tunnel is a few dozen points round.
RESOLUTION_RANGE = (0.001, 0.5)


def _resolution(v):
    for x in (v if isinstance(v, tuple) else (v,)):
        check_metres(x, RESOLUTION_RANGE, "resolution",
                     "the point count grows with 1 / resolution squared (0.01 m over a 40 m "
                     "metro tunnel: about 9 million points)")
    return v


#: A sampling step in metres within RESOLUTION_RANGE.
Resolution = Annotated[float, AfterValidator(_resolution)]
#: The same, or a [lo, hi] range of them (one error, at the field, for either form).
ResolutionRange = Annotated[Union[float, tuple[float, float]], AfterValidator(_resolution)]


class Arc(Strict):
    """One circular arc of a multi-centre profile: centre (x, z), radius, start/end angle (deg)."""

    cx: float
    cz: float
    radius: Positive
    start_deg: float
    end_deg: float


class ProfileParams(Strict):
    """Cross-section shape, cut by the pavement / track-bed plane and optionally at the crown."""

    kind: Literal["circle", "ellipse", "horseshoe", "arcs", "multicentre", "box"] = "circle"
    radius: Range = 2.75            # circle
    a: Range = 7.42                 # ellipse: horizontal semi-axis
    b: Range = 5.18                 # ellipse: vertical semi-axis (b <= a enforced per sample)
    width: Range = 8.5              # horseshoe: full width
    height: Range = 6.4             # horseshoe: crown above pavement
    arcs: list[Arc] | None = None   # arcs: explicit multi-centre profile, counter-clockwise
    half_width: PositiveRange = 5.0        # multicentre, box: half the greatest width (m)
    n_arcs: Literal[3, 5] = 3       # multicentre: crown + side arcs (3) or + shoulder arcs (5)
    invert: bool = False            # multicentre: a tight foot arc turning in below the walls
    side_ratio: Range = (0.55, 0.85)  # multicentre: wall radius / crown radius
    crown_sweep_deg: Range = (35.0, 60.0)   # multicentre: crown arc, each side of the top
    shoulder_sweep_deg: Range = (15.0, 25.0)  # multicentre 5-arc: shoulder arc turn
    below_springline_deg: Range = (5.0, 30.0)  # multicentre: wall turn past vertical
    box_height: PositiveRange = 5.0        # box: pavement to roof (m)
    corner_ratio: Range = (0.05, 0.3)  # box: corner radius / min(half width, height)
    pavement_frac: FractionRange = (0.05, 0.3)  # multicentre, box: pavement above the profile's foot,
                                        # as a fraction of the foot's depth below the springline
    pavement_z: Range = -2.8        # pavement plane, relative to the profile centre
    crown_z: float | None = None    # no lining above this height (open crown), None: closed
    scale: Range = 1.0              # whole-profile scale factor

    @model_validator(mode="after")
    def _arcs_given(self):
        if self.kind == "arcs" and not self.arcs:
            raise ValueError("profile.kind 'arcs' needs a non-empty 'arcs' list")
        return self


class AlignmentParams(Strict):
    """Tunnel centreline: straight, or a horizontal curve of given radius, with a grade."""

    horizontal_radius: Range | None = None   # m; None or 0 = straight
    grade: Range = 0.0                       # rise per metre of chainage
    curve_direction: Literal["left", "right", "random"] = "random"


class PoseParams(Strict):
    """Where the tunnel sits in the world frame."""

    yaw_deg: Range = (0.0, 360.0)    # rotation of the axis about z
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)   # e.g. (5e5, 5e6, 100) georeferenced
    jitter_offset: NonNeg = 0.0      # extra random shift of the offset (m, each axis)


class DensityParams(Strict):
    """How sampling density varies: uniform grid, a TLS scanner fall-off, or patchy (photogrammetry)."""

    mode: Literal["uniform", "scanner", "patchy", "profile", "mls"] = "uniform"
    scanner_spacing: PositiveRange = 20.0   # m between virtual scanner stations along the axis
    reference_range: PositiveRange = 3.0    # m: at this range the scanner keeps every grid point
    min_keep: Fraction = 0.05          # lowest keep probability anywhere
    incidence_power: NonNeg = 0.0      # scanner: keep *= cos(incidence)^power (0: off)
    station_offset: NonNegRange = 0.0       # scanner: stations this far (m) off the centre, across/up
    patch_scale: PositiveRange = 2.0       # m: size of density patches (patchy mode)
    profile_spacing: PositiveRange = (0.1, 1.0)   # profile scanner: m between measured cross-sections
    mls_pitch: PositiveRange = (0.02, 0.12)   # mobile mapping: m advance per helical scan line


class CavityParams(Strict):
    """Circular holes by a spatial Poisson process (occlusions, missing data)."""

    ratio_lining: FractionRange = 0.5   # share of the surface removed
    ratio_pavement: FractionRange = 0.1
    max_radius: NonNeg = 1.0          # radius ~ U(0, max_radius)


class NoiseParams(Strict):
    """Rectangular noise clusters by a spatial Poisson process, offset and tilted off the surface."""

    ratio_lining: NonNegRange = 0.05    # added noise points / lining points
    ratio_pavement: NonNegRange = 0.01
    resolution: Resolution = 0.05     # sampling of each cluster
    max_side: NonNeg = 0.5            # sides ~ U(0, max_side)
    max_offset: NonNeg = 0.3          # centre displaced along the normal ~ U(-max_offset/4, max_offset)
    max_tilt_deg: float = Field(90.0, ge=0, le=90)
    edge_fraction: Fraction = 0.0     # share of clusters put at edges (pavement junction, cavity rims)
    edge_width: NonNeg = 0.1          # how far from the edge line an edge cluster's centre may be
    stray_ratio: NonNegRange = 0.0        # isolated stray points anywhere in the tunnel volume / surface pts
    # bulk grain: loose points in front of the lining, in round patches (photogrammetry over dusty
    # or badly textured lining); off unless asked for
    grain_ratio: FractionRange = 0.0          # grain points / lining points
    grain_radius: PositiveRange = (0.3, 1.5)  # patch radius (m)
    grain_depth: NonNegRange = (0.03, 0.2)    # how far in front of the surface (m), uniform
    grain_density: FractionRange = (0.05, 0.5)   # patch points per m^2, as a share of 1 / res^2
    # fading lines: mixed-pixel streaks behind objects' edges along the scanner's rays, thinning
    # with distance and ending on the lining; off unless asked for
    streak_ratio: FractionRange = 0.0         # streak points / surface points
    streak_length: PositiveRange = (0.2, 1.5)  # m
    streak_fade: Positive = 0.4               # m: a point t along a streak is kept w.p. exp(-t / fade)
    streak_scanner_height: Positive = 1.6     # m above the pavement, on the centre plane


class JointParams(Strict):
    """Segmental lining: ring joints, longitudinal joints between segments, bolt pockets.

    Grooves and pockets carry their own components (``joint``, ``bolt_pocket``). Bolt pockets
    are recesses, not the intrados surface a deformation fit should use, and are classed with
    the non-lining points (as MoshNet's annotation does); joint grooves stay lining.
    """

    enabled: bool = False
    ring_width: Range = 1.5
    segments: int = Field(6, ge=1, le=12)
    joint_width: Positive = 0.02
    joint_depth: NonNeg = 0.015
    bolt_pockets: bool = True
    circumferential_bolts: int = Field(16, ge=0, le=64)   # bolts through each ring joint
    pocket_offset: Range = (0.15, 0.3)      # pocket centre from the ring joint along s (m)
    pocket_size: Range = (0.08, 0.18)       # pocket sides along s and along the arc (m)
    pocket_depth: Range = (0.03, 0.08)
    ring_step: NonNeg = 0.0           # max radial step between rings (dislocation), m


class TrackParams(Strict):
    """Track bed of a rail tunnel: concrete bed on the pavement plane, rails, sleepers, drain."""

    enabled: bool = False
    gauge: Positive = 1.435
    rail_height: Positive = 0.17
    bed_width: Range = 3.0            # raised concrete bed width (m)
    bed_height: Range = 0.05
    sleeper_spacing: Range = 0.6
    drain_width: Range = 0.3
    fill_height: Range = 0.0          # invert-fill concrete coating the lining above the bed (m of arc)


class WalkwayParams(Strict):
    """Evacuation walkway along one wall: a platform with its supports."""

    enabled: bool = False
    probability: Fraction = 1.0
    height_above_pavement: Range = (0.8, 1.2)
    width: Range = (0.6, 0.9)
    side: Literal["left", "right", "random"] = "random"


class CableParams(Strict):
    """Cable brackets on the walls and the cables lying on them."""

    enabled: bool = False
    bracket_spacing: Range = (0.8, 1.5)
    levels: tuple[int, int] = (3, 8)          # bracket levels per wall side
    level_spacing: Range = (0.15, 0.3)
    arm_length: Range = (0.15, 0.45)
    cable_radius: Range = (0.008, 0.035)
    cables_per_level: tuple[int, int] = (0, 4)
    band_start_deg: Range = (-40.0, -10.0)    # lowest bracket, angle from horizontal (both walls)


class PipeParams(Strict):
    """Pipes along the tunnel, held off the lining by clamps."""

    enabled: bool = False
    count: tuple[int, int] = (0, 3)
    radius: Range = (0.04, 0.15)
    standoff: Range = (0.03, 0.3)
    angle_deg: Range = (-60.0, 60.0)          # position on the wall, from horizontal


class FixtureParams(Strict):
    """Boxes, lights and signal poles at random places."""

    enabled: bool = False
    boxes_per_100m: NonNeg = 20.0
    box_size: Range = (0.1, 0.6)
    poles_per_100m: NonNeg = 4.0


class RockParams(Strict):
    """Unlined rock or shotcrete: smooth random undulation of the surface along its normal."""

    amplitude: NonNegRange = 0.0      # m, standard deviation of the undulation (0: smooth lining)
    scale: PositiveRange = (0.3, 2.0)  # m, wavelength of the undulation
    # drill-and-blast overbreak is rough at every scale: octaves > 1 add waves at half, quarter ...
    # the wavelength, each with ``persistence`` times the previous amplitude (total std unchanged)
    octaves: int = Field(1, ge=1, le=6)
    persistence: float = Field(0.6, gt=0.0, le=1.0)


class CatenaryParams(Strict):
    """Railway overhead line: contact and messenger wires near the crown, droppers, cantilevers."""

    enabled: bool = False
    drop: Range = (0.4, 1.2)          # m from the crown down to the contact wire
    wire_radius: Range = (0.006, 0.012)
    cantilever_spacing: Range = (8.0, 25.0)   # m between cantilevers / hangers
    offset: Range = (-0.4, 0.4)       # m across from the tunnel centre (each track has one)
    tracks: tuple[int, int] = (1, 1)   # overhead lines (double-track: 2)


class HangingParams(Strict):
    """Road-tunnel equipment under the crown: jet fans, lamps, signs."""

    enabled: bool = False
    per_100m: NonNeg = 6.0
    size: Range = (0.3, 1.2)          # m, along the tunnel and across
    drop: Range = (0.2, 0.8)          # m below the lining


class Variant(Strict):
    """One kind of tunnel in a mixed preset: drawn with probability ``weight`` / total and
    applied to the base recipe as nested overrides (``set``)."""

    name: str
    weight: Positive = 1.0
    set: dict = Field(default_factory=dict)


class AncillaryParams(Strict):
    """Non-structural things real tunnels have (the method's stated limits)."""

    track: TrackParams = TrackParams()
    walkway: WalkwayParams = WalkwayParams()
    cables: CableParams = CableParams()
    pipes: PipeParams = PipeParams()
    surface_cables: PipeParams = PipeParams(count=(0, 0), radius=(0.005, 0.02),
                                            standoff=(0.0, 0.02), angle_deg=(-45.0, 90.0))
    fixtures: FixtureParams = FixtureParams()
    catenary: CatenaryParams = CatenaryParams()
    hanging: HangingParams = HangingParams()
    shadows: bool = True      # lining hidden behind each component (as a scanner sees it)


class DeformationParams(Strict):
    """Known lining deformation, recorded as truth: ovalisation, local bulges, and for any
    profile a crown settlement with a wall convergence (the profile shrinks about its centre
    until its span is ``2 * wall_convergence`` narrower and moves until its crown is
    ``crown_settlement`` lower: the same profile family, so a fit of that family measures it)."""

    ovalisation: Range = 0.0          # radial amplitude d of d*cos(2(theta - theta0)), m
    ovalisation_angle_deg: Range = 0.0
    bulges_per_100m: NonNeg = 0.0
    bulge_amplitude: Range = (0.005, 0.03)   # m, positive = inward
    bulge_sigma: Range = (0.2, 0.6)          # m
    crown_settlement: Range = 0.0     # m the crown moves down (negative: up)
    wall_convergence: Range = 0.0     # m each wall moves in at the greatest width (negative: out)


class SynthParams(Strict):
    """One synthetic tunnel sample's recipe."""

    name: str = "custom"
    scheme: SchemeName = "full"
    length: PositiveRange = 40.0
    resolution: ResolutionRange = 0.01   # surface sampling step (m), RESOLUTION_RANGE
    roughness: NonNegRange = 0.002     # sigma of normal jitter (m)
    tangential_jitter: Fraction = 1.0  # fraction of a grid step of uniform in-surface jitter
    profile: ProfileParams = ProfileParams()
    alignment: AlignmentParams = AlignmentParams()
    pose: PoseParams = PoseParams()
    density: DensityParams = DensityParams()
    cavities: CavityParams = CavityParams()
    noise: NoiseParams = NoiseParams()
    joints: JointParams = JointParams()
    ancillary: AncillaryParams = AncillaryParams()
    deformation: DeformationParams = DeformationParams()
    rock: RockParams = RockParams()
    variants: list[Variant] | None = None   # mixed preset: each sample draws one tunnel kind
    sensors: list[Variant] | None = None    # ... and, independently, one sensor model

    @model_validator(mode="after")
    def _variants_valid(self):
        for v in self.variants or []:   # each combination must make a valid recipe
            for sensor in self.sensors or [None]:
                self.with_variant(v, sensor)
        return self

    def with_variant(self, *variants: "Variant | None") -> "SynthParams":
        """One concrete recipe: the base (without its variant lists) plus each ``variant.set``."""
        data = self.model_dump()
        data["variants"] = data["sensors"] = None
        for v in variants:
            if v is None:
                continue
            try:
                data = _merge(data, v.set)
                SynthParams.model_validate(data)
            except Exception as exc:
                raise ValueError(f"variant {v.name!r}: {exc}") from None
        return SynthParams.model_validate(data)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


class SynthesizeParams(Strict):
    """Parameters of the synthesize flow."""

    preset: str | None = Field("dpt", description="generator preset (data/configs/NAME.yaml) or "
                               "a YAML path")
    config: SynthParams | None = None      # overrides the preset when given
    n: int = Field(20, ge=1, le=100_000, description="number of samples")
    out: Path = Field(Path("data/synthetic"), description="output folder")
    seed: int = Field(0, ge=0, description="run seed; sample i uses (seed, i)")
    workers: int | None = Field(None, ge=1, description="parallel workers (default: CPU cores)")
    dask_address: str | None = Field(None, description="existing Dask scheduler (prefect engine)")
    start_index: int = Field(0, ge=0, description="index of the first sample")
    overrides: dict | None = None           # dotted keys, e.g. {"length": 5}
    overwrite: bool = Field(False, description="replace existing samples")


def load_preset(name_or_path: str | Path) -> SynthParams:
    """A generator preset by name (``data/configs/<name>.yaml``) or from a YAML path."""
    import yaml

    from tunnelclean.errors import ConfigError

    p = Path(name_or_path)
    if not p.suffix:
        p = PRESET_DIR / f"{name_or_path}.yaml"
    if not p.is_file():
        avail = sorted(q.stem for q in PRESET_DIR.glob("*.yaml"))
        raise ConfigError(f"{p}: no such generator preset (available: {', '.join(avail)})")
    try:
        data = yaml.safe_load(p.read_text())
        if isinstance(data, dict) and "extends" in data:
            base = load_preset(data.pop("extends")).model_dump(mode="json")
            data = _extend(base, data)
        return SynthParams.model_validate(data)
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"{p}: invalid generator preset: {exc}") from exc


def _extend(base: dict, child: dict) -> dict:
    """A preset that ``extends`` another: its keys override the base's (nested dicts merged);
    its ``variants`` / ``sensors`` merge by name: an entry named like a base entry takes its new
    ``weight`` and merges its ``set`` into the base's, ``weight: 0`` drops it, a new name is added."""
    out = _merge(base, {k: v for k, v in child.items() if k not in ("variants", "sensors")})
    for key in ("variants", "sensors"):
        if key not in child:
            continue
        entries = {v["name"]: dict(v) for v in (base.get(key) or [])}
        for v in child[key] or []:
            old = entries.get(v["name"], {"name": v["name"], "weight": 1.0, "set": {}})
            entries[v["name"]] = {"name": v["name"], "weight": v.get("weight", old["weight"]),
                                  "set": _merge(old.get("set") or {}, v.get("set") or {})}
        out[key] = [v for v in entries.values() if v["weight"] > 0] or None
    return out


def apply_overrides(params: SynthParams, overrides: dict | None) -> SynthParams:
    """Copy of ``params`` with dotted-key overrides (``{"noise.ratio_lining": 0.1}``), validated."""
    if not overrides:
        return params
    data = params.model_dump()
    for key, value in overrides.items():
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                from tunnelclean.errors import ConfigError

                raise ConfigError(f"unknown parameter {key!r}")
            node = node[part]
        node[parts[-1]] = value
    return SynthParams.model_validate(data)
