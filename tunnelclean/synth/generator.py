"""The synthetic tunnel generator: labelled point clouds with known geometry.

``generate(params, seed)`` builds one sample: lining and pavement sampled on regular grids with
jitter and roughness, Poisson cavities, ancillary components with their shadows, density
variation, Poisson noise clusters (some at edges), stray points, known deformation; then maps
everything through the alignment to world coordinates and labels it under the class scheme.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from tunnelclean.labels import get_scheme
from tunnelclean.synth.alignment import Alignment
from tunnelclean.synth.ancillary import Part, Scene, build_ancillary
from tunnelclean.synth.noise import (cluster_sizes_until, fading_lines, grain_patches,
                                     noise_clusters)
from tunnelclean.synth.profile import Profile
from tunnelclean.synth.surfaces import GridSurface, poisson_cavities
from tunnelclean_schemas.classes import COMPONENTS
from tunnelclean_schemas.common import sample
from tunnelclean_schemas.synth import SynthParams

__all__ = ["SyntheticTunnel", "generate", "resolve", "planned_points"]

log = logging.getLogger(__name__)


@dataclass
class SyntheticTunnel:
    """One generated sample: world coordinates, component ids, LAS class codes, truth."""

    xyz: np.ndarray
    component: np.ndarray
    classification: np.ndarray
    truth: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.xyz)


def pick_variant(params: SynthParams, rng: np.random.Generator) -> tuple[SynthParams, str | None]:
    """A mixed preset's recipe for one sample: a tunnel kind and a sensor, each drawn by weight
    (a preset without variant lists is its own recipe)."""
    if not params.variants and not params.sensors:
        return params, None
    chosen = []
    for group in (params.variants, params.sensors):
        if group:
            w = np.array([v.weight for v in group], float)
            chosen.append(group[int(rng.choice(len(w), p=w / w.sum()))])
    return params.with_variant(*chosen), "/".join(v.name for v in chosen)


def _profile_dims(pr, scale: float, rng: np.random.Generator) -> dict:
    dims: dict = {}
    if pr.kind == "circle":
        dims["radius"] = sample(pr.radius, rng) * scale
    elif pr.kind == "ellipse":
        a = sample(pr.a, rng)
        b = sample(pr.b, rng)
        dims["a"], dims["b"] = a * scale, min(a, b) * scale
    elif pr.kind == "horseshoe":
        dims["width"], dims["height"] = sample(pr.width, rng) * scale, sample(pr.height, rng) * scale
    elif pr.kind == "multicentre":
        crown = sample(pr.crown_sweep_deg, rng)
        side = sample(pr.side_ratio, rng)
        upper = [(1.0, crown)]
        if pr.n_arcs == 5:
            shoulder = min(sample(pr.shoulder_sweep_deg, rng), 85.0 - crown)
            upper.append((float(rng.uniform(side, 1.0)), shoulder))
        dims.update(half_width=sample(pr.half_width, rng) * scale, upper=upper, wall_ratio=side,
                    below_springline_deg=sample(pr.below_springline_deg, rng),
                    foot=[float(rng.uniform(0.15, 0.35)), float(rng.uniform(25, 45))]
                    if pr.invert else None,
                    pavement_frac=sample(pr.pavement_frac, rng))
    elif pr.kind == "box":
        w, h = sample(pr.half_width, rng) * scale, sample(pr.box_height, rng) * scale
        dims.update(half_width=w, box_height=h, corner=sample(pr.corner_ratio, rng) * min(w, h))
    else:
        dims["arcs"] = [(a.cx * scale, a.cz * scale, a.radius * scale, a.start_deg, a.end_deg)
                        for a in pr.arcs]
    return dims


def resolve(params: SynthParams, rng: np.random.Generator) -> dict:
    """Draw every ranged parameter once: the concrete recipe of one sample (goes to the sidecar)."""
    pr = params.profile
    scale = sample(pr.scale, rng)
    dims = _profile_dims(pr, scale, rng)
    al = params.alignment
    radius = sample(al.horizontal_radius, rng) if al.horizontal_radius else None
    if radius:
        sign = {"left": 1, "right": -1}.get(al.curve_direction) or int(rng.choice([-1, 1]))
        radius *= sign
    offset = np.asarray(params.pose.offset, float) + rng.uniform(-1, 1, 3) * params.pose.jitter_offset
    de = params.deformation
    # draws only for the features a recipe uses, so older presets keep their random streams
    rock = {"amplitude": sample(params.rock.amplitude, rng), "scale": None}
    if rock["amplitude"] > 0:
        rock["scale"] = sample(params.rock.scale, rng)
    if params.rock.octaves > 1:
        rock["octaves"] = params.rock.octaves
        rock["persistence"] = params.rock.persistence
    d = params.density
    dens = {"scanner_spacing": sample(d.scanner_spacing, rng),
            "reference_range": sample(d.reference_range, rng),
            "station_offset": sample(d.station_offset, rng),
            "profile_spacing": sample(d.profile_spacing, rng) if d.mode == "profile" else None,
            "mls_pitch": sample(d.mls_pitch, rng) if d.mode == "mls" else None}
    return {
        "length": sample(params.length, rng),
        "resolution": sample(params.resolution, rng),
        "roughness": sample(params.roughness, rng),
        "rock": rock,
        "density": dens,
        "profile": {"kind": pr.kind, **dims,
                    "pavement_z": sample(pr.pavement_z, rng) * scale, "crown_z":
                    None if pr.crown_z is None else pr.crown_z * scale},
        "alignment": {"horizontal_radius": radius, "grade": sample(al.grade, rng)},
        "pose": {"yaw_deg": sample(params.pose.yaw_deg, rng), "offset": offset.tolist()},
        "ring_width": sample(params.joints.ring_width, rng),
        "ovalisation": sample(de.ovalisation, rng),
        "ovalisation_angle_deg": sample(de.ovalisation_angle_deg, rng),
    }


class _Lining:
    """Per-point lining displacement along the outward normal: ovalisation, bulges, joints, and
    a crown settlement with a wall convergence of any profile (a similarity of the profile)."""

    def __init__(self, params: SynthParams, rec: dict, length: float, rng: np.random.Generator):
        self.p, self.rec, self.length = params, rec, length
        self.delta = rec["ovalisation"]
        self.theta0 = np.radians(rec["ovalisation_angle_deg"])
        de = params.deformation
        # plain numbers draw nothing, so presets without these keep their random streams
        self.settlement = sample(de.crown_settlement, rng) if de.crown_settlement else 0.0
        self.convergence = sample(de.wall_convergence, rng) if de.wall_convergence else 0.0
        self._shape = None
        self.scale, self.lift = 1.0, 0.0
        if self.settlement or self.convergence:
            span, crown = self.shape()[1:]
            # x -> f x + (0, t): span f * span = span - 2 c, crown f * crown + t = crown - s
            self.scale = 1.0 - 2.0 * self.convergence / span
            self.lift = (1.0 - self.scale) * crown - self.settlement
        j = params.joints
        self.rings = None
        if j.enabled:
            w = rec["ring_width"]
            self.ring_start = -rng.random() * w
            n = int(np.ceil((length - self.ring_start) / w)) + 1
            seg = 2 * np.pi / j.segments
            self.ring_rot = rng.integers(0, 2, n) * seg / 2 + rng.uniform(-0.05, 0.05, n)
            self.ring_shift = rng.uniform(-1, 1, (n, 2)) * j.ring_step
            self.rings = n
            self.pocket_offset = sample(j.pocket_offset, rng)
            self.pocket_size = (sample(j.pocket_size, rng), sample(j.pocket_size, rng))
            self.pocket_depth = sample(j.pocket_depth, rng)
        nb = rng.poisson(de.bulges_per_100m * length / 100.0)
        self.bulges = [{"s": float(rng.uniform(0, length)), "theta_deg": float(rng.uniform(-60, 240)),
                        "amplitude": sample(de.bulge_amplitude, rng),
                        "sigma": sample(de.bulge_sigma, rng)} for _ in range(nb)]

    @property
    def active(self) -> bool:
        return bool(self.delta) or bool(self.bulges) or self.rings is not None or \
            self.scale != 1.0 or bool(self.lift)

    def shape(self):
        """The undeformed clipped profile, its span (greatest width, m) and crown (top, m)."""
        if self._shape is None:
            pr = self.rec["profile"]
            prof = Profile.build(pr["kind"], pr, pr["pavement_z"], pr["crown_z"])
            xz = np.concatenate([q.xz for q in prof.pieces])
            self._shape = (prof, float(np.ptp(xz[:, 0])), float(xz[:, 1].max()))
        return self._shape

    def smooth(self, xz: np.ndarray, nrm: np.ndarray) -> np.ndarray:
        """Outward displacement of profile points (m) by the terms that shape the whole
        section: ovalisation and the settlement / convergence similarity."""
        d = np.zeros(len(xz))
        if self.delta:
            d += self.delta * np.cos(2 * (np.arctan2(xz[:, 1], xz[:, 0]) - self.theta0))
        if self.scale != 1.0 or self.lift:
            d += (self.scale - 1.0) * np.einsum("ij,ij->i", xz, nrm) + self.lift * nrm[:, 1]
        return d

    def displacement(self, s_rows, xz, nrm, ii, jj) -> np.ndarray:
        """Outward displacement of lining cells (rows ``ii`` at chainage ``s_rows``, columns ``jj``
        at profile points ``xz`` with normals ``nrm``), from terms that depend on the row, the
        column, or the ring and column, so the cost per point is a few gathers."""
        theta = np.arctan2(xz[:, 1], xz[:, 0])
        rad = np.hypot(xz[:, 0], xz[:, 1])
        d = np.zeros(len(ii))
        if self.delta or self.scale != 1.0 or self.lift:
            d += self.smooth(xz, nrm)[jj]
        for b in self.bulges:
            rows = np.abs(s_rows - b["s"]) < 4 * b["sigma"]
            sel = rows[ii]
            if sel.any():
                arc = (theta - np.radians(b["theta_deg"])) * rad
                q = ((s_rows[ii[sel]] - b["s"]) ** 2 + arc[jj[sel]] ** 2) / (2 * b["sigma"] ** 2)
                d[sel] -= b["amplitude"] * np.exp(-q)
        kind = np.zeros(len(ii), dtype=np.uint8)      # 0 lining, 1 joint groove, 2 bolt pocket
        if self.rings is not None:
            j = self.p.joints
            w = self.rec["ring_width"]
            rel = s_rows - self.ring_start
            ring = np.clip(np.floor(rel / w).astype(np.int64), 0, self.rings - 1)
            ds = np.abs(rel - np.round(rel / w) * w)          # to the nearest ring joint
            half = j.joint_width / 2
            seg = 2 * np.pi / j.segments
            a = np.mod(theta[None, :] - self.ring_rot[:, None], seg)           # (rings, cols)
            arc = np.minimum(a, seg - a) * rad[None, :]                          # to a long. joint
            flat = ring[ii] * len(theta) + jj
            groove_s = (ds < half)[ii]
            groove_a = (arc < half).reshape(-1)[flat]
            d += j.joint_depth * (groove_s | groove_a)
            kind[groove_s | groove_a] = 1
            if j.bolt_pockets:
                pocket = self._pockets(ds, rel - ring * w, w, a, seg, rad, ring, ii, jj, flat)
                pocket &= kind == 0
                d[pocket] += self.pocket_depth
                kind[pocket] = 2
            if j.ring_step:
                shift = self.ring_shift[ring[ii]]
                d += shift[:, 0] * nrm[jj, 0] + shift[:, 1] * nrm[jj, 1]
        return d, kind

    def _pockets(self, ds, s_in, w, a, seg, rad, ring, ii, jj, flat) -> np.ndarray:
        """Bolt pockets: beside each ring joint at every circumferential bolt, and beside each
        longitudinal joint at a third and two thirds of the ring width."""
        j = self.p.joints
        hs, ha = self.pocket_size[0] / 2, self.pocket_size[1] / 2
        off = self.pocket_offset
        # ring-joint pockets (rows near the joint, columns near a bolt angle)
        row = (np.abs(ds - off) < hs)[ii]
        pocket = np.zeros(len(ii), dtype=bool)
        if j.circumferential_bolts:
            step = 2 * np.pi / j.circumferential_bolts
            b = np.mod(a + step / 2, step) - step / 2                            # (rings, cols)
            col = (np.abs(b) * rad[None, :] < ha).reshape(-1)[flat]
            pocket |= row & col
        # longitudinal-joint pockets on one side of each joint
        row2 = ((np.abs(s_in - w / 3) < hs) | (np.abs(s_in - 2 * w / 3) < hs))[ii]
        side = (a * rad[None, :])
        col2 = ((side > 0.04) & (side < 0.04 + 2 * ha)).reshape(-1)[flat]
        pocket |= row2 & col2
        return pocket

    def truth(self) -> dict:
        """Deformation truth; ``span`` and ``crown`` (m, profile frame: x across, z up about the
        profile centre) are those of the profile deformed by the smooth terms (not by bulges,
        joints or ring steps), ``*_undeformed`` without them."""
        prof, span0, crown0 = self.shape()
        xz = np.concatenate([q.xz for q in prof.pieces])
        nrm = np.concatenate([q.normal for q in prof.pieces])
        moved = xz + nrm * self.smooth(xz, nrm)[:, None]
        t = {"ovalisation": self.delta, "ovalisation_angle_deg": float(np.degrees(self.theta0)),
             "bulges": self.bulges, "crown_settlement": self.settlement,
             "wall_convergence": self.convergence, "span_undeformed": span0,
             "crown_undeformed": crown0, "span": float(np.ptp(moved[:, 0])),
             "crown": float(moved[:, 1].max())}
        if self.rings is not None:
            w = self.rec["ring_width"]
            t["rings"] = [{"ring": i, "s_start": float(self.ring_start + i * w),
                           "s_end": float(self.ring_start + (i + 1) * w),
                           "centre_shift": [float(-v) for v in self.ring_shift[i]]}
                          for i in range(self.rings)]
        return t


class _Density:
    """Keep probability of surface points: uniform, TLS scanner fall-off with range and incidence,
    patchy (photogrammetry), profile scanner (cross-section lines every ``profile_spacing``) or
    mobile mapping (helical scan lines ``mls_pitch`` apart).

    ``prob(s, x, z)`` broadcasts, so a grid is thinned from row and column coordinates before any
    point position is computed.
    """

    def __init__(self, d, rec: dict, length: float, res: float, rng: np.random.Generator):
        self.d, self.res = d, res
        spacing = rec["scanner_spacing"]
        self.stations = np.arange(rng.random() * spacing, length + spacing, spacing)
        self.station_xz = np.zeros((len(self.stations), 2))
        if rec["station_offset"] > 0:
            self.station_xz = rng.uniform(-1, 1, self.station_xz.shape) * rec["station_offset"]
        self.reference_range = rec["reference_range"]
        self.profile_spacing = rec["profile_spacing"]
        self.mls_pitch = rec["mls_pitch"]
        self.phase = rng.random() if self.lines else 0.0
        self.waves = []
        patch_scale = sample(d.patch_scale, rng)
        for _ in range(6):
            k = rng.normal(size=3)
            k *= 2 * np.pi / (patch_scale * np.linalg.norm(k))
            self.waves.append((k, rng.uniform(0, 2 * np.pi)))

    @property
    def lines(self) -> bool:
        """Whether the sensor records lines (profile / mobile scanners): noise is thinned too."""
        return self.d.mode in ("profile", "mls")

    def prob(self, s, x, z) -> np.ndarray | None:
        d = self.d
        if d.mode == "uniform":
            return None
        if d.mode == "scanner":
            s, x, z = np.broadcast_arrays(s, x, z)
            i = np.clip(np.searchsorted(self.stations, s), 1, max(1, len(self.stations) - 1))
            if len(self.stations) > 1:
                nearer = np.abs(s - self.stations[i - 1]) < np.abs(s - self.stations[i])
                k = np.where(nearer, i - 1, i)
            else:
                k = np.zeros(s.shape, np.int64)
            ds = s - self.stations[k]
            dx, dz = x - self.station_xz[k, 0], z - self.station_xz[k, 1]
            r2 = np.maximum(ds * ds + dx * dx + dz * dz, 1e-9)
            p = self.reference_range ** 2 / r2
            if d.incidence_power:
                rad = np.maximum(np.hypot(x, z), 1e-9)
                cos_inc = np.abs(dx * x + dz * z) / rad / np.sqrt(r2)
                p = p * cos_inc ** d.incidence_power
            return np.clip(p, d.min_keep, 1.0)
        if d.mode in ("profile", "mls"):
            if d.mode == "profile":
                pitch = self.profile_spacing
                u = s / pitch
            else:
                pitch = self.mls_pitch
                u = s / pitch - np.arctan2(z, x) / (2 * np.pi)
            frac = np.mod(u + self.phase, 1.0) * pitch
            return (frac < self.res).astype(np.float64)
        f = 0.0
        for k, ph in self.waves:
            f = f + np.cos(k[0] * s + k[1] * x + k[2] * z + ph)
        return np.clip(0.5 + f / 4, d.min_keep, 1.0)

    def thin_grid(self, surf, x_cols, z_cols, rng) -> None:
        p = self.prob(surf.s_grid[:, None], np.asarray(x_cols)[None, :], np.asarray(z_cols)[None, :])
        if p is not None:
            surf.mask &= rng.random(surf.mask.shape) < p

    def thin_points(self, pts, rng) -> np.ndarray:
        p = self.prob(pts[:, 0], pts[:, 1], pts[:, 2])
        return pts if p is None else pts[rng.random(len(pts)) < p]


class _Rock:
    """Unlined rock / shotcrete undulation along the surface normal: a sum of random plane waves
    in (chainage, profile arc length) with the given standard deviation and wavelength; with
    ``octaves`` > 1, further sets of waves at half, a quarter ... of the wavelength, each octave's
    amplitude ``persistence`` times the one before, the sum scaled back to ``amplitude``."""

    def __init__(self, amplitude: float, scale: float, rng: np.random.Generator, n: int = 12,
                 octaves: int = 1, persistence: float = 0.6):
        self.amplitude = amplitude
        ks, phases, weights = [], [], []
        for o in range(octaves):
            ang = rng.uniform(0, np.pi, n)
            wl = (scale / 2 ** o) * rng.uniform(0.5, 2.0, n)
            ks.append(np.stack([np.cos(ang), np.sin(ang)], 1) * (2 * np.pi / wl)[:, None])
            phases.append(rng.uniform(0, 2 * np.pi, n))
            weights.append(np.full(n, persistence ** o))
        self.k = np.concatenate(ks)
        self.phase = np.concatenate(phases)
        w = np.concatenate(weights)
        # each cosine has variance 1/2: the weighted sum has variance sum(w^2)/2
        self.weight = w * np.sqrt(2.0 / np.sum(w ** 2))

    def __call__(self, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        out = np.zeros(len(s))
        for (ks, ku), ph, w in zip(self.k, self.phase, self.weight):
            out += w * np.cos(ks * s + ku * u + ph)
        return out * self.amplitude


def planned_points(params: SynthParams, seed) -> tuple[int, dict]:
    """The surface grid cells one sample's generation allocates (lining and pavement, before
    holes and thinning: an upper bound of its surface points), and its drawn length and
    resolution; from the same random stream as :func:`generate`, without generating."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    params, _ = pick_variant(params, rng)
    rec = resolve(params, rng)
    L, res, pr = rec["length"], rec["resolution"], dict(rec["profile"])
    profile = Profile.build(pr["kind"], pr, pr["pavement_z"], pr["crown_z"])
    ns = max(1, int(round(L / res)))
    cells = ns * (sum(max(1, int(round(p.length / res))) for p in profile.pieces)
                  + max(1, int(round(profile.pavement_width / res))))
    return cells, {"length": L, "resolution": res}


