"""The label-free guard of a denoise run: did the method remove the tunnel's own surface?

A scanner sees the tunnel's surface as the outer envelope of each cross-section; clutter hangs
inside it. Per station (a 5 m slab of chainage), the check finds the envelope voxels (within
``depth`` of the envelope, :func:`tunnelclean.model.patches.section_envelope`, of each 1 m slab
in it, so that the envelope follows a rough rock surface's bumps instead of their outermost
tips; closed over 45 degrees, so that pipes or racks lying on the wall and hiding it, inward dips
of the envelope narrower than that, are not taken for the surface) above the floor band (the
lowest ``max(floor_band, 20 % of the section scale)``: pavement and track bed, raised beds
included, which a lining / other scheme removes by design) and measures

- ``removed``: the share of them the method labelled noise or ancillary (the clean output drops
  them). A model used on a tunnel it cannot handle removes the lining itself: ringo through the
  metro-only model loses most of its surface.
- ``coverage``: the share of the angle sectors holding envelope voxels that still hold a kept
  one, and ``lost_arc_deg``, the longest run of measured sectors with nothing kept (a crown or a
  wall deleted whole shows here even when the rest is fine; cables, bolt pockets and brackets on
  the lining are removed rightly but are a few degrees wide).

and over the run, the predicted class shares against those of the model's training data, and
whether the floor is at the bottom: every tunnel's flattest stretch of section is its floor
(pavement, track bed, invert fill; gravity), so a section whose walls or roof are much flatter
than its bottom was framed with the wrong up axis (``--up``), which no label can show.
``status`` is ``"suspect"`` when the surface removed, the coverage lost or the class shares
cross the thresholds of :class:`QAThresholds`, with the stations concerned; else ``"ok"``.
"""
from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np

from tunnelclean.geometry.tiling import TileSpec, core_tile
from tunnelclean.model.patches import section_envelope

