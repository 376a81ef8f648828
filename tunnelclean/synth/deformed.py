"""Two-epoch tunnel lining with an exact deformation truth that no fitted model represents.

A profile (circle, horseshoe, multi-centre, box) is a dense polyline in the section plane (x
across, y up, metres, y = 0 on the floor). A deformation moves every point of it smoothly: an
ellipse squeeze, a crown squeeze that vanishes at the springlines, a local wall bulge, or the
settlement-and-convergence of a horseshoe's crown and walls. The truth (crown = highest point,
span = greatest width) is read off the dense deformed polyline, not off any model, so a
measurement tested against it is tested against what the lining does.

Clouds are sampled on rings every ``spacing`` metres along a straight axis, every ``spacing``
metres along the lining, with gaussian noise; optionally with a flat floor (pavement).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tunnelclean.synth.profile import (arcs_xz, box_xz, circle_xz, horseshoe_arcs,
                                       multicentre_arcs)

__all__ = ["PROFILES", "DEFORMATIONS", "DeformedProfile", "deformed_profile", "ring_points",
           "tunnel_points"]

PROFILES = ("circle", "horseshoe", "multicentre", "box")
DEFORMATIONS = ("none", "ellipse", "crown_squeeze", "wall_bulge", "settle_converge")


def _curve(kind: str) -> tuple[np.ndarray, float]:
    """Dense lining polyline above the floor (y = 0) and the springline height (m)."""
    if kind == "circle":            # a 2.75 m metro ring, floor 1.9 m below its centre
        xy, spring = circle_xz(2.75), 1.9
    elif kind == "horseshoe":       # crown semicircle r 3 m, walls r 6 m, 1.5 m of wall
        arcs, floor = horseshoe_arcs(6.0, 4.5)
        xy, spring = arcs_xz(arcs), -floor
    elif kind == "multicentre":
        arcs, floor = multicentre_arcs(5.0, [(1.0, 30.0), (0.6, 35.0)], 1.4, 10.0, None, 0.0)
        xy, spring = arcs_xz(arcs), -floor
    elif kind == "box":             # 8 m wide, 5 m high, 0.5 m corner fillets
        xy, spring = box_xz(4.0, 5.0, 0.5, below=0.0), 2.5
        return xy, spring
    else:
        raise ValueError(f"unknown profile {kind!r}; one of {PROFILES}")
    xy = xy + np.array([0.0, spring])
    return xy[xy[:, 1] >= 0.0], spring


def _deform(xy: np.ndarray, spring: float, kind: str, size: float) -> np.ndarray:
    """``xy`` moved by deformation ``kind`` of amplitude ``size`` (m)."""
    x, y = xy[:, 0], xy[:, 1]
    top = float(y.max())
    half = float(np.abs(x).max())
    out = xy.copy()
    if kind == "none":
        return out
    if kind == "ellipse":           # widen by 2 size, the crown down by size: about mid-height
        mid = 0.5 * top
        out[:, 0] = x * (1.0 + size / half)
        out[:, 1] = mid + (y - mid) * (1.0 - size / (top - mid))
    elif kind == "crown_squeeze":   # above the springline, radially in by size * sin^2(phi)
        up = y > spring
        rel = xy[up] - np.array([0.0, spring])
        rad = np.linalg.norm(rel, axis=1)
        phi = np.arctan2(rel[:, 1], np.abs(rel[:, 0]))
        out[up] -= (size * np.sin(phi) ** 2 / np.maximum(rad, 1e-9))[:, None] * rel
    elif kind == "wall_bulge":      # the +x wall out by size, a bump 0.6 m wide about the springline
        right = x > 0
        out[right, 0] += size * np.exp(-0.5 * ((y[right] - spring) / 0.6) ** 2)
    elif kind == "settle_converge":  # crown (-c cos phi sign x, -size sin phi), walls c in
        c = 0.4 * size
        up = y > spring
        phi = np.arctan2(y[up] - spring, np.abs(x[up]))
        out[up, 0] -= c * np.cos(phi) * np.sign(x[up])
        out[up, 1] -= size * np.sin(phi)
        out[~up, 0] -= c * np.sign(x[~up])
    else:
        raise ValueError(f"unknown deformation {kind!r}; one of {DEFORMATIONS}")
    return out


@dataclass
class DeformedProfile:
    xy: np.ndarray          # (m, 2) dense lining polyline, section frame
    spring: float           # springline height above the floor (m)
    crown: float            # the roof's height mid-way across (m above the floor): the apex of
                            # these symmetric profiles, the middle of a flat or sagging roof
    span: float             # greatest width (m)


def deformed_profile(kind: str, deformation: str = "none", size: float = 0.0) -> DeformedProfile:
    """The profile ``kind`` deformed, with its truth read off the dense polyline."""
    xy, spring = _curve(kind)
    xy = _deform(xy, spring, deformation, size)
    upper = xy[xy[:, 1] > spring]
    order = np.argsort(upper[:, 0])
    crown = float(np.interp(0.0, upper[order, 0], upper[order, 1]))
    return DeformedProfile(xy, spring, crown, float(np.ptp(xy[:, 0])))


def _resample(xy: np.ndarray, step: float, rng: np.random.Generator) -> np.ndarray:
    """Points every ``step`` m along the polyline, from a random start (no grid coincidences)."""
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    u = np.r_[0.0, np.cumsum(seg)]
    t = np.arange(rng.uniform(0, step), u[-1], step)
    return np.stack([np.interp(t, u, xy[:, 0]), np.interp(t, u, xy[:, 1])], 1)


def ring_points(profile: DeformedProfile, spacing: float, noise: float,
                rng: np.random.Generator) -> np.ndarray:
    """One ring of lining points (n, 2) with gaussian noise of ``noise`` m in the plane."""
    p = _resample(profile.xy, spacing, rng)
    return p + rng.normal(0.0, noise, p.shape)


def tunnel_points(profile: DeformedProfile, length: float, spacing: float, noise: float,
                  rng: np.random.Generator, floor: bool = False,
                  along: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A straight tunnel along +y (x across, z up; z = 0 on the floor): rings every ``spacing``
    over ``length`` m (or at the chainages ``along``). Returns xyz (n, 3) and a lining mask
    (False on the floor)."""
    ys = np.arange(0.0, length, spacing) if along is None else np.asarray(along, float)
    parts, lining = [], []
    half_floor = np.abs(profile.xy[profile.xy[:, 1] <= profile.xy[:, 1].min() + 1e-3, 0]).max()
    for yv in ys:
        ring = ring_points(profile, spacing, noise, rng)
        parts.append(np.stack([ring[:, 0], np.full(len(ring), yv), ring[:, 1]], 1))
        lining.append(np.ones(len(ring), bool))
        if floor:
            fx = np.arange(-half_floor + rng.uniform(0, spacing), half_floor, spacing)
            fp = np.stack([fx, np.full(len(fx), yv), rng.normal(0.0, noise, len(fx))], 1)
            parts.append(fp)
            lining.append(np.zeros(len(fp), bool))
    xyz = np.concatenate(parts)
    xyz[:, 1] += rng.normal(0.0, noise, len(xyz))
    return xyz, np.concatenate(lining)
