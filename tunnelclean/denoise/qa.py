"""The label-free guard of a denoise run: did it remove the tunnel's surface or keep the clutter?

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

and, wherever it happens however long the run, ``removed_stretches``: contiguous 1 m slabs
(2 m or more) that each lost most of their surface or a wide arc of it (the whole ring taken for
clutter over metres; a station fraction misses one such stretch among 47 stations, and a stretch
across two stations' boundary flags neither), and a station that lost much more of its surface
than the run's typical one (``station_alone``: a profile scanner's sparse lines, one per metre,
each losing half its ring over a few metres, stay under the stretch's 80 % and the station's
50 %). Over the run:

- ``surface_removed_in_patches``: the share of the surface removed in pieces at least 0.75 m
  across both along the chainage and round the section, on a grid of 0.25 m by 2.5 degree cells
  (a cell is lost when none of its surface was kept; cells without surface, such as the gaps
  between a profile scanner's lines, neither break nor make a piece). Fittings, cables and bolt
  pockets removed rightly are narrow; a model that fails on a tunnel unlike its training data
  removes patches of metres, and the recesses of rough rock with them, which the envelope band
  does not see (a metro-only model on a rough horseshoe: half the lining gone, under 30 % of the
  band).
- ``clutter_kept``: of the voxels far inside the section above the floor band (more than
  ``inside_depth`` and ``inside_scale`` of the radius inside the open envelope of each 1 m slab,
  deeper than rough rock's recesses: pipes, walkways, racks, noise), the share the method kept: a
  method that removes nothing keeps all of it. Judged where such clutter is at least 1 % of the
  voxels: on a clean tunnel, keeping everything is right.
- the predicted class shares against those of the model's training data, and whether the floor
  is at the bottom: every tunnel's flattest stretch of section is its floor (pavement, track
  bed, invert fill; gravity), so a section whose walls or roof are much flatter than its bottom
  was framed with the wrong up axis (``--up``), which no label can show.

``status`` is ``"suspect"`` when any of these crosses the thresholds of :class:`QAThresholds`,
with the stations and stretches concerned and a reason each; else ``"ok"``.
"""
from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage

from tunnelclean.geometry.tiling import TileSpec, core_tile
from tunnelclean.model.patches import section_envelope

