"""Ancillary components of real tunnels: track bed and rails, walkway, cable brackets and cables,
pipes, wall boxes and poles, each with the lining it hides from a scanner (its shadow).

Everything is built in local tunnel coordinates ``(s, x, z)`` and labelled by component id
(:data:`tunnelclean_schemas.classes.COMPONENTS`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tunnelclean.synth.primitives import sample_cylinders, sample_rectangles
from tunnelclean_schemas.classes import COMPONENTS
from tunnelclean_schemas.common import sample

__all__ = ["Part", "Scene", "build_ancillary"]

_S = np.array([1.0, 0.0, 0.0])
_X = np.array([0.0, 1.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])


@dataclass
class Part:
    """Points of one component kind, local coordinates."""

    pts: np.ndarray
    component: int
    truth: dict | None = None


class Scene:
    """What the component builders need: profile, surfaces to shade, sampling, randomness."""

    def __init__(self, profile, length, res, rng, lining, pavement, jitter=1.0, shadows=True):
        from scipy.spatial import cKDTree

        self.profile, self.length, self.res, self.rng = profile, length, res, rng
        self.lining, self.pavement, self.jitter = lining, pavement, jitter
        self.shadows = shadows
        pts = np.concatenate([p.xz for p in profile.pieces])
        self._piece_of = np.concatenate([np.full(len(p.xz), i) for i, p in enumerate(profile.pieces)])
        self._u_of = np.concatenate([p.u for p in profile.pieces])
        self._tree = cKDTree(pts)
        self.x_min = min(profile.pavement_x)

    def wall(self, z: float, side: int) -> float | None:
        return self.profile.wall_x(z, side)

    def lining_uv(self, x: float, z: float) -> tuple[int, float]:
        _, i = self._tree.query([x, z])
        return int(self._piece_of[i]), float(self._u_of[i])

    def shade(self, x: float, z: float, half: float, s_lo: float, s_hi: float) -> None:
        """Hide the lining behind a component at (x, z): ``half`` metres of arc each side."""
        if not self.shadows:
            return
        piece, u = self.lining_uv(x, z)
        self.lining[piece].cut_rect(s_lo, s_hi, u - half, u + half)

    def shade_pavement(self, x_lo: float, x_hi: float, s_lo: float, s_hi: float) -> None:
        """Hide the pavement between x_lo and x_hi (from a scanner's view)."""
        if self.shadows:
            self.cover_pavement(x_lo, x_hi, s_lo, s_hi)

    def cover_pavement(self, x_lo: float, x_hi: float, s_lo: float, s_hi: float) -> None:
        """Remove the pavement where a component physically sits on it."""
        self.pavement.cut_rect(s_lo, s_hi, x_lo - self.x_min, x_hi - self.x_min)

    def rects(self, origin, e1, e2, len1, len2):
        return sample_rectangles(origin, e1, e2, len1, len2, self.res, self.rng, self.jitter)[0]

    def cylinders(self, start, axis, length, radius, facing, arc_deg=200.0):
        return sample_cylinders(start, axis, length, radius, facing, arc_deg, self.res,
                                self.rng, self.jitter)[0]


def _gather(*pieces) -> list[Part]:
    """One Part per component from ``(list of point arrays, component name)`` pairs, in order;
    components that produced no pieces are left out."""
    return [Part(np.concatenate(pts), COMPONENTS[name]) for pts, name in pieces if pts]


def _rep(v, k):
    return np.repeat(np.asarray(v, dtype=np.float64)[None], k, axis=0)


def _track(sc: Scene, p) -> list[Part]:
    rng, L, pav = sc.rng, sc.length, sc.profile.pavement_z
    bw = min(sample(p.bed_width, rng), 0.9 * sc.profile.pavement_width)
    bh = sample(p.bed_height, rng)
    dw = min(sample(p.drain_width, rng), 0.3 * bw)
    top = pav + bh
    sc.cover_pavement(-bw / 2, bw / 2, 0, L)
    # bed top either side of the drain, drain floor and walls, bed side faces
    o = [[0, -bw / 2, top], [0, dw / 2, top], [0, -dw / 2, top - 0.12],
         [0, -bw / 2, pav], [0, bw / 2, pav], [0, -dw / 2, top - 0.12], [0, dw / 2, top - 0.12]]
    e2 = [_X, _X, _X, _Z, _Z, _Z, _Z]
    l2 = [bw / 2 - dw / 2, bw / 2 - dw / 2, dw, bh, bh, 0.12, 0.12]
    bed = sc.rects(o, _rep(_S, 7), e2, L, l2)
    parts = [Part(bed, COMPONENTS["track_bed"])]
    # rails: head top and both faces, at +-gauge/2
    rh, hw = p.rail_height, 0.07
    rails = []
    for xc in (-p.gauge / 2, p.gauge / 2):
        rails.append(sc.rects([[0, xc - hw / 2, top + rh]], [_S], [_X], L, hw))
        rails.append(sc.rects([[0, xc - hw / 2, top], [0, xc + hw / 2, top]], _rep(_S, 2),
                              _rep(_Z, 2), L, rh))
        sc.shade_pavement(xc - hw, xc + hw, 0, L)
    parts.append(Part(np.concatenate(rails), COMPONENTS["rail"]))
    # sleeper / fastening blocks under each rail
    sp = max(sample(p.sleeper_spacing, rng), 0.3)
    s0 = np.arange(rng.random() * sp, L - 0.25, sp)
    blocks = []
    for xc in (-p.gauge / 2, p.gauge / 2):
        k = len(s0)
        org = np.stack([s0, np.full(k, xc - 0.3), np.full(k, top + 0.06)], axis=1)
        blocks.append(sc.rects(org, _rep(_S, k), _rep(_X, k), 0.25, 0.6))
        org2 = np.stack([s0, np.full(k, xc - 0.3), np.full(k, top)], axis=1)
        blocks.append(sc.rects(org2, _rep(_X, k), _rep(_Z, k), 0.6, 0.06))
    if blocks:
        parts.append(Part(np.concatenate(blocks), COMPONENTS["sleeper"]))
    return parts


def _walkway(sc: Scene, p) -> list[Part]:
    rng, L, pav = sc.rng, sc.length, sc.profile.pavement_z
    if rng.random() >= p.probability:
        return []
    side = {"left": 1, "right": -1}.get(p.side) or int(rng.choice([-1, 1]))
    zw = pav + sample(p.height_above_pavement, rng)
    xw = sc.wall(zw, side)
    if xw is None:
        return []
    width = sample(p.width, rng)
    x_edge = xw - side * width
    lo, hi = sorted((x_edge, xw))
    top = sc.rects([[0, lo, zw]], [_S], [_X], L, hi - lo)
    front = sc.rects([[0, x_edge, zw - 0.2]], [_S], [_Z], L, 0.2)
    posts_s = np.arange(rng.random() * 1.5, L, 1.5)
    k = len(posts_s)
    posts = sc.rects(np.stack([posts_s, np.full(k, x_edge), np.full(k, pav)], axis=1),
                     _rep(_S, k), _rep(_Z, k), 0.08, zw - 0.2 - pav)
    # the lining below the platform and the pavement under it are hidden
    wall_piece, u_top = sc.lining_uv(xw, zw)
    ends = sc.profile.pieces[wall_piece].length
    if sc.shadows and side == int(np.sign(sc.profile.pieces[wall_piece].xz[0, 0])):
        sc.lining[wall_piece].cut_rect(0, L, 0, u_top)
    elif sc.shadows:
        sc.lining[wall_piece].cut_rect(0, L, u_top, ends)
    if side > 0:
        sc.shade_pavement(x_edge, x_edge + 10.0, 0, L)
    else:
        sc.shade_pavement(x_edge - 10.0, x_edge, 0, L)
    return [Part(np.concatenate([top, front, posts]), COMPONENTS["walkway"])]


def _cables(sc: Scene, p) -> list[Part]:
    rng, L = sc.rng, sc.length
    arms, cables = [], []
    spacing = max(sample(p.bracket_spacing, rng), 0.3)
    stations = np.arange(rng.random() * spacing, L, spacing)
    radius = sc.profile.pieces[0].xz[:, 0].max()
    for side in (-1, 1):
        nlev = int(rng.integers(p.levels[0], p.levels[1] + 1))
        z = radius * np.sin(np.radians(sample(p.band_start_deg, rng)))
        dz = sample(p.level_spacing, rng)
        for _ in range(nlev):
            xw = sc.wall(z, side)
            if xw is None:
                break
            arm = sample(p.arm_length, rng)
            k = len(stations)
            org = np.stack([stations, np.full(k, min(xw, xw - side * arm)), np.full(k, z)], 1)
            arms.append(sc.rects(org, _rep(_S, k), _rep(_X, k), 0.05, arm))
            org2 = np.stack([stations, np.full(k, min(xw, xw - side * arm)), np.full(k, z - 0.04)], 1)
            arms.append(sc.rects(org2, _rep(_X, k), _rep(_Z, k), arm, 0.04))
            for s_k in stations:
                sc.shade(xw, z, 0.03, s_k - 0.01, s_k + 0.06)
            ncab = int(rng.integers(p.cables_per_level[0], p.cables_per_level[1] + 1))
            for c in range(ncab):
                rc = sample(p.cable_radius, rng)
                pos = min(0.03 + c * 2.5 * max(rc, 0.02), arm - rc)
                xc, zc = xw - side * pos, z + rc
                facing = -np.array([0.0, xc, zc]) / np.hypot(xc, zc)
                cables.append(sc.cylinders([[0, xc, zc]], [_S], L, rc, [facing]))
                sc.shade(xc + side * rc, zc, rc * 1.2, 0, L)
            z += dz
    return _gather((arms, "bracket"), (cables, "cable"))


def _pipes(sc: Scene, p, component: str = "pipe") -> list[Part]:
    """Cylinders along the tunnel held ``standoff`` off the lining (along its normal), with
    clamps every 2 m when they stand off far enough to need them."""
    rng, L = sc.rng, sc.length
    n = int(rng.integers(p.count[0], p.count[1] + 1))
    pipes, clamps = [], []
    radius = sc.profile.pieces[0].xz[:, 0].max()
    for _ in range(n):
        side = int(rng.choice([-1, 1]))
        rp = sample(p.radius, rng)
        gap = sample(p.standoff, rng)
        ang = np.radians(sample(p.angle_deg, rng))
        # a point on the lining in the direction of the angle (left wall mirrored for side -1)
        ray = np.array([side * np.cos(ang), np.sin(ang)])
        piece, u = sc.lining_uv(*(ray * radius))
        xz, _, nrm = sc.profile.pieces[piece].at(np.array([u]))
        wall, nout = xz[0], nrm[0]
        c = wall - nout * (gap + rp)
        facing = np.array([0.0, *(-nout)])
        pipes.append(sc.cylinders([[0, c[0], c[1]]], [_S], L, rp, [facing]))
        sc.shade(wall[0], wall[1], rp * 1.1, 0, L)
        st = np.arange(rng.random() * 2.0, L, 2.0)
        k = len(st)
        if k and gap > 0.025:
            # clamp: a strip from the wall to the pipe, perpendicular to the lining
            e1 = np.array([0.0, *(-nout)])
            org = np.stack([st, np.full(k, wall[0]), np.full(k, wall[1])], 1)
            clamps.append(sc.rects(org, _rep(e1, k), _rep(_S, k), gap + rp, 0.04))
    return _gather((pipes, component), (clamps, "bracket"))


def _fixtures(sc: Scene, p) -> list[Part]:
    rng, L = sc.rng, sc.length
    boxes, poles = [], []
    radius = sc.profile.pieces[0].xz[:, 0].max()
    for _ in range(rng.poisson(p.boxes_per_100m * L / 100.0)):
        side = int(rng.choice([-1, 1]))
        z = radius * np.sin(np.radians(rng.uniform(-50, 60)))
        xw = sc.wall(z, side)
        if xw is None:
            continue
        a, b, c = (sample(p.box_size, rng) for _ in range(3))
        c *= 0.5
        s0 = rng.uniform(0, max(L - a, 0.0))
        xf = xw - side * c
        lo, hi = sorted((xf, xw))
        boxes.append(sc.rects([[s0, xf, z - b / 2]], [_S], [_Z], a, b))
        boxes.append(sc.rects([[s0, lo, z + b / 2], [s0, lo, z - b / 2]], _rep(_S, 2),
                              _rep(_X, 2), a, hi - lo))
        boxes.append(sc.rects([[s0, lo, z - b / 2], [s0 + a, lo, z - b / 2]], _rep(_X, 2),
                              _rep(_Z, 2), hi - lo, b))
        sc.shade(xw, z, b / 2, s0, s0 + a)
    pav = sc.profile.pavement_z
    for _ in range(rng.poisson(p.poles_per_100m * L / 100.0)):
        side = int(rng.choice([-1, 1]))
        h = rng.uniform(0.8, 2.5)
        rp = rng.uniform(0.03, 0.08)
        x_wall = sc.wall(pav + 0.5, side)
        if x_wall is None:
            continue
        xc = x_wall - side * rng.uniform(0.3, 1.0)
        s0 = rng.uniform(0, L)
        facing = np.array([0.0, -np.sign(xc), 0.0])
        poles.append(sc.cylinders([[s0, xc, pav]], [_Z], h, rp, [facing], arc_deg=240.0))
    return _gather((boxes, "box"), (poles, "pole"))


def _crown_z(sc: Scene, x: float) -> float | None:
    """Height of the lining's roof above ``x`` (the highest profile point near that x)."""
    best = None
    for p in sc.profile.pieces:
        near = np.abs(p.xz[:, 0] - x) < 0.02
        if near.any():
            z = float(p.xz[near, 1].max())
            best = z if best is None else max(best, z)
    return best


def _catenary(sc: Scene, p) -> list[Part]:
    """Overhead line of a railway: contact and messenger wires, droppers, hangers from the roof."""
    rng, L = sc.rng, sc.length
    n_tracks = int(rng.integers(p.tracks[0], p.tracks[1] + 1))
    half = 0.5 * sc.profile.pavement_width
    centres = [0.0] if n_tracks == 1 else list(np.linspace(-0.5, 0.5, n_tracks) * min(4.5, half))
    wires, hangers = [], []
    down = np.array([0.0, 0.0, -1.0])
    for xc in centres:
        x = xc + sample(p.offset, rng)
        top = _crown_z(sc, x)
        if top is None:
            continue
        zc = top - sample(p.drop, rng)
        if zc < sc.profile.pavement_z + 3.0:
            zc = top - 0.25
        rw = sample(p.wire_radius, rng)
        zm = min(top - 0.1, zc + rng.uniform(0.2, 0.6))
        # wires zig-zag a little across the track (stagger), sampled as short straight pieces
        for z, r in ((zc, rw), (zm, 0.7 * rw)):
            st = np.arange(0.0, L, 1.0)
            xs = x + 0.2 * np.sin(2 * np.pi * st / 60.0 + rng.uniform(0, 6.3))
            k = len(st)
            wires.append(sc.cylinders(np.stack([st, xs, np.full(k, z)], 1), _rep(_S, k), 1.0, r,
                                      _rep(down, k)))
        sp = sample(p.cantilever_spacing, rng)
        for s0 in np.arange(rng.random() * sp, L, sp):
            hangers.append(sc.rects([[s0, x - 0.03, zc]], [_Z], [_X], top - zc, 0.06))
            hangers.append(sc.rects([[s0, x - 0.6, zm]], [_X], [_S], 1.2, 0.05))
            sc.shade(x, top, 0.1, s0 - 0.05, s0 + 0.1)
        for s0 in np.arange(rng.random() * 5.0, L, 5.0):   # droppers
            hangers.append(sc.cylinders([[s0, x, zc]], [_Z], max(zm - zc, 0.05), 0.004,
                                        [np.array([0.0, 1.0, 0.0])]))
    return _gather((wires, "cable"), (hangers, "bracket"))


def _hanging(sc: Scene, p) -> list[Part]:
    """Jet fans, lamps and signs under the roof: boxes on hangers, with the roof they hide."""
    rng, L = sc.rng, sc.length
    half = 0.5 * sc.profile.pavement_width
    boxes = []
    for _ in range(rng.poisson(p.per_100m * L / 100.0)):
        x = rng.uniform(-0.6, 0.6) * half
        top = _crown_z(sc, x)
        if top is None:
            continue
        a, b = sample(p.size, rng), sample(p.size, rng)
        c = rng.uniform(0.3, 1.0) * min(a, b)
        zt = top - sample(p.drop, rng)
        zb = zt - c
        s0 = rng.uniform(0, max(L - a, 0.0))
        x0 = x - b / 2
        boxes.append(sc.rects([[s0, x0, zb]], [_S], [_X], a, b))                 # underside
        boxes.append(sc.rects([[s0, x0, zb], [s0, x0 + b, zb]], _rep(_S, 2), _rep(_Z, 2), a, c))
        boxes.append(sc.rects([[s0, x0, zb], [s0 + a, x0, zb]], _rep(_X, 2), _rep(_Z, 2), b, c))
        boxes.append(sc.rects([[s0 + a / 2, x - 0.03, zt]], [_Z], [_X], top - zt, 0.06))
        sc.shade(x, top, b / 2, s0, s0 + a)
    return _gather((boxes, "box"))


def build_ancillary(sc: Scene, params) -> list[Part]:
    """All enabled components (``params``: :class:`tunnelclean_schemas.synth.AncillaryParams`)."""
    parts: list[Part] = []
    if params.track.enabled:
        parts += _track(sc, params.track)
    if params.walkway.enabled:
        parts += _walkway(sc, params.walkway)
    if params.cables.enabled:
        parts += _cables(sc, params.cables)
    if params.pipes.enabled:
        parts += _pipes(sc, params.pipes)
    if params.surface_cables.enabled:
        parts += _pipes(sc, params.surface_cables, component="cable")
    if params.fixtures.enabled:
        parts += _fixtures(sc, params.fixtures)
    if params.catenary.enabled:
        parts += _catenary(sc, params.catenary)
    if params.hanging.enabled:
        parts += _hanging(sc, params.hanging)
    return [p for p in parts if len(p.pts)]