def generate(params: SynthParams, seed) -> SyntheticTunnel:
    """One labelled synthetic tunnel. ``seed``: int, SeedSequence or Generator (explicit randomness)."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    params, variant = pick_variant(params, rng)
    rec = resolve(params, rng)
    if variant is not None:
        rec["variant"] = variant
    L, res = rec["length"], rec["resolution"]
    roughness = rec["roughness"]
    pr = rec["profile"]
    profile = Profile.build(pr["kind"], pr, pr["pavement_z"], pr["crown_z"])
    pr["pavement_z"] = profile.pavement_z
    lining = [GridSurface("lining", i, L, p.length, res) for i, p in enumerate(profile.pieces)]
    pave = GridSurface("pavement", 0, L, profile.pavement_width, res)

    # cavities come first: the components below are real objects, holes are missing data
    cav = params.cavities
    holes_l = poisson_cavities(lining, sample(cav.ratio_lining, rng), cav.max_radius, rng)
    holes_p = poisson_cavities([pave], sample(cav.ratio_pavement, rng), cav.max_radius, rng)

    scene = Scene(profile, L, res, rng, lining, pave, params.tangential_jitter,
                  shadows=params.ancillary.shadows)
    parts: list[Part] = build_ancillary(scene, params.ancillary)

    deform = _Lining(params, rec, L, rng)
    tj = params.tangential_jitter * res
    columns = [piece.at(surf.v_grid) for piece, surf in zip(profile.pieces, lining)]
    # density variation thins every real surface the same way, on the grids before positions
    density = _Density(params.density, rec["density"], L, res, rng)
    rock = _Rock(rec["rock"]["amplitude"], rec["rock"]["scale"], rng,
                 octaves=rec["rock"].get("octaves", 1),
                 persistence=rec["rock"].get("persistence", 0.6)) \
        if rec["rock"]["amplitude"] > 0 else None
    x_min = min(profile.pavement_x)
    for surf, (xz, _, _) in zip(lining, columns):
        density.thin_grid(surf, xz[:, 0], xz[:, 1], rng)
    density.thin_grid(pave, x_min + pave.v_grid, np.full(pave.mask.shape[1], profile.pavement_z), rng)
    for part in parts:
        part.pts = density.thin_points(part.pts, rng)
    # lining points in local (s, x, z); (piece, column) kept to look up normals for noise later
    lin_parts, lin_piece, lin_col, lin_kind = [], [], [], []
    for k, (surf, (xz, tan, nrm)) in enumerate(zip(lining, columns)):
        ii, jj = np.nonzero(surf.mask)
        n = len(ii)
        if n == 0:
            continue
        pts = np.empty((n, 3))
        pts[:, 0] = surf.s_grid[ii] + (rng.random(n) - 0.5) * tj
        du = (rng.random(n) - 0.5) * tj
        pts[:, 1] = xz[jj, 0] + tan[jj, 0] * du
        pts[:, 2] = xz[jj, 1] + tan[jj, 1] * du
        d = rng.normal(0.0, roughness, n) if roughness else np.zeros(n)
        if rock is not None:
            d += rock(pts[:, 0], surf.v_grid[jj] + 1000.0 * k)
        kind = None
        if deform.active:
            dd, kind = deform.displacement(surf.s_grid, xz, nrm, ii, jj)
            d += dd
        pts[:, 1] += nrm[jj, 0] * d
        pts[:, 2] += nrm[jj, 1] * d
        lin_parts.append(pts)
        lin_kind.append(np.zeros(n, np.uint8) if kind is None else kind)
        lin_piece.append(np.full(n, k, np.int32))
        lin_col.append(jj.astype(np.int32))
    lin = np.concatenate(lin_parts) if lin_parts else np.zeros((0, 3))
    lin_piece = np.concatenate(lin_piece) if lin_piece else np.zeros(0, np.int32)
    lin_col = np.concatenate(lin_col) if lin_col else np.zeros(0, np.int32)
    lin_kind = np.concatenate(lin_kind) if lin_kind else np.zeros(0, np.uint8)

    ii, jj = np.nonzero(pave.mask)
    pav = np.stack([
        pave.s_grid[ii] + (rng.random(len(ii)) - 0.5) * tj,
        x_min + pave.v_grid[jj] + (rng.random(len(ii)) - 0.5) * tj,
        profile.pavement_z + (rng.normal(0, roughness, len(ii)) if roughness
                              else np.zeros(len(ii))),
    ], 1)

    # noise clusters, a share of them at edges
    nz_ = params.noise
    noise_parts: list[Part] = []
    for surface_pts, ratio, holes, kind in (
        (lin, sample(nz_.ratio_lining, rng), holes_l, "lining"),
        (pav, sample(nz_.ratio_pavement, rng), holes_p, "pavement"),
    ):
        target = int(round(ratio * len(surface_pts)))
        if target <= 0 or len(surface_pts) == 0:
            continue
        sides = cluster_sizes_until(target, nz_.max_side, nz_.resolution, rng)
        k = len(sides)
        n_edge = int(round(nz_.edge_fraction * k))
        pick = rng.integers(0, len(surface_pts), k)
        centres = surface_pts[pick].copy()
        if kind == "lining":
            normals, tangents = np.zeros((k, 3)), np.zeros((k, 3))
            for piece_id, (_, tan, nrm) in enumerate(columns):
                sel = lin_piece[pick] == piece_id
                col = lin_col[pick][sel]
                normals[sel, 1:], tangents[sel, 1:] = nrm[col], tan[col]
        else:
            normals = np.tile([0.0, 0.0, -1.0], (k, 1))
            tangents = np.tile([0.0, 1.0, 0.0], (k, 1))
        if n_edge:
            ce, ne, te = _edge_centres(n_edge, profile, lining if kind == "lining" else [pave],
                                       holes, kind, L, nz_.edge_width, rng)
            centres[:n_edge], normals[:n_edge], tangents[:n_edge] = ce, ne, te
        pts = noise_clusters(centres, normals, tangents, sides, nz_.resolution, nz_.max_offset,
                             nz_.max_tilt_deg, rng)
        if n_edge:
            n_edge_pts = int(((np.floor(sides[:n_edge, 0] / nz_.resolution) + 1)
                              * (np.floor(sides[:n_edge, 1] / nz_.resolution) + 1)).sum())
            noise_parts.append(Part(pts[:n_edge_pts], COMPONENTS["edge_noise"]))
            pts = pts[n_edge_pts:]
        noise_parts.append(Part(pts, COMPONENTS["noise_cluster"]))
    noise_parts += _artefacts(nz_, profile, parts, L, res, len(lin),
                              len(lin) + len(pav) + sum(len(p.pts) for p in parts), rock, rng)
    if density.lines:
        # line scanners record noise only where they measure, like everything else
        for part in noise_parts:
            part.pts = density.thin_points(part.pts, rng)
    n_surface = len(lin) + len(pav) + sum(len(p.pts) for p in parts)
    n_stray = int(round(sample(nz_.stray_ratio, rng) * n_surface))
    if n_stray:
        noise_parts.append(Part(_stray(n_stray, profile, L, rng), COMPONENTS["stray"]))

    lining_comp = np.array([COMPONENTS["lining"], COMPONENTS["joint"], COMPONENTS["bolt_pocket"]],
                           np.uint8)[lin_kind]
    fill = sample(params.ancillary.track.fill_height, rng) if params.ancillary.track.enabled else 0.0
    if fill > 0:
        # invert-fill concrete coats the lining just above the bed: it is track bed, not lining
        near = np.zeros(len(lin), bool)
        for k, (surf, piece) in enumerate(zip(lining, profile.pieces)):
            sel = lin_piece == k
            u = surf.v_grid[lin_col[sel]]
            at_start = abs(piece.xz[0, 1] - profile.pavement_z) < 1e-6
            at_end = abs(piece.xz[-1, 1] - profile.pavement_z) < 1e-6
            hit = (at_start & (u < fill)) | (at_end & (u > piece.length - fill))
            near[np.flatnonzero(sel)[hit]] = True
        lining_comp[near] = COMPONENTS["track_bed"]
    all_parts = [Part(lin, COMPONENTS["lining"]), Part(pav, COMPONENTS["pavement"])] + parts + noise_parts
    local = np.concatenate([p.pts for p in all_parts])
    comp = np.concatenate([lining_comp] + [np.full(len(p.pts), p.component, np.uint8)
                                           for p in all_parts[1:]])
    align = Alignment(length=L, radius=rec["alignment"]["horizontal_radius"],
                      grade=rec["alignment"]["grade"], yaw=np.radians(rec["pose"]["yaw_deg"]),
                      offset=tuple(rec["pose"]["offset"]))
    xyz = align.to_world(local[:, 0], local[:, 1], local[:, 2])
    scheme = get_scheme(params.scheme)
    cls_idx = scheme.component_to_index()[comp]
    classification = scheme.index_to_codes(cls_idx)
    truth = {
        "recipe": rec,
        "profile_params": {k: v for k, v in profile.params.items() if k != "arcs"},
        "pavement_x": list(profile.pavement_x),
        "lining_length": profile.lining_length,
        "deformation": deform.truth(),
        "centreline": align.stations(1.0),
        "holes": {"lining": len(holes_l), "pavement": len(holes_p)},
        "counts": dict(zip(COMPONENTS, np.bincount(comp, minlength=len(COMPONENTS)).tolist())),
        "scheme": scheme.name,
    }
    if "arcs" in profile.params:
        truth["profile_params"]["arcs"] = [list(a) for a in profile.params["arcs"]]
    return SyntheticTunnel(xyz=xyz, component=comp, classification=classification, truth=truth)


def _artefacts(nz_, profile, parts, length, res, n_lining, n_surface, rock, rng):
    """Bulk grain and fading lines (both off unless the preset asks; no draw is made then, so
    samples of presets without them stay as they were)."""
    out: list[Part] = []
    if nz_.grain_ratio:
        target = int(round(sample(nz_.grain_ratio, rng) * n_lining))
        offset = None if rock is None else (lambda s, u, k: rock(s, u + 1000.0 * k))
        pts = grain_patches(target, profile.pieces, [p.u[-1] for p in profile.pieces], length,
                            res, nz_.grain_radius, nz_.grain_depth, nz_.grain_density, rng, offset)
        out.append(Part(pts, COMPONENTS["grain"]))
    if nz_.streak_ratio:
        target = int(round(sample(nz_.streak_ratio, rng) * n_surface))
        # every object point may start one (for a pipe or a cable nearly every point is near its
        # silhouette); the beam behind an object's edge ends on the lining
        obj = np.concatenate([p.pts for p in parts]) if parts else np.zeros((0, 3))
        pts = fading_lines(target, obj, length, profile.pavement_z + nz_.streak_scanner_height,
                           20.0, nz_.streak_length, nz_.streak_fade, max(0.01, res), rng,
                           profile.inside)
        out.append(Part(pts, COMPONENTS["streak"]))
    return out


def _edge_centres(n, profile, surfaces, holes, kind, length, width, rng):
    """Centres, normals and tangents of edge clusters: at the pavement junction and cavity rims."""
    rim = np.zeros(n, bool) if not holes else (rng.random(n) < 0.5) | (kind == "pavement")
    which = rng.integers(0, len(holes), n) if holes else np.zeros(n, np.int64)
    hs = np.array([[h["surface"], h["s"], h["v"], h["radius"]] for h in holes]) if holes \
        else np.zeros((1, 4))
    phi = rng.uniform(0, 2 * np.pi, n)
    surf_id = np.where(rim, hs[which, 0], rng.integers(0, len(surfaces), n)).astype(np.int64)
    lv = np.array([s.length_v for s in surfaces])
    s = np.where(rim, hs[which, 1] + hs[which, 3] * np.cos(phi), rng.uniform(0, length, n))
    junction = np.where(rng.random(n) < 0.5, 0.0, lv[surf_id])
    v = np.where(rim, hs[which, 2] + hs[which, 3] * np.sin(phi), junction)
    v = np.clip(v + rng.uniform(-width, width, n), 0, lv[surf_id])
    centres = np.zeros((n, 3))
    normals = np.zeros((n, 3))
    tangents = np.zeros((n, 3))
    centres[:, 0] = s
    if kind == "lining":
        for k, surf in enumerate(surfaces):
            sel = surf_id == k
            if sel.any():
                xz, t, nr = profile.pieces[surf.piece].at(v[sel])
                centres[sel, 1:], normals[sel, 1:], tangents[sel, 1:] = xz, nr, t
    else:
        centres[:, 1] = min(profile.pavement_x) + v
        centres[:, 2] = profile.pavement_z
        normals[:, 2] = -1.0
        tangents[:, 1] = 1.0
    return centres, normals, tangents


def _stray(n, profile, length, rng):
    pts = []
    xs = np.concatenate([p.xz[:, 0] for p in profile.pieces])
    zs = np.concatenate([p.xz[:, 1] for p in profile.pieces])
    while sum(len(p) for p in pts) < n:
        m = 2 * n
        x = rng.uniform(xs.min(), xs.max(), m)
        z = rng.uniform(profile.pavement_z, zs.max(), m)
        ok = profile.inside(x, z)
        pts.append(np.stack([rng.uniform(0, length, m), x, z], 1)[ok])
    return np.concatenate(pts)[:n]
