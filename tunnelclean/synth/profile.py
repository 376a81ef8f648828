"""Tunnel cross-section profiles: circle, ellipse, horseshoe, or any chain of arcs.

A profile lives in the cross-section plane: ``x`` across the tunnel (left positive), ``z`` up,
metres, origin at the profile centre. It is stored as a dense polyline parameterised by arc
length ``u`` and clipped to ``pavement_z <= z <= crown_z``; what remains is one piece (closed
crown) or two (open crown), each sampled on its own ``u`` grid.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Profile", "ProfilePiece", "circle_xz", "ellipse_xz", "arcs_xz", "horseshoe_arcs",
           "multicentre_arcs", "box_xz"]

_DENSE = 2e-4  # polyline step (m); chord error of a 2.75 m circle: ~2e-9 m


@dataclass
class ProfilePiece:
    """One connected part of the lining curve: points, unit tangents and outward normals by u."""

    u: np.ndarray        # (m,) cumulative arc length from the piece start
    xz: np.ndarray       # (m, 2)
    tangent: np.ndarray  # (m, 2) unit, direction of increasing u
    normal: np.ndarray   # (m, 2) unit, pointing out of the tunnel (into the rock)

    @property
    def length(self) -> float:
        return float(self.u[-1])

    def at(self, u: np.ndarray):
        """Position, tangent and outward normal at arc lengths ``u`` (linear interpolation)."""
        u = np.asarray(u, dtype=np.float64)
        out = []
        for arr in (self.xz, self.tangent, self.normal):
            out.append(np.stack([np.interp(u, self.u, arr[:, k]) for k in range(2)], axis=1))
        t = out[1] / np.linalg.norm(out[1], axis=1, keepdims=True)
        nrm = out[2] / np.linalg.norm(out[2], axis=1, keepdims=True)
        return out[0], t, nrm


def circle_xz(radius: float) -> np.ndarray:
    n = max(64, int(np.ceil(2 * np.pi * radius / _DENSE)))
    th = np.linspace(-np.pi / 2, 1.5 * np.pi, n + 1)
    return np.stack([radius * np.cos(th), radius * np.sin(th)], axis=1)


def ellipse_xz(a: float, b: float) -> np.ndarray:
    perim = np.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b)))
    n = max(64, int(np.ceil(perim / _DENSE)))
    th = np.linspace(-np.pi / 2, 1.5 * np.pi, n + 1)
    return np.stack([a * np.cos(th), b * np.sin(th)], axis=1)


def arcs_xz(arcs) -> np.ndarray:
    """A polyline through arcs given as (cx, cz, radius, start_deg, end_deg), in order."""
    parts = []
    for cx, cz, r, a0, a1 in arcs:
        a0, a1 = np.radians(a0), np.radians(a1)
        n = max(8, int(np.ceil(abs(a1 - a0) * r / _DENSE)))
        th = np.linspace(a0, a1, n + 1)
        seg = np.stack([cx + r * np.cos(th), cz + r * np.sin(th)], axis=1)
        parts.append(seg if not parts else seg[1:])
    return np.concatenate(parts)


def horseshoe_arcs(width: float, height: float) -> tuple[list[tuple], float]:
    """A railway horseshoe: crown semicircle of radius width/2, walls of radius width curving in.

    Returns the arcs (counter-clockwise from the right wall's foot) and the pavement height
    relative to the crown-arc centre.
    """
    r1 = width / 2.0
    zc = height - r1                     # crown-arc centre above the pavement
    if zc <= 0:
        raise ValueError(f"horseshoe height {height} must exceed half its width {r1}")
    r2 = 2.0 * r1
    drop = np.degrees(np.arcsin(min(zc / r2, 1.0)))
    arcs = [
        (-(r2 - r1), 0.0, r2, -drop, 0.0),      # right wall, from the pavement up to centre level
        (0.0, 0.0, r1, 0.0, 180.0),             # crown
        (r2 - r1, 0.0, r2, 180.0, 180.0 + drop),  # left wall, down to the pavement
    ]
    return arcs, -zc


def multicentre_arcs(half_width: float, upper: list[tuple[float, float]], wall_ratio: float,
                     below_deg: float, foot: tuple[float, float] | None,
                     pavement_frac: float) -> tuple[list[tuple], float]:
    """A tangent-continuous multi-centre (NATM) profile, symmetric about the vertical.

    Walking from the crown top towards +x... mirrored: ``upper`` lists (radius / R1, turn in
    degrees) of the arcs above the wall, the crown first (ratio 1); the wall arc (radius
    ``wall_ratio * R1``) turns to vertical, the springline (z = 0, width ``2 * half_width``), and
    ``below_deg`` further; an optional ``foot`` arc (ratio, turn) curves in towards the invert.
    Returns the arcs counter-clockwise from the +x foot and the pavement height,
    ``pavement_frac`` of the foot's depth below the springline above the lowest point.
    """
    ratios = [r for r, _ in upper] + [wall_ratio]
    turns = [np.radians(t) for _, t in upper]
    turns.append(np.pi / 2 - sum(turns))
    if turns[-1] <= 0:
        raise ValueError("multicentre: the arcs above the wall turn past vertical")
    ends = np.cumsum(turns)
    w_unit = float(sum(r * (np.sin(e) - np.sin(e - t)) for r, t, e in zip(ratios, turns, ends)))
    r1 = half_width / w_unit
    chain = [(r * r1, t) for r, t in zip(ratios, turns)]
    chain[-1] = (chain[-1][0], chain[-1][1] + np.radians(below_deg))
    if foot is not None:
        chain.append((foot[0] * r1, np.radians(foot[1])))
    # walk one half from the crown top (0, 0) going to -x: each centre lies on the inner normal
    half, p, ang = [], np.array([0.0, 0.0]), 90.0
    for r, phi in chain:
        c = p - r * np.array([np.cos(np.radians(ang)), np.sin(np.radians(ang))])
        a1 = ang + np.degrees(phi)
        half.append((float(c[0]), float(c[1]), float(r), float(ang), float(a1)))
        p = c + r * np.array([np.cos(np.radians(a1)), np.sin(np.radians(a1))])
        ang = a1
    z_spring = half[len(ratios) - 1][1]     # the wall arc's centre height: vertical tangent
    half = [(cx, cz - z_spring, r, a0, a1) for cx, cz, r, a0, a1 in half]
    mirror = [(-cx, cz, r, 180.0 - a1, 180.0 - a0) for cx, cz, r, a0, a1 in half][::-1]
    crown = (0.0, half[0][1], half[0][2], mirror[-1][3], half[0][4])
    arcs = mirror[:-1] + [crown] + half[1:]
    bottom = p[1] - z_spring
    return arcs, float(bottom * (1.0 - pavement_frac))


def box_xz(half_width: float, height: float, corner: float, below: float = 0.3) -> np.ndarray:
    """A cut-and-cover box with rounded top corners, counter-clockwise from the right wall's foot
    ``below`` metres under the pavement (z = 0 at the pavement, roof at ``height``)."""
    w, h, rc = half_width, height, min(corner, 0.95 * min(half_width, height))

    def line(a, b):
        n = max(2, int(np.ceil(np.hypot(b[0] - a[0], b[1] - a[1]) / _DENSE)))
        t = np.linspace(0, 1, n + 1)[:, None]
        return np.asarray(a) + t * (np.asarray(b) - np.asarray(a))

    def arc(c, a0, a1):
        n = max(8, int(np.ceil(abs(np.radians(a1 - a0)) * rc / _DENSE)))
        th = np.radians(np.linspace(a0, a1, n + 1))
        return np.stack([c[0] + rc * np.cos(th), c[1] + rc * np.sin(th)], 1)

    parts = [line((w, -below), (w, h - rc)), arc((w - rc, h - rc), 0.0, 90.0),
             line((w - rc, h), (-w + rc, h)), arc((-w + rc, h - rc), 90.0, 180.0),
             line((-w, h - rc), (-w, -below))]
    return np.concatenate([parts[0]] + [q[1:] for q in parts[1:]])


def _clip(xz: np.ndarray, zmin: float, zmax: float) -> list[np.ndarray]:
    """Pieces of a polyline with zmin <= z <= zmax, ends interpolated exactly onto the planes."""
    z = xz[:, 1]
    inside = (z >= zmin) & (z <= zmax)
    pieces = []
    idx = np.flatnonzero(inside)
    if len(idx) == 0:
        return pieces
    breaks = np.flatnonzero(np.diff(idx) > 1)
    for run in np.split(idx, breaks + 1):
        i0, i1 = run[0], run[-1]
        seg = [xz[i0:i1 + 1]]
        for j_in, j_out, where in ((i0, i0 - 1, 0), (i1, i1 + 1, 1)):
            if 0 <= j_out < len(xz):
                a, b = xz[j_in], xz[j_out]
                plane = zmin if b[1] < zmin else zmax
                t = (plane - a[1]) / (b[1] - a[1])
                p = a + t * (b - a)
                seg.insert(0, p[None]) if where == 0 else seg.append(p[None])
        pieces.append(np.concatenate(seg))
    return pieces


def _piece(xz: np.ndarray) -> ProfilePiece:
    d = np.diff(xz, axis=0)
    seg = np.linalg.norm(d, axis=1)
    keep = np.r_[True, seg > 1e-12]
    xz = xz[keep]
    d = np.diff(xz, axis=0)
    seg = np.linalg.norm(d, axis=1)
    u = np.r_[0.0, np.cumsum(seg)]
    t = np.empty_like(xz)
    t[1:-1] = d[1:] / seg[1:, None] + d[:-1] / seg[:-1, None]
    t[0], t[-1] = d[0] / seg[0], d[-1] / seg[-1]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    # counter-clockwise curve: the outward normal is the tangent turned clockwise
    nrm = np.stack([t[:, 1], -t[:, 0]], axis=1)
    return ProfilePiece(u=u, xz=xz, tangent=t, normal=nrm)


@dataclass
class Profile:
    """A clipped cross-section: lining pieces and the pavement chord between them."""

    pieces: list[ProfilePiece]
    pavement_z: float
    pavement_x: tuple[float, float]   # x where the lining starts and ends on the pavement
    kind: str
    params: dict

    @classmethod
    def build(cls, kind: str, params: dict, pavement_z: float, crown_z: float | None) -> "Profile":
        if kind == "circle":
            xz = circle_xz(params["radius"])
        elif kind == "ellipse":
            xz = ellipse_xz(params["a"], params["b"])
        elif kind == "horseshoe":
            arcs, pavement_z = horseshoe_arcs(params["width"], params["height"])
            xz = arcs_xz(arcs)
            params = {**params, "arcs": arcs}
        elif kind == "arcs":
            xz = arcs_xz(params["arcs"])
        elif kind == "multicentre":
            arcs, pavement_z = multicentre_arcs(
                params["half_width"], params["upper"], params["wall_ratio"],
                params["below_springline_deg"], params.get("foot"), params["pavement_frac"])
            xz = arcs_xz(arcs)
            params = {**params, "arcs": arcs}
        elif kind == "box":
            h = params["box_height"]
            xz = box_xz(params["half_width"], h, params["corner"])
            xz[:, 1] -= h / 2          # origin at mid-height, inside the section
            pavement_z = -h / 2
        else:
            raise ValueError(f"unknown profile kind {kind!r}")
        zmax = np.inf if crown_z is None else crown_z
        pieces = [_piece(p) for p in _clip(xz, pavement_z, zmax) if len(p) > 2]
        if not pieces:
            raise ValueError("profile lies entirely outside the pavement / crown planes")
        first, last = pieces[0].xz[0], pieces[-1].xz[-1]
        if abs(first[1] - pavement_z) > 1e-6 or abs(last[1] - pavement_z) > 1e-6:
            raise ValueError("pavement plane does not cut the profile; lower pavement_z")
        return cls(pieces=pieces, pavement_z=float(pavement_z),
                   pavement_x=(float(first[0]), float(last[0])), kind=kind, params=params)

    @property
    def lining_length(self) -> float:
        return float(sum(p.length for p in self.pieces))

    @property
    def pavement_width(self) -> float:
        return float(abs(self.pavement_x[0] - self.pavement_x[1]))

    def wall_x(self, z: float, side: int) -> float | None:
        """x of the lining at height ``z`` on the left (side=+1) or right (side=-1) wall."""
        best = None
        for p in self.pieces:
            zz = p.xz[:, 1]
            s = np.sign(zz - z)
            cross = np.flatnonzero(s[:-1] * s[1:] <= 0)
            for i in cross:
                a, b = p.xz[i], p.xz[i + 1]
                t = 0.0 if b[1] == a[1] else (z - a[1]) / (b[1] - a[1])
                x = a[0] + t * (b[0] - a[0])
                if np.sign(x) == side or x == 0:
                    if best is None or abs(x) > abs(best):
                        best = x
        return best

    def inside(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Whether cross-section points are inside the clipped profile (even-odd rule)."""
        poly = np.concatenate([p.xz for p in self.pieces])
        px, pz = poly[::50, 0], poly[::50, 1]
        px, pz = np.r_[px, poly[-1, 0]], np.r_[pz, poly[-1, 1]]
        res = np.zeros(len(x), dtype=bool)
        j = len(px) - 1
        for i in range(len(px)):
            cond = (pz[i] > z) != (pz[j] > z)
            xint = (px[j] - px[i]) * (z - pz[i]) / (pz[j] - pz[i] + 1e-300) + px[i]
            res ^= cond & (x < xint)
            j = i
        return res