__all__ = ["QAThresholds", "SurfaceCheck", "training_shares", "surface_check", "check_file",
           "qa_from_files", "qa_of_labels", "surface_band", "label_groups"]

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
    station_alone: float = 0.40     # suspect when one station lost more than this share of its
    station_alone_median: float = 0.20  # surface while the median station lost less than this:
                                    # a local failure (sparse profiles, one per metre, half of
                                    # each lost over 5 m); test runs' stations lost up to 0.23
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
    stretch_removed: float = 0.8    # a slab that lost more than this share of its surface ...
    stretch_arc_deg: float = 90.0   # ... or a contiguous arc of it this wide (1 m slabs) ...
    stretch_length: float = 2.0     # ... over this much contiguous chainage (m): suspect wherever
                                    # it is, however long the run (the whole ring over metres)
    min_slab_envelope: int = 20     # slabs with fewer envelope voxels (or under
                                    # min_envelope_share of the median slab's) are not judged
    patch_cell: float = 0.25        # the surface grid: cells this long (m) along the chainage ...
    patch_bins: int = 144           # ... by this many angle sectors (2.5 degrees)
    patch_size: float = 0.75        # surface removed in pieces at least this across (m, both ways)
    patch_min_measured: float = 0.3  # ... of which at least this share of cells hold surface
    run_patch_removed: float = 0.15  # suspect above this share of the surface removed in such
                                    # pieces: fittings removed from the lining are narrower
    inside_depth: float = 0.35      # voxels this far inside the section's surface (m; rough
                                    # rock's recesses lie up to 0.3 m inside its slab's) ...
    inside_scale: float = 0.08      # ... and this share of the envelope's radius, are clutter
    inside_min_share: float = 0.01  # clutter is judged when at least this share of the voxels
                                    # above the floor band
    inside_kept: float = 0.5        # suspect when more than this share of the clutter was kept
    removed_share_ratio: float = 1 / 30  # suspect if the classes removed hold less than this x
                                    # their share in the model's training data (a model that
                                    # removes almost nothing; legitimate runs: >= 0.088 x)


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
        self.slabs: dict[int, np.ndarray] = {}      # slab id -> [env, removed]
        self.slab_span: dict[int, tuple] = {}       # slab id -> (from, to) chainage (m)
        self.slab_measured: dict[int, np.ndarray] = {}
        self.slab_kept: dict[int, np.ndarray] = {}
        self.cells: list[np.ndarray] = []           # surface grid: [key, env, kept] per add
        self.scales: list[float] = []               # section scale of each slab (m)
        self.clutter = np.zeros(3, np.int64)        # voxels above the floor, far inside, kept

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
        kept_all = self.keep[cls]
        th_all = np.arctan2(local[:, 2], local[:, 1])
        for part in label_groups(slab):
            if len(part) >= 10:
                depth, env_all[part], above, scale = _surface_band(local[part], self.th)
                self._slab(int(slab[part[0]]), local[part], env_all[part], kept_all[part],
                           th_all[part], above, scale)
                if len(part) >= self.th.flat_min_points:
                    near = np.abs(depth) <= self.th.depth
                    for q, v in quadrant_flatness(local[part, 1:], near).items():
                        self.flatness[q].append(v)
        self._cells(local[env_all, 0], th_all[env_all], kept_all[env_all])
        for grp in label_groups(st):
            if len(grp) < 10:
                continue
            k = int(st[grp[0]])
            env = env_all[grp]
            kept = self.keep[cls[grp]]
            sector = _sectors(th_all[grp], self.th.bins)
            acc = self.stations.setdefault(k, np.zeros(2, np.int64))
            acc += [int(env.sum()), int((env & ~kept).sum())]
            m = self.measured.setdefault(k, np.zeros(self.th.bins, bool))
            m[sector[env]] = True
            kk = self.kept.setdefault(k, np.zeros(self.th.bins, bool))
            kk[sector[env & kept]] = True

    def _slab(self, key: int, local, env, kept, theta, above, scale: float) -> None:
        """One slab's part of a tile: its surface counts and sectors (the removed stretches),
        and the voxels far inside its open envelope above the floor band (the clutter kept)."""
        th = self.th
        length = min(th.slab, th.station)
        g, st = np.floor(local[0, 0] / length), np.floor(local[0, 0] / th.station)
        self.slab_span[key] = (max(g * length, st * th.station),
                               min((g + 1) * length, (st + 1) * th.station))
        acc = self.slabs.setdefault(key, np.zeros(2, np.int64))
        acc += [int(env.sum()), int((env & ~kept).sum())]
        sector = _sectors(theta, th.bins)
        self.slab_measured.setdefault(key, np.zeros(th.bins, bool))[sector[env]] = True
        self.slab_kept.setdefault(key, np.zeros(th.bins, bool))[sector[env & kept]] = True
        self.scales.append(scale)
        # the open envelope (a closed one lies inside a flat wall's middle), and depth against
        # the envelope's own radius there: a wide box's roof near its corner is seen at a
        # grazing angle, where the sectors' envelope lies a little off the surface
        depth = section_envelope(local[:, 1:])[0]
        radius = depth + np.hypot(local[:, 1], local[:, 2])
        inside = above & (depth > np.maximum(th.inside_depth, th.inside_scale * radius))
        self.clutter += [int(above.sum()), int(inside.sum()), int((inside & kept).sum())]

    def _cells(self, s, theta, kept) -> None:
        """Envelope voxels into the surface grid (chainage cells by angle sectors)."""
        if not len(s):
            return
        key = (np.floor(s / self.th.patch_cell).astype(np.int64) * self.th.patch_bins
               + _sectors(theta, self.th.patch_bins))
        u, inv = np.unique(key, return_inverse=True)
        self.cells.append(np.stack([u, np.bincount(inv), np.bincount(inv, weights=kept)
                                    .astype(np.int64)]))

    def patch_removed(self) -> tuple[float, int]:
        """The share of the surface removed in pieces at least ``patch_size`` across, both
        along the chainage and round the section (cables, brackets and bolt pockets removed
        rightly are narrower), and the envelope voxels of the grid."""
        th = self.th
        if not self.cells:
            return 0.0, 0
        key, env, kept = np.concatenate(self.cells, axis=1)
        u, inv = np.unique(key, return_inverse=True)
        env, kept = np.bincount(inv, weights=env), np.bincount(inv, weights=kept)
        row, col = u // th.patch_bins, u % th.patch_bins
        row -= row.min()
        grid_env = np.zeros((int(row.max()) + 1, th.patch_bins))
        grid_kept = np.zeros_like(grid_env)
        grid_env[row, col], grid_kept[row, col] = env, kept
        measured = grid_env > 0
        lost = measured & (grid_kept == 0)
        scale = float(np.median(self.scales)) if self.scales else 1.0
        size = (max(1, int(round(th.patch_size / th.patch_cell))),
                max(1, int(round(th.patch_size / (scale * 2 * np.pi / th.patch_bins)))))
        size = (size[0], min(size[1], th.patch_bins))
        mode = ("constant", "wrap")
        # a window is a lost piece when every cell holding surface in it lost all of it (cells
        # without surface, gaps between scan lines, neither break nor make one)
        whole = ndimage.minimum_filter((lost | ~measured).astype(np.int8), size, mode=mode,
                                       cval=0)
        cover = ndimage.uniform_filter(measured.astype(np.float64), size, mode=mode, cval=0.0)
        core = (whole > 0) & (cover >= th.patch_min_measured - 1e-9)
        piece = ndimage.maximum_filter(core.astype(np.int8), size, mode=mode, cval=0) > 0
        total = float(grid_env.sum())
        return (float((grid_env - grid_kept)[piece & lost].sum() / total) if total else 0.0,
                int(total))

    def stretches(self) -> list[dict]:
        """Contiguous stretches of judged slabs that lost more than ``stretch_removed`` of their
        surface or an arc wider than ``stretch_arc_deg``: from, to (m), length (m), removed."""
        th = self.th
        keys = sorted(self.slabs, key=lambda k: self.slab_span[k])
        sizes = [int(self.slabs[k][0]) for k in keys]
        floor = max(th.min_slab_envelope, th.min_envelope_share * float(np.median(sizes))) \
            if sizes else 0
        out, cur = [], None
        for k in keys:
            env, rem = (int(v) for v in self.slabs[k])
            lo, hi = self.slab_span[k]
            lost = _longest_lost_run(self.slab_measured[k], self.slab_kept[k]) * 360.0 / th.bins
            bad = env >= floor and (rem / env > th.stretch_removed or lost > th.stretch_arc_deg)
            if bad and cur is not None and lo <= cur["to"] + 1e-6:
                cur["to"] = hi
                cur["env"] += env
                cur["rem"] += rem
            elif bad:
                cur = {"from": lo, "to": hi, "env": env, "rem": rem}
                out.append(cur)
            else:
                cur = None
        return [{"from": round(float(c["from"]), 3), "to": round(float(c["to"]), 3),
                 "length": round(float(c["to"] - c["from"]), 3),
                 "removed": round(c["rem"] / c["env"], 4)} for c in out]

    def result(self) -> dict:
        th = self.th
        rows = []
        sizes = [int(v[0]) for v in self.stations.values()]
        floor = max(th.min_envelope, th.min_envelope_share * float(np.median(sizes))) if sizes else 0
        stretches = self.stretches()
        long = [r for r in stretches if r["length"] >= th.stretch_length - 1e-6]
        for k in sorted(self.stations):
            env, rem = (int(v) for v in self.stations[k])
            meas = int(self.measured[k].sum())
            cov = float((self.kept[k] & self.measured[k]).sum() / meas) if meas else 1.0
            lost = _longest_lost_run(self.measured[k], self.kept[k]) * 360.0 / th.bins
            judged = env >= floor
            share = rem / env if env else 0.0
            lo, hi = k * th.station, (k + 1) * th.station
            in_stretch = any(r["from"] < hi and r["to"] > lo for r in long)
            own = judged and (share > th.station_removed or lost > th.lost_arc_deg)
            rows.append({"station": k, "chainage": k * th.station, "envelope": env,
                         "removed": round(share, 4), "coverage": round(cov, 4),
                         "lost_arc_deg": lost, "judged": bool(judged),
                         "flagged": bool(own or (judged and in_stretch)), "own": bool(own)})
        judged = [r for r in rows if r["judged"]]
        typical = float(np.median([r["removed"] for r in judged])) if judged else 0.0
        alone = [r for r in judged if r["removed"] > th.station_alone
                 and typical < th.station_alone_median]
        for r in alone:
            r["flagged"] = True
        env_total = sum(r["envelope"] for r in judged)
        removed_total = sum(int(self.stations[r["station"]][1]) for r in judged)
        flagged = [r for r in judged if r["flagged"]]
        own = [r for r in judged if r["own"]]        # flagged by their own share or arc
        for r in rows:
            del r["own"]
        run_removed = removed_total / env_total if env_total else 0.0
        total = max(int(self.counts.sum()), 1)
        shares = {c: float(n / total) for c, n in zip(self.scheme.classes, self.counts)}
        reasons = []
        if run_removed > th.run_removed:
            reasons.append(f"{100 * run_removed:.1f} % of the tunnel's surface was removed "
                           f"(limit {100 * th.run_removed:.0f} %)")
        if judged and len(own) > th.station_share * len(judged):
            reasons.append(f"{len(own)} of {len(judged)} stations lost more than "
                           f"{100 * th.station_removed:.0f} % of their surface or an arc of it "
                           f"wider than {th.lost_arc_deg:g} degrees")
        if alone:
            where = ", ".join(f"{r['chainage']:.0f} m ({100 * r['removed']:.0f} %)"
                              for r in alone[:3])
            more = f" and {len(alone) - 3} more" if len(alone) > 3 else ""
            reasons.append(f"{len(alone)} station{'s' if len(alone) > 1 else ''} lost more than "
                           f"{100 * th.station_alone:.0f} % of "
                           f"{'their' if len(alone) > 1 else 'its'} surface where the median "
                           f"station lost {100 * typical:.0f} %: a local failure at chainage "
                           f"{where}{more}")
        if long:
            where = ", ".join(f"{r['from']:.1f} to {r['to']:.1f} m ({100 * r['removed']:.0f} % "
                              "removed)" for r in long[:3])
            more = f" and {len(long) - 3} more" if len(long) > 3 else ""
            reasons.append(f"the whole ring or a wide arc of it was removed over "
                           f"{sum(r['length'] for r in long):.1f} m of chainage in "
                           f"{len(long)} stretch{'es' if len(long) > 1 else ''} of "
                           f"{th.stretch_length:g} m or more (every 1 m slab lost more than "
                           f"{100 * th.stretch_removed:.0f} % of its surface or an arc wider "
                           f"than {th.stretch_arc_deg:g} degrees): chainage {where}{more}")
        patch, _ = self.patch_removed()
        if patch > th.run_patch_removed:
            reasons.append(f"{100 * patch:.1f} % of the tunnel's surface was removed in pieces "
                           f"at least {th.patch_size:g} m across (limit "
                           f"{100 * th.run_patch_removed:.0f} %; fittings removed from the "
                           "lining are narrower)")
        above, inside, inside_kept = (int(v) for v in self.clutter)
        clutter = inside / above if above else 0.0
        clutter_kept = inside_kept / inside if inside else 0.0
        removed_share = float(sum(v for c, v in shares.items() if c not in self.scheme.keep))
        # the same share in the model's training data (None: no training record)
        t_removed = (sum(v for c, v in self.train_shares.items() if c not in self.scheme.keep)
                     if self.train_shares else None)
        if clutter >= th.inside_min_share and clutter_kept > th.inside_kept:
            train = ("" if t_removed is None
                     else f", against {100 * t_removed:.1f} % in the model's training data")
            reasons.append(
                f"{100 * clutter_kept:.0f} % of the clutter far inside the section (voxels more "
                f"than {th.inside_depth:g} m and {100 * th.inside_scale:g} % of its radius "
                f"inside its surface, {100 * clutter:.1f} % of those above the floor) was kept: "
                f"the method removed little of it (classes removed: "
                f"{100 * removed_share:.1f} % of the voxels{train})")
        if t_removed and removed_share < th.removed_share_ratio * t_removed:
            reasons.append(f"the classes removed are {100 * removed_share:.2f} % of the "
                           f"voxels, against {100 * t_removed:.1f} % in the model's training "
                           "data: the method removed almost nothing (every scan holds some "
                           "noise and fittings)")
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
            "surface_removed_in_patches": round(patch, 4),
            "removed_stretches": long,
            "longest_removed_stretch_m": max((r["length"] for r in stretches), default=0.0),
            "clutter_share": round(clutter, 4),
            "clutter_kept": round(clutter_kept, 4),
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
    return _surface_band(local, th)[:3]