__all__ = ["QAThresholds", "SurfaceCheck", "training_shares", "surface_check", "check_file",
           "qa_from_files", "surface_band", "label_groups"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class QAThresholds:
    """When a run is suspect. Shares are of envelope voxels; lengths in metres."""

    station: float = 5.0            # chainage slab of one station
    slab: float = 1.0               # the envelope is found per slab of this length (m) within
                                    # a station: short slabs follow a rough rock surface
    depth: float = 0.05             # envelope band: within this of the outer surface
    bins: int = 72                  # angle sectors for the coverage (5 degrees)
    run_removed: float = 0.30       # suspect above this share of the surface removed overall
    station_removed: float = 0.50   # a station is flagged above this share
    lost_arc_deg: float = 45.0      # ... or when it lost a contiguous arc of surface this wide
    station_share: float = 0.20     # suspect when more than this share of stations is flagged
    min_envelope: int = 50          # stations with fewer envelope voxels are not judged, nor
    min_envelope_share: float = 0.3  # those with less than this share of the median station's
    floor_band: float = 0.3         # envelope this close above the lowest one is the floor
    floor_share: float = 0.2        # ... or this share of the section scale, if more (a
                                    # raised track bed is floor, not lining)
    close_deg: float = 45.0         # envelope dips narrower than this angle are bridged: what
                                    # hides the wall (pipes on it) is not the surface
    lining_share_ratio: float = 0.25  # suspect if the lining share < this x the training share
    flat_ratio: float = 0.3         # suspect if a wall or the roof is flatter than this x the
                                    # bottom (median over slabs): the up axis is wrong
    flat_min_points: int = 500      # slabs with fewer voxels do not judge the flatness


def training_shares(record: dict | None, scheme) -> dict | None:
    """Class shares of a model's training data: recorded, or from its inverse-square-root
    class weights (``w ~ 1 / sqrt(freq)``); None for methods without a training record."""
    if not record:
        return None
    if record.get("train_class_shares"):
        return dict(record["train_class_shares"])
    w = record.get("class_weights")
    if not w or len(w) != scheme.num_classes:
        return None
    f = 1.0 / np.square(np.asarray(w, dtype=np.float64))
    f /= f.sum()
    return {c: float(v) for c, v in zip(scheme.classes, f)}


class SurfaceCheck:
    """Accumulates per-station surface statistics tile by tile; :meth:`result` judges the run."""

    def __init__(self, scheme, tiles: list[TileSpec], train_shares: dict | None = None,
                 thresholds: QAThresholds | None = None):
        self.scheme, self.tiles = scheme, list(tiles)
        self.th = thresholds or QAThresholds()
        self.train_shares = train_shares
        self.keep = np.array([c in scheme.keep for c in scheme.classes])
        self.counts = np.zeros(scheme.num_classes, np.int64)
        self.stations: dict[int, np.ndarray] = {}   # index -> [env, removed]
        self.measured: dict[int, np.ndarray] = {}   # index -> sectors with envelope voxels
        self.kept: dict[int, np.ndarray] = {}       # index -> sectors with kept envelope voxels
        self.flatness: dict[str, list[float]] = {q: [] for q in QUADRANTS}

    def add(self, tile_index: int, local: np.ndarray, probs: np.ndarray) -> None:
        """One tile's voxels: tunnel-frame coordinates (s, x, z) and class probabilities. Only
        voxels in the tile's core count, so overlapping margins are not counted twice."""
        if len(local) == 0:
            return
        own = core_tile(local[:, 0], self.tiles) == tile_index
        local, cls = np.asarray(local[own], np.float64), np.asarray(probs[own]).argmax(axis=1)
        self.counts += np.bincount(cls, minlength=self.scheme.num_classes)
        st = np.floor(local[:, 0] / self.th.station).astype(np.int64)
        # the envelope per slab within each station (slabs never straddle two stations)
        length = min(self.th.slab, self.th.station)
        per = int(np.ceil(self.th.station / length)) + 2       # slabs a station can touch
        first = np.floor(st * self.th.station / length).astype(np.int64)
        slab = st * per + (np.floor(local[:, 0] / length).astype(np.int64) - first)
        env_all = np.zeros(len(local), bool)
        for part in label_groups(slab):
            if len(part) >= 10:
                depth, env_all[part], _ = surface_band(local[part], self.th)
                if len(part) >= self.th.flat_min_points:
                    near = np.abs(depth) <= self.th.depth
                    for q, v in quadrant_flatness(local[part, 1:], near).items():
                        self.flatness[q].append(v)
        for grp in label_groups(st):
            if len(grp) < 10:
                continue
            k = int(st[grp[0]])
            env = env_all[grp]
            kept = self.keep[cls[grp]]
            th = np.arctan2(local[grp, 2], local[grp, 1])
            sector = np.minimum(((th + np.pi) / (2 * np.pi) * self.th.bins).astype(np.int64),
                                self.th.bins - 1)
            acc = self.stations.setdefault(k, np.zeros(2, np.int64))
            acc += [int(env.sum()), int((env & ~kept).sum())]
            m = self.measured.setdefault(k, np.zeros(self.th.bins, bool))
            m[sector[env]] = True
            kk = self.kept.setdefault(k, np.zeros(self.th.bins, bool))
            kk[sector[env & kept]] = True

    def result(self) -> dict:
        th = self.th
        rows = []
        sizes = [int(v[0]) for v in self.stations.values()]
        floor = max(th.min_envelope, th.min_envelope_share * float(np.median(sizes))) if sizes else 0
        for k in sorted(self.stations):
            env, rem = (int(v) for v in self.stations[k])
            meas = int(self.measured[k].sum())
            cov = float((self.kept[k] & self.measured[k]).sum() / meas) if meas else 1.0
            lost = _longest_lost_run(self.measured[k], self.kept[k]) * 360.0 / th.bins
            judged = env >= floor
            share = rem / env if env else 0.0
            flagged = judged and (share > th.station_removed or lost > th.lost_arc_deg)
            rows.append({"station": k, "chainage": k * th.station, "envelope": env,
                         "removed": round(share, 4), "coverage": round(cov, 4),
                         "lost_arc_deg": lost, "judged": bool(judged), "flagged": bool(flagged)})
        judged = [r for r in rows if r["judged"]]
        env_total = sum(r["envelope"] for r in judged)
        removed_total = sum(int(self.stations[r["station"]][1]) for r in judged)
        flagged = [r for r in judged if r["flagged"]]
        run_removed = removed_total / env_total if env_total else 0.0
        total = max(int(self.counts.sum()), 1)
        shares = {c: float(n / total) for c, n in zip(self.scheme.classes, self.counts)}
        reasons = []
        if run_removed > th.run_removed:
            reasons.append(f"{100 * run_removed:.1f} % of the tunnel's surface was removed "
                           f"(limit {100 * th.run_removed:.0f} %)")
        if judged and len(flagged) > th.station_share * len(judged):
            reasons.append(f"{len(flagged)} of {len(judged)} stations lost more than "
                           f"{100 * th.station_removed:.0f} % of their surface or an arc of it "
                           f"wider than {th.lost_arc_deg:g} degrees")
        if self.train_shares and "lining" in shares and self.train_shares.get("lining"):
            if shares["lining"] < th.lining_share_ratio * self.train_shares["lining"]:
                reasons.append(f"lining is {100 * shares['lining']:.1f} % of the voxels, against "
                               f"{100 * self.train_shares['lining']:.1f} % in the model's "
                               "training data")
        if not judged:
            reasons.append("no station had enough surface to judge")
        flat = {q: float(np.median(v)) if v else None for q, v in self.flatness.items()}
        others = {q: v for q, v in flat.items() if q != "bottom" and v is not None}
        if flat["bottom"] and others:
            side = min(others, key=others.get)
            if others[side] < th.flat_ratio * flat["bottom"]:
                reasons.append(f"the sections' {side} is flatter than their bottom "
                               f"({others[side]:.2g} against {flat['bottom']:.2g}): a tunnel's "
                               "floor is its flattest part, so the cloud's up axis is probably "
                               "not the one used; give it with --up")
        cov = [r["coverage"] for r in judged]
        arcs = [r["lost_arc_deg"] for r in judged]
        return {
            "status": "suspect" if reasons else "ok",
            "reasons": reasons,
            "surface_removed": round(run_removed, 4),
            "median_coverage": round(float(np.median(cov)), 4) if cov else None,
            "max_lost_arc_deg": float(max(arcs)) if arcs else None,
            "stations_judged": len(judged),
            "stations_flagged": len(flagged),
            "suspect_stations": [r["chainage"] for r in flagged],
            "class_shares": {c: round(v, 4) for c, v in shares.items()},
            "flatness": {q: (None if v is None else float(f"{v:.3g}")) for q, v in flat.items()},
            "training_class_shares": ({c: round(v, 4) for c, v in self.train_shares.items()}
                                      if self.train_shares else None),
            "thresholds": asdict(th),
            "stations": rows,
        }


def surface_band(local: np.ndarray, th: QAThresholds):
    """For a slab's points (s, x, z): depth inside the envelope (m), the mask of the surface
    the guard judges (within ``th.depth`` of the envelope and above the floor band: pavement,
    track bed and invert fill are not the lining, and a scheme without a pavement class removes
    them by design), and the mask of points above the floor band."""
    depth, scale = section_envelope(local[:, 1:], close_deg=th.close_deg)
    env = np.abs(depth) <= th.depth
    z = local[:, 2]
    above = np.ones(len(z), bool)
    if env.any():
        above = z > np.percentile(z[env], 2) + max(th.floor_band, th.floor_share * scale)
    return depth, env & above, above


#: Quadrants of a section about its axis, by the angle at their middle (degrees; x across, z up).
QUADRANTS = {"bottom": -90.0, "right": 0.0, "top": 90.0, "left": 180.0}


def quadrant_flatness(xz: np.ndarray, envelope: np.ndarray, half_deg: float = 30.0) -> dict:
    """How far from a straight line the envelope points of each quadrant's middle 60 degrees lie:
    the smaller over the larger eigenvalue of their scatter (0 for a flat floor or wall, about
    0.01-0.02 for a 60-degree arc of a circle); quadrants with under 30 points are left out."""
    th = np.degrees(np.arctan2(xz[:, 1], xz[:, 0]))
    out = {}
    for q, c in QUADRANTS.items():
        sel = envelope & (np.abs((th - c + 180.0) % 360.0 - 180.0) < half_deg)
        if sel.sum() < 30:
            continue
        p = xz[sel] - xz[sel].mean(axis=0)
        ev = np.linalg.eigvalsh(p.T @ p / len(p))
        out[q] = float(ev[0] / max(ev[1], 1e-12))
    return out


def label_groups(labels: np.ndarray) -> list[np.ndarray]:
    """Indices of the points of each label value, in label order (stable within a group)."""
    order = np.argsort(labels, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(labels[order])) + 1)


