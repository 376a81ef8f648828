"""The profile-scanner case (issue 25, item 5): a line scan whose profile spacing and points per
profile change along the tunnel. On a real horseshoe scan the default model labelled the whole
ring ancillary over about 4 m where the count per profile changed from about 4,000 to 4,800.

One synthetic horseshoe railway tunnel (36 m, small section, the `any` preset's profile sensor
at 6 mm along each profile), scanned in four stretches: 0-9 m one profile per 0.5 m with 5/6
of the points; 9-18 m one per 0.5 m with all of them; 18-27 m one per 0.25 m; 27-36 m one per
metre. The default model, end to end through ``denoise``; the truth is the generator's labels."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from conftest import REPO
from tunnelclean.denoise.runners import denoise
from tunnelclean.io import read, write
from tunnelclean.io.cloud import PointCloud
from tunnelclean.synth import generate
from tunnelclean_schemas.denoise import DenoiseParams
from tunnelclean_schemas.synth import apply_overrides, load_preset

sys.path.insert(0, str(REPO / "benchmarks"))
from bench_guard import tunnel_frame  # noqa: E402

LINING = 64
PITCH = 0.25          # the generated profiles' spacing (m)
STRETCHES = {"0.5 m, 5/6 of the points": (0.0, 9.0), "0.5 m": (9.0, 18.0),
             "0.25 m": (18.0, 27.0), "1 m": (27.0, 36.0)}


def changing_profile_scan(seed: int = 3):
    """World points, true class codes, chainage in the run's frame (the run's own axis fit) and
    chainage from the first point, of the scan above."""
    base = load_preset("any")
    var = next(v for v in base.variants if v.name == "horseshoe-rail")
    sensor = next(v for v in base.sensors if v.name == "profile")
    t = generate(apply_overrides(base.with_variant(var, sensor),
                                 {"length": 36.0, "resolution": 0.006,
                                  "density.profile_spacing": PITCH, "pose.yaw_deg": 0.0}), seed)
    s = tunnel_frame(t.xyz)[:, 0]
    # each profile's index: the profiles sit PITCH apart at a common phase
    phase = np.angle(np.mean(np.exp(2j * np.pi * s / PITCH))) / (2 * np.pi) * PITCH
    profile = np.round((s - phase) / PITCH).astype(np.int64)
    frame_s, s = s, s - s.min()
    rng = np.random.default_rng(seed)
    keep = np.ones(len(s), bool)
    half = s < 18.0
    keep &= ~(half & (profile % 2 == 1))                       # 0.5 m
    keep &= ~((s >= 27.0) & (profile % 4 != 0))                # 1 m
    keep &= ~((s < 9.0) & (rng.random(len(s)) > 5 / 6))       # 5/6 of each profile's points
    return t.xyz[keep], np.asarray(t.classification)[keep], frame_s[keep], s[keep]


@pytest.fixture(scope="module")
def scanned(tmp_path_factory):
    out = tmp_path_factory.mktemp("profile-scan")
    xyz, codes, frame_s, s = changing_profile_scan()
    f = write(out / "scan.laz", PointCloud(xyz), classification=codes)
    summary = denoise(DenoiseParams(input=f, out=out / "run"))
    pred = read(next((out / "run").glob("*.labelled.laz"))).attributes["classification"]
    return codes, np.asarray(pred), frame_s, s, summary["qa"]


def _windows(codes, pred, s, lo, hi, width=2.0):
    """(start, lining recall) of every ``width`` window of [lo, hi) holding lining points."""
    lin = codes == LINING
    out = []
    for a in np.arange(lo, hi - width + 1e-9, 0.5):
        m = lin & (s >= a) & (s < a + width)
        if m.sum() >= 200:
            out.append((a, float((pred[m] == LINING).mean())))
    return out


def test_the_ring_holds_where_spacing_and_count_per_profile_change(scanned):
    """Across the changes at 9 m (count per profile) and 18 m (spacing), every 2 m of ring keeps
    most of its lining, and the three stretches' lining recalls agree within 10 points."""
    codes, pred, _, s, _ = scanned
    wins = _windows(codes, pred, s, 0.0, 27.0)
    assert len(wins) > 40
    worst = min(wins, key=lambda w: w[1])
    assert worst[1] > 0.7, f"2 m of ring from {worst[0]:.1f} m kept only {worst[1]:.0%} of its lining"
    lin = codes == LINING
    recall = {name: float((pred[lin & (s >= lo) & (s < hi)] == LINING).mean())
              for name, (lo, hi) in STRETCHES.items() if hi <= 27.0}
    assert max(recall.values()) - min(recall.values()) < 0.10, recall
    assert min(recall.values()) > 0.8, recall


def test_a_stretch_that_flips_is_never_reported_ok(scanned):
    """Where the profiles are sparse (1 m) a small tunnel's ring can flip: every 2 m of ring whose
    lining the model mostly removed lies in or next to (within 2 m of) a stretch or a station the
    guard flagged, and the run says suspect. (Otherwise nothing flipped.) With the default model of 2026-12 it flips here:
    slabs of one profile keep 10-50 % of their lining from 29 to 35 m, a station loses 48 % of
    its surface where the others lose 11-21 %."""
    codes, pred, frame_s, _, qa = scanned
    flipped = [a for a, r in _windows(codes, pred, frame_s, frame_s.min(), frame_s.max()) if r < 0.5]
    if not flipped:
        return
    assert qa["status"] == "suspect", qa["reasons"]
    flagged = [(st["from"], st["to"]) for st in qa["removed_stretches"]]
    station = qa["thresholds"]["station"]
    flagged += [(c, c + station) for c in qa["suspect_stations"]]
    for a in flipped:          # the 2 m window [a, a + 2) is within 2 m of a flagged area
        assert any(a + 4.0 > lo and a - 2.0 < hi for lo, hi in flagged), (a, flagged)