def _surface_band(local: np.ndarray, th: QAThresholds):
    """:func:`surface_band` and the section's scale (m)."""
    depth, scale = section_envelope(local[:, 1:], close_deg=th.close_deg)
    env = np.abs(depth) <= th.depth
    z = local[:, 2]
    above = np.ones(len(z), bool)
    if env.any():
        above = z > np.percentile(z[env], 2) + max(th.floor_band, th.floor_share * scale)
    return depth, env & above, above, scale


def _sectors(theta: np.ndarray, bins: int) -> np.ndarray:
    """Angle sector (0 .. bins - 1) of each angle about the axis (radians, -pi .. pi)."""
    return np.minimum(((theta + np.pi) / (2 * np.pi) * bins).astype(np.int64), bins - 1)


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


def qa_of_labels(world: np.ndarray, codes: np.ndarray, scheme, voxel: float | None = 0.04,
                 train_shares: dict | None = None, thresholds: QAThresholds | None = None,
                 up: str = "z") -> dict:
    """The guard of a labelled cloud (world coordinates, m; LAS class codes per point) as a run
    computes it, without the network: axis, 40 m tiles, voxels on the run's grid, and the label
    of each voxel's representative point as the voxel's. Scores a finished run's labelled output
    again, or labels made by hand (the truth, or a stand-in of a failure)."""
    from tunnelclean.denoise.arrays import plan, tiles_for, voxelize_tile
    from tunnelclean.geometry.axis import axis_sample_step, fit_centreline, sample_range
    from tunnelclean.io.common import float32_origin

    world = np.asarray(world, np.float64)
    sample = world[::axis_sample_step(len(world))]
    cl = fit_centreline(sample, "auto", up=up)
    tiles = plan(*sample_range(cl, sample), 40.0, 2.0)
    local = cl.to_local(world)
    cls = scheme.codes_to_index(np.asarray(codes))
    check = SurfaceCheck(scheme, tiles, train_shares, thresholds)
    origin = float32_origin(world)
    onehot = np.eye(scheme.num_classes, dtype=np.float32)
    for t, members, _ in tiles_for(local[:, 0], tiles):
        rep = members[voxelize_tile(world[members], voxel, origin).index]
        check.add(t.index, local[rep], onehot[cls[rep]])
    return check.result()


def qa_from_files(method, plan: list[dict], tiles: list[dict], voxels: list[dict],
                  probs: list[dict]) -> dict:
    """The guard's result from a run's tile, voxel and probability records."""
    check = surface_check(method, [TileSpec(**d) for d in plan])
    for t, v, p in zip(tiles, voxels, probs):
        check_file(check, t["index"], v, p)
    return check.result()
