"""The tunnel axis and the chainage / cross-section frame of every point.

A tunnel is a generalised cylinder: every surface normal is perpendicular to its axis, so the
axis direction is the eigenvector of the normals' scatter matrix with the smallest eigenvalue;
this works in any orientation and for tunnels shorter than they are wide, where principal
component analysis of the points fails. The centreline runs through robust centres of slices
along that direction: straight (a line fitted through them) or curved (smoothed and re-sliced).

Local coordinates: ``s`` chainage along the centreline (m), ``x`` across (left positive), ``z``
up within the cross-section plane.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from tunnelclean.errors import NotATunnelError

__all__ = ["Centreline", "fit_axis", "surface_normals", "across_axis_vectors", "slice_centres",
           "up_vector", "near_bulk", "AXIS_SAMPLE", "axis_sample_step", "fit_centreline",
           "sample_range"]

log = logging.getLogger(__name__)

_UP = np.array([0.0, 0.0, 1.0])


def up_vector(spec=None) -> np.ndarray:
    """The cloud's up direction as a unit vector (:func:`tunnelclean.geometry.up.up_axis_vector`:
    None or "z" for +z, "x", "y", "-x", "-y", "-z", or three numbers)."""
    from tunnelclean.geometry.up import up_axis_vector

    return np.asarray(up_axis_vector(spec), dtype=np.float64)


#: At most this share of a cloud's points (and at least one) is taken for stray points
#: (:func:`near_bulk`); a larger group far off is data, such as a second scanned stretch.
STRAY_SHARE = 0.002


def near_bulk(xyz: np.ndarray, share: float = STRAY_SHARE) -> np.ndarray:
    """Mask of the points near the cloud's bulk: False only for a few stray points (at most
    ``share`` of them) beyond an empty shell about the coordinate-wise median that is wider
    than the bulk itself (the 90th percentile of the distances, at least 1 m). A stray point
    hundreds of metres (or 10,000 km) away must not steer the axis, stretch the tile plan or
    reach the network; a sparse but continuous tail (one scanner station at a tunnel's end)
    has no such gap and is kept whole."""
    xyz = np.asarray(xyz, dtype=np.float64)
    n = len(xyz)
    keep = np.ones(n, dtype=bool)
    if n < 3:
        return keep
    d = np.linalg.norm(xyz - np.median(xyz, axis=0), axis=1)
    ds = np.sort(d)
    width = max(1.0, float(ds[int(0.9 * (n - 1))]))
    half = n // 2
    limit = max(1, int(share * n))
    for i in np.flatnonzero(np.diff(ds[half:]) > width) + half:
        if n - 1 - i <= limit:          # the points beyond this gap are few: strays
            return d <= ds[i]
    return keep


def _rotation_to_z(up: np.ndarray) -> np.ndarray:
    """A rotation R (det +1) with R @ up = +z."""
    up = up / np.linalg.norm(up)
    c = float(up @ _UP)
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:                       # upside down: half a turn about x
        return np.diag([1.0, -1.0, -1.0])
    v = np.cross(up, _UP)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def surface_normals(xyz: np.ndarray, k: int = 16) -> np.ndarray:
    """Unit normals by PCA of the ``k`` nearest neighbours (sign arbitrary)."""
    return _neighbourhood_pca(xyz, k)[1][:, :, 0]


def _neighbourhood_pca(xyz: np.ndarray, k: int = 16):
    from scipy.spatial import cKDTree

    xyz = np.asarray(xyz, dtype=np.float64)
    k = min(k, len(xyz))
    _, idx = cKDTree(xyz).query(xyz, k=k)
    nb = xyz[idx] - xyz[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    return np.linalg.eigh(cov)


def across_axis_vectors(xyz: np.ndarray, k: int = 16) -> np.ndarray:
    """Per point, a unit vector perpendicular to a tunnel's axis.

    On an area-sampled surface that is the normal; where the neighbourhood is a line (profile
    scanners record one cross-section line at a time) it is the line's direction, which runs
    along the profile and so across the axis too.
    """
    vals, vecs = _neighbourhood_pca(xyz, k)
    linear = vals[:, 1] < 0.05 * np.maximum(vals[:, 2], 1e-30)
    return np.where(linear[:, None], vecs[:, :, 2], vecs[:, :, 0])


def _frame_vectors(t: np.ndarray, ref_up: np.ndarray = _UP):
    """Left (horizontal) and up vectors perpendicular to tangents ``t`` (n, 3); ``ref_up`` is the
    cloud's up direction."""
    left = np.cross(ref_up, t)
    norm = np.linalg.norm(left, axis=-1, keepdims=True)
    if np.any(norm < 1e-6):
        raise NotATunnelError("the tunnel axis is vertical; a shaft is not supported")
    left /= norm
    up = np.cross(t, left)
    return left, up


@dataclass
class Centreline:
    """A centreline polyline with chainage, tangents and cross-section frames at its stations."""

    s: np.ndarray        # (m,) chainage of stations, increasing, metres
    centre: np.ndarray   # (m, 3) world positions
    tangent: np.ndarray  # (m, 3)
    left: np.ndarray     # (m, 3)
    up: np.ndarray       # (m, 3)
    curved: bool = False
    #: the cloud's up direction (world), which the frames' left vectors are horizontal to
    ref_up: np.ndarray = field(default_factory=lambda: _UP.copy())

    @classmethod
    def from_points(cls, centre: np.ndarray, curved: bool, ref_up=None) -> "Centreline":
        ref_up = _UP.copy() if ref_up is None else np.asarray(ref_up, dtype=np.float64)
        centre = np.asarray(centre, dtype=np.float64)
        seg = np.linalg.norm(np.diff(centre, axis=0), axis=1)
        s = np.r_[0.0, np.cumsum(seg)]
        t = np.gradient(centre, s, axis=0)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        left, up = _frame_vectors(t, ref_up)
        return cls(s=s, centre=centre, tangent=t, left=left, up=up, curved=curved, ref_up=ref_up)

    @classmethod
    def straight(cls, origin: np.ndarray, direction: np.ndarray, length: float,
                 ref_up=None) -> "Centreline":
        ref_up = _UP.copy() if ref_up is None else np.asarray(ref_up, dtype=np.float64)
        d = np.asarray(direction, float) / np.linalg.norm(direction)
        n = max(2, int(np.ceil(length / 1.0)) + 1)
        s = np.linspace(0.0, length, n)
        centre = np.asarray(origin, float)[None] + s[:, None] * d[None]
        t = np.repeat(d[None], n, axis=0)
        left, up = _frame_vectors(t, ref_up)
        return cls(s=s, centre=centre, tangent=t, left=left, up=up, curved=False, ref_up=ref_up)

    def rotated(self, m: np.ndarray) -> "Centreline":
        """The centreline of the cloud rotated by ``m`` (3 x 3, det +1): frames rotate with it."""
        return Centreline(s=self.s.copy(), centre=self.centre @ m.T, tangent=self.tangent @ m.T,
                          left=self.left @ m.T, up=self.up @ m.T, curved=self.curved,
                          ref_up=m @ self.ref_up)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def to_local(self, xyz: np.ndarray, chunk: int = 2_000_000) -> np.ndarray:
        """(s, x, z) of world points: chainage of the nearest station plus the offset along it."""
        xyz = np.asarray(xyz)
        out = np.empty((len(xyz), 3), dtype=np.float64)
        if not self.curved:
            o, t, l, u = self.centre[0], self.tangent[0], self.left[0], self.up[0]
            for a in range(0, len(xyz), chunk):
                rel = xyz[a:a + chunk].astype(np.float64) - o
                out[a:a + chunk] = np.stack([rel @ t + self.s[0], rel @ l, rel @ u], axis=1)
            return out
        from scipy.spatial import cKDTree

        dense = self.resampled(0.25)
        tree = cKDTree(dense.centre)
        for a in range(0, len(xyz), chunk):
            p = xyz[a:a + chunk].astype(np.float64)
            _, i = tree.query(p)
            rel = p - dense.centre[i]
            out[a:a + chunk, 0] = dense.s[i] + np.einsum("ij,ij->i", rel, dense.tangent[i])
            out[a:a + chunk, 1] = np.einsum("ij,ij->i", rel, dense.left[i])
            out[a:a + chunk, 2] = np.einsum("ij,ij->i", rel, dense.up[i])
        return out

    def to_world(self, local: np.ndarray) -> np.ndarray:
        """World coordinates of (s, x, z) points (frames interpolated linearly between stations)."""
        local = np.asarray(local, dtype=np.float64)
        s = local[:, 0]
        parts = [np.stack([np.interp(s, self.s, arr[:, k]) for k in range(3)], 1)
                 for arr in (self.centre, self.tangent, self.left, self.up)]
        c, t, left, up = parts
        # beyond the ends, continue straight along the end tangent
        c = c + t * (s - np.clip(s, self.s[0], self.s[-1]))[:, None]
        return c + left * local[:, 1:2] + up * local[:, 2:3]

    def frame_at(self, s: np.ndarray):
        """Centre, tangent, left and up vectors at chainages ``s``."""
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        out = []
        for arr in (self.centre, self.tangent, self.left, self.up):
            out.append(np.stack([np.interp(s, self.s, arr[:, k]) for k in range(3)], 1))
        c, t, left, up = out
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        left, up = _frame_vectors(t, self.ref_up)
        return c, t, left, up

    def resampled(self, step: float) -> "Centreline":
        n = max(2, int(np.ceil(self.length / step)) + 1)
        s = np.linspace(self.s[0], self.s[-1], n)
        c, t, left, up = self.frame_at(s)
        return Centreline(s=s, centre=c, tangent=t, left=left, up=up, curved=self.curved,
                          ref_up=self.ref_up)

    def to_dict(self) -> dict:
        d = {"s": self.s.tolist(), "centre": self.centre.tolist(), "curved": self.curved}
        if not np.allclose(self.ref_up, _UP):
            d["up"] = self.ref_up.tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Centreline":
        c = cls.from_points(np.asarray(d["centre"]), bool(d["curved"]), d.get("up"))
        c.s = np.asarray(d["s"], dtype=np.float64)
        return c


#: The largest cross-section (smaller of width and height, m) taken for a tunnel: a cloud in
#: millimetres or centimetres reads 100-1000 times larger than its metres and would otherwise
#: be cut into thousands of tiles and judged a failure of the model.
MAX_SECTION_M = 80.0


def _robust_centre(x: np.ndarray, z: np.ndarray, q: float = 0.5):
    lo_x, hi_x = np.percentile(x, [q, 100 - q])
    lo_z, hi_z = np.percentile(z, [q, 100 - q])
    return 0.5 * (lo_x + hi_x), 0.5 * (lo_z + hi_z), hi_x - lo_x, hi_z - lo_z


def slice_centres(local: np.ndarray, step: float, min_points: int = 200):
    """Robust cross-section centres (bounding-box middle of the 0.5-99.5 % range) per slice."""
    s = local[:, 0]
    edges = np.arange(s.min(), s.max() + step, step)
    which = np.clip(np.digitize(s, edges) - 1, 0, len(edges) - 2)
    order = np.argsort(which, kind="stable")
    bounds = np.searchsorted(which[order], np.arange(len(edges)))
    rows = []
    for b in range(len(edges) - 1):
        idx = order[bounds[b]:bounds[b + 1]]
        if len(idx) < min_points:
            continue
        cx, cz, w, h = _robust_centre(local[idx, 1], local[idx, 2])
        rows.append((np.median(s[idx]), cx, cz, w, h))
    return np.asarray(rows).reshape(-1, 5)


def fit_axis(xyz: np.ndarray, curved: bool | str = "auto", slice_step: float = 2.0,
             sample: int = 60_000, seed: int = 0, min_points: int = 1000,
             up=None) -> Centreline:
    """The tunnel centreline of a cloud (world coordinates, metres).

    ``curved``: False fits a straight line through the slice centres, True a smoothed polyline,
    "auto" chooses curved when the slice centres bend with a sagitta above 0.1 m over the
    tunnel (:func:`_looks_curved`). ``up``: the cloud's up direction (:func:`up_vector`; +z by
    default): the cross-section frame's z is the up within the section, its x horizontal.
    Raises :class:`NotATunnelError` for clouds that are not tunnel-shaped.
    """
    u = up_vector(up)
    if not np.allclose(u, _UP):
        # fit in a frame where the cloud's up is +z, then rotate the centreline back
        r = _rotation_to_z(u)
        return fit_axis(np.asarray(xyz, dtype=np.float64) @ r.T, curved, slice_step, sample,
                        seed, min_points).rotated(r.T)
    xyz = np.asarray(xyz)
    n = len(xyz)
    if n < min_points:
        raise NotATunnelError(f"only {n} points: too few to find a tunnel axis (need {min_points})")
    rng = np.random.default_rng(seed)
    sub = xyz[rng.choice(n, size=min(sample, n), replace=False)].astype(np.float64)
    sub = sub[near_bulk(sub)]         # stray points far away are noise, not tunnel
    mean = sub.mean(axis=0)
    sub_c = sub - mean
    normals = across_axis_vectors(sub_c)
    evals, axis = _axis_of(normals, sub_c)
    # a tunnel's normals span a plane: one eigenvalue near 0, two large
    if not _tunnel_like(evals):
        raise NotATunnelError(
            f"the surface normals do not look like a tunnel's (eigenvalues {np.round(evals, 3).tolist()}): "
            "the cloud is a plane, a ball or scattered points, not a tunnel")
    if abs(axis[2]) > 0.5:
        raise NotATunnelError("the axis found is steeper than 30 degrees; not a tunnel (or the "
                              "cloud's up is not +z: give it with --up)")
    # orient the chainage along the larger horizontal extent, towards +x (then +y)
    if axis[0] < -1e-9 or (abs(axis[0]) <= 1e-9 and axis[1] < 0):
        axis = -axis
    line = Centreline.straight(mean, axis, 1.0)
    local = line.to_local(sub)
    s0, s1 = np.percentile(local[:, 0], [0.05, 99.95])
    length = s1 - s0
    cx, cz, w, h = _robust_centre(local[:, 1], local[:, 2])
    if length < 0.3 * min(w, h) or min(w, h) < 1.0:
        raise NotATunnelError(
            f"extent along the axis {length:.2f} m, cross-section {w:.2f} x {h:.2f} m: "
            "not a tunnel (too short or too thin)")
    if min(w, h) > MAX_SECTION_M:
        raise NotATunnelError(
            f"cross-section {w:,.0f} x {h:,.0f} (in the cloud's units), larger than any tunnel "
            f"(limit {MAX_SECTION_M:.0f} m; the widest are about 20 m): the coordinates look like "
            "millimetres or centimetres; tunnelclean reads metres: export the cloud in metres")
    step = max(slice_step, length / 200.0)
    rows = slice_centres(local, step, min_points=max(20, int(len(sub) * step / length / 4)))
    if len(rows) < 2:
        rows = np.array([[s0, cx, cz, w, h], [s1, cx, cz, w, h]])
    # straight line through slice centres, least squares in s
    A = np.stack([np.ones(len(rows)), rows[:, 0]], 1)
    coef_x = np.linalg.lstsq(A, rows[:, 1], rcond=None)[0]
    coef_z = np.linalg.lstsq(A, rows[:, 2], rcond=None)[0]
    use_curve = bool(curved) if curved != "auto" else _looks_curved(rows)
    def world(srow, xrow, zrow):
        return line.to_world(np.stack([srow, xrow, zrow], 1))

    if not use_curve:
        p0 = world(np.array([s0]), A[:1] @ coef_x * 0 + coef_x[0] + coef_x[1] * s0,
                   np.array([coef_z[0] + coef_z[1] * s0]))[0]
        p1 = world(np.array([s1]), np.array([coef_x[0] + coef_x[1] * s1]),
                   np.array([coef_z[0] + coef_z[1] * s1]))[0]
        return Centreline.straight(p0, p1 - p0, float(np.linalg.norm(p1 - p0)))
    # curved: smooth the slice centres, then re-slice along the curved centreline once
    centre = _smooth_polyline(world(rows[:, 0], rows[:, 1], rows[:, 2]), rows[:, 0])
    cl = Centreline.from_points(_extend(centre, s0 - rows[0, 0], s1 - rows[-1, 0]), curved=True)
    local2 = cl.to_local(sub)
    rows2 = slice_centres(local2, step, min_points=max(20, int(len(sub) * step / length / 4)))
    if len(rows2) >= 3:
        centre = _smooth_polyline(cl.to_world(rows2[:, :3]), rows2[:, 0])
        lo, hi = np.percentile(local2[:, 0], [0.05, 99.95])
        cl = Centreline.from_points(_extend(centre, lo - rows2[0, 0], hi - rows2[-1, 0]), curved=True)
    return cl


def _tunnel_like(evals: np.ndarray) -> bool:
    """Whether across-axis vectors' eigenvalues are a tunnel's: one near 0, two large (the test
    :func:`fit_axis` refuses a cloud by)."""
    return not (evals[0] > 0.15 or evals[1] < 0.1)


def _axis_of(across: np.ndarray, points: np.ndarray | None = None, iterations: int = 5):
    """Eigenvalues of the across-axis vectors' scatter and the axis (its smallest eigenvector).

    Robust to vectors that run along the tunnel (pipes, rails and wires, or the flat in-slice
    neighbourhoods of a profile scan, whose PCA normal is the axis itself): a cloud clearly
    longer than wide starts from its longest extent, any other from whichever eigenvector of the
    scatter within 30 degrees of horizontal has most vectors perpendicular to it; then vectors
    within 60 degrees of the estimate are dropped and the scatter recomputed. If that start
    does not end at a tunnel's scatter (a short wide tunnel: its longest extent runs across it,
    and from there only the floor and roof are kept), the other near-horizontal eigenvectors
    are tried, best score first. The eigenvalues returned are of the kept vectors; if too few
    are kept, or they are not perpendicular to the axis found (as a ball's are not), the
    unweighted result of the first start stands and fails the tunnel check.
    """
    evals, evecs = np.linalg.eigh(across.T @ across / len(across))
    # tunnels run within 30 degrees of horizontal (fit_axis refuses steeper axes)
    score = [np.mean(np.abs(across @ evecs[:, k]) < 0.25) if abs(evecs[2, k]) < 0.5
             else -1.0 for k in range(3)]
    starts = [evecs[:, k] for k in sorted(range(3), key=lambda k: -score[k]) if score[k] >= 0]
    if points is not None and len(points) > 3:
        pc = points - points.mean(axis=0)
        pv, pvec = np.linalg.eigh(pc.T @ pc)
        if pv[2] > 4.0 * pv[1] and abs(pvec[2, 2]) < 0.5:   # length > twice the width
            starts.insert(0, pvec[:, 2])
    if not starts:
        starts = [evecs[:, int(np.argmax(score))]]
    first = None
    for k, start in enumerate(starts):
        res = _refine(across, start, evals, evecs[:, 0], iterations)
        if first is None:
            first = res
        if _tunnel_like(res[0]) and (k == 0 or res[2] >= 0.5):
            return res[0], res[1]
    return first[0], first[1]


def _refine(across: np.ndarray, start: np.ndarray, evals0: np.ndarray, axis0: np.ndarray,
            iterations: int):
    """Eigenvalues, axis and kept fraction of :func:`_axis_of`'s iteration from ``start``."""
    axis, evals, kept_share = start, evals0, 1.0
    for _ in range(iterations):
        keep = np.abs(across @ axis) < 0.5
        kept_share = float(keep.mean())
        if kept_share < 0.3:
            break
        kept = across[keep]
        ev, vec = np.linalg.eigh(kept.T @ kept / len(kept))
        moved = abs(abs(float(vec[:, 0] @ axis)) - 1.0)
        evals, axis = ev, vec[:, 0]
        if moved < 1e-8:
            break
    if evals[0] > 0.04:
        # the kept vectors of a tunnel are perpendicular to its axis; within the 60 degree band
        # a ball's average cos^2 is ~0.08: not a tunnel, judged on the unweighted scatter
        return evals0, axis0, kept_share
    return evals, axis, kept_share


def _looks_curved(rows: np.ndarray, sagitta: float = 0.1) -> bool:
    """Whether slice centres bend: a quadratic in s with sagitta above ``sagitta`` (m) over the
    tunnel that explains at least half of what a straight line leaves."""
    if len(rows) < 5:
        return False
    s = rows[:, 0] - rows[:, 0].mean()
    half = 0.5 * (s.max() - s.min())
    lin, quad = np.vander(s, 2), np.vander(s, 3)
    for k in (1, 2):
        y = rows[:, k]
        r1 = y - lin @ np.linalg.lstsq(lin, y, rcond=None)[0]
        c2 = np.linalg.lstsq(quad, y, rcond=None)[0]
        r2 = y - quad @ c2
        if abs(c2[0]) * half * half > sagitta and (r2 @ r2) < 0.5 * (r1 @ r1):
            return True
    return False


def _smooth_polyline(points: np.ndarray, s: np.ndarray, window: int = 5) -> np.ndarray:
    """Moving quadratic fit over ``window`` neighbouring slice centres (keeps curvature, drops jitter)."""
    m = len(points)
    if m < 3:
        return points
    out = np.empty_like(points)
    h = window // 2
    for i in range(m):
        a, b = max(0, i - h), min(m, i + h + 1)
        ss = s[a:b] - s[i]
        deg = 2 if b - a >= 4 else 1
        V = np.vander(ss, deg + 1)
        coef = np.linalg.lstsq(V, points[a:b], rcond=None)[0]
        out[i] = coef[-1]
    return out


def _extend(centre: np.ndarray, before: float, after: float) -> np.ndarray:
    """Extend a polyline straight along its end tangents by ``-before`` and ``after`` metres."""
    t0 = centre[1] - centre[0]
    t0 /= np.linalg.norm(t0)
    t1 = centre[-1] - centre[-2]
    t1 /= np.linalg.norm(t1)
    pts = [centre]
    if before < -1e-6:
        pts.insert(0, (centre[0] + t0 * before)[None])
    if after > 1e-6:
        pts.append((centre[-1] + t1 * after)[None])
    return np.concatenate(pts)


# --- the axis of a whole cloud, as every route fits it ----------------------------------------

#: Points of the axis sample (every k-th point of the cloud, by input index).
AXIS_SAMPLE = 200_000


#: Steeper than this (degrees) an axis is unusual for a road or rail tunnel (a few degrees at
#: most): the cloud's up is more likely another axis than z.
STEEP_AXIS_DEG = 10.0


def steep_axis_note(cl: Centreline) -> str | None:
    """A warning when the centreline climbs more than :data:`STEEP_AXIS_DEG` against its up (a
    y-up cloud read as z-up tilts its axis by the scan's own slope, and every angle of the
    sections turns with it), else None."""
    t = np.asarray(cl.tangent, dtype=np.float64)
    grade = float(np.degrees(np.arcsin(np.clip(np.abs(t @ np.asarray(cl.ref_up)), 0, 1)).max()))
    if grade <= STEEP_AXIS_DEG:
        return None
    return (f"the axis climbs {grade:.0f} degrees against the cloud's up, steeper than road or "
            "rail tunnels; if the cloud's up is not z, give it with --up (the sections' angles, "
            "crown and springlines follow the up)")


def axis_sample_step(n: int) -> int:
    """Every k-th point (by input index) feeds the axis fit: the same sample in memory or streamed."""
    return max(1, int(np.ceil(n / AXIS_SAMPLE)))


def fit_centreline(sample_xyz: np.ndarray, curved: str = "auto", up: str = "z") -> Centreline:
    """The centreline of an axis sample: ``curved`` auto / yes / no, ``up`` the cloud's up axis."""
    mode = {"auto": "auto", "yes": True, "no": False}[curved]
    return fit_axis(sample_xyz, curved=mode, up=up)


def sample_range(cl: Centreline, sample_xyz: np.ndarray) -> tuple[float, float]:
    """Chainage range of the axis sample's points near the tunnel (:func:`near_bulk`): the tile
    plan's ends (points beyond them, a stray point kilometres away included, belong to the end
    tiles, whose cores are open-ended), known before the full cloud is read; no tile is planned
    through the empty space between the tunnel and a far stray point."""
    s = cl.to_local(np.asarray(sample_xyz)[near_bulk(sample_xyz)])[:, 0]
    return float(s.min()), float(s.max())