def _longest_lost_run(measured: np.ndarray, kept: np.ndarray) -> int:
    """Longest circular run of measured sectors holding nothing kept (unmeasured sectors, holes
    in the data, neither break nor extend a run)."""
    lost = ~kept[measured]
    if not lost.any():
        return 0
    if lost.all():
        return int(len(lost))
    k = int(np.argmin(lost))              # start just after a kept sector: no run wraps
    seq = np.r_[lost[k:], lost[:k]].astype(np.int8)
    edges = np.diff(np.r_[0, seq, 0])
    return int((np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).max())


def surface_check(method, tiles: list[TileSpec]) -> SurfaceCheck:
    """The check for a run of ``method`` (its scheme, and its training data's class shares)."""
    return SurfaceCheck(method.scheme, tiles, training_shares(method.record, method.scheme))


def check_file(check: SurfaceCheck, tile_index: int, voxel_record: dict, prob_record: dict) -> None:
    """Feed one tile's voxel file and probability file (the streamed and flow routes)."""
    loc = np.load(voxel_record["path"])["loc"]
    check.add(tile_index, loc, np.load(prob_record["path"]))


def qa_from_files(method, plan: list[dict], tiles: list[dict], voxels: list[dict],
                  probs: list[dict]) -> dict:
    """The guard's result from a run's tile, voxel and probability records."""
    check = surface_check(method, [TileSpec(**d) for d in plan])
    for t, v, p in zip(tiles, voxels, probs):
        check_file(check, t["index"], v, p)
    return check.result()
