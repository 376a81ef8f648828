"""The guard's blind spots (issue 23), on synthetic tunnels' true labels relabelled as the failing
runs did (no network): the whole ring removed over a few metres, wherever it is; about half the
lining removed in patches while the surface measure stays under its 30 % limit; and a run that
removes nothing from a cluttered tunnel. The truth of each tunnel stays ok."""
from __future__ import annotations

import re
import sys

import numpy as np
import pytest

from conftest import REPO
from tunnelclean.denoise.qa import QAThresholds, qa_of_labels, training_shares
from tunnelclean.labels import get_scheme
from tunnelclean.synth import generate
from tunnelclean_schemas.synth import apply_overrides, load_preset

sys.path.insert(0, str(REPO / "benchmarks"))
from bench_guard import (patches_removed, ring_removed, station_thinned,  # noqa: E402
                         tunnel_frame)

FULL = get_scheme("full")
LINING = 64
SHORT = {"length": 30.0, "resolution": 0.05}


def _station_rule(qa: dict) -> bool:
    """Whether the station-fraction or the 30 % surface rule (the guard before) fired."""
    return any(re.search(r"\d+ of \d+ stations lost", r) or "surface was removed (limit" in r
               for r in qa["reasons"])


@pytest.fixture(scope="module")
def metro():
    """A 30 m metro tunnel (the wuxi preset: rails, walkway, cables, pipes, boxes, noise),
    evenly dense (near a scanner station, 4 m of surface would be more than 30 % of it)."""
    t = generate(apply_overrides(load_preset("wuxi"), {**SHORT, "density.mode": "uniform"}), 9)
    return t.xyz, np.asarray(t.classification), tunnel_frame(t.xyz)


@pytest.fixture(scope="module")
def horseshoe():
    """A 30 m rough double-track horseshoe (drill-and-blast rock), mobile-scanned."""
    base = load_preset("any-rough")
    var = next(v for v in base.variants if v.name == "horseshoe-double-track")
    sensor = next(v for v in base.sensors if v.name == "mls")
    t = generate(apply_overrides(base.with_variant(var, sensor), SHORT), 3)
    return t.xyz, np.asarray(t.classification), tunnel_frame(t.xyz)


@pytest.mark.parametrize("where", ["first point", "near the start", "middle", "end"])
def test_guard_flags_the_ring_removed_over_4_m_wherever_it_is(metro, where):
    """95 % of every point of a 4 m stretch labelled ancillary (as the default model did near the
    start of a real horseshoe scan): at most one station of six loses more than half its surface
    (the stretch straddles stations, or fills most of one), so the station-fraction rule
    said ok; a contiguous stretch of slabs that lost their ring is suspect on its own."""
    world, truth, local = metro
    s0, s1 = np.percentile(local[:, 0], [0.1, 99.9])
    start = {"first point": s0 - 0.01, "near the start": s0 + 0.5, "middle": 13.0,
             "end": s1 - 4.0}[where]
    qa = qa_of_labels(world, ring_removed(local, truth, start), FULL)   # the truth: ok, below
    assert qa["status"] == "suspect", qa["reasons"]
    assert not _station_rule(qa)                         # the rules before would have said ok
    (st,) = qa["removed_stretches"]
    assert st["length"] >= 3.0 - 1e-6 and st["removed"] > 0.9
    assert start - 1.0 <= st["from"] and st["to"] <= start + 5.0
    assert any("in 1 stretch of 2 m or more" in r and
               f"chainage {st['from']:.1f} to {st['to']:.1f} m" in r for r in qa["reasons"])
    # the stretch's stations are among the suspect ones
    assert any(c <= st["from"] + 1.0 < c + 5.0 for c in qa["suspect_stations"])


def test_guard_flags_half_the_lining_removed_in_patches(horseshoe):
    """A metro-only model on a rough horseshoe (the real case: surface removed 0.29 against the
    0.30 limit, 1 station of 47 flagged) removes the rock's recesses and whole patches of its
    surface: about half the lining, of which the surface band sees under 30 %. Removed in
    pieces at least 0.75 m across both ways, it is suspect; the truth (fittings, bolt pockets
    and cables removed, all narrow) has almost nothing removed in such pieces."""
    world, truth, local = horseshoe
    ok = qa_of_labels(world, truth, FULL)
    assert ok["status"] == "ok" and ok["surface_removed_in_patches"] < 0.03
    codes = patches_removed(local, truth)
    lining = truth == LINING
    assert (codes[lining] != LINING).mean() > 0.5
    qa = qa_of_labels(world, codes, FULL)
    assert qa["surface_removed"] < QAThresholds().run_removed          # under the old limit
    assert qa["stations_judged"] >= 5
    assert qa["status"] == "suspect"
    assert qa["surface_removed_in_patches"] > QAThresholds().run_patch_removed + 0.05
    assert any("in pieces at least 0.75 m across" in r for r in qa["reasons"]), qa["reasons"]
    # the same share removed scattered, a voxel here and there, is no patch
    rng = np.random.default_rng(1)
    speckle = np.where(lining & (rng.random(len(truth)) < 0.25), 65, truth)
    assert qa_of_labels(world, speckle, FULL)["surface_removed_in_patches"] < 0.03


def test_guard_flags_one_station_that_lost_half_its_surface(metro):
    """45 % of the lining removed, scattered, over one 5 m station only (as the default model did
    on sparse profiles, one per metre: each lost 10-60 % of its ring): no slab lost 80 % or a
    wide arc, the station is under the 50 % limit and 1 of 6 stations is under the 20 % share;
    where the other stations lost almost nothing, the station is a local failure. Suspect, the
    reason names it; the same removal spread over the whole run is no local failure."""
    world, truth, local = metro
    qa = qa_of_labels(world, station_thinned(local, truth, 10.0, 5.0, 0.45), FULL)
    assert qa["status"] == "suspect", qa["reasons"]
    assert not qa["removed_stretches"] and not _station_rule(qa)
    (why,) = [r for r in qa["reasons"] if "local failure" in r]
    assert "chainage 10 m" in why
    assert qa["suspect_stations"] == [10.0]
    spread = qa_of_labels(world, station_thinned(local, truth, -1e3, 2e3, 0.45), FULL)
    assert not any("local failure" in r for r in spread["reasons"])


def test_guard_flags_a_run_that_keeps_the_clutter(metro):
    """A model that removes nothing (its weights negated) labels a cluttered tunnel all lining:
    the pipes, cables, walkway and noise far inside the section are kept, suspect, and the
    reason says what was kept and how far the removed share is from the training data's."""
    world, truth, _ = metro
    ok = qa_of_labels(world, truth, FULL)
    assert ok["status"] == "ok" and ok["clutter_kept"] < 0.1
    assert ok["clutter_share"] > 2 * QAThresholds().inside_min_share
    shares = training_shares({"class_weights": [0.5, 0.63, 1.73, 1.14]}, FULL)
    bad = qa_of_labels(world, np.full(len(truth), LINING), FULL, train_shares=shares)
    assert bad["status"] == "suspect" and bad["clutter_kept"] == 1.0
    (why,) = [r for r in bad["reasons"] if "clutter" in r]
    assert "was kept" in why and "classes removed: 0.0 %" in why and "training data" in why
    assert bad["surface_removed"] == 0.0                  # the rules before saw nothing wrong


def test_everything_kept_is_ok_on_a_tunnel_without_clutter():
    """Keeping every point is right where nothing hangs inside the section."""
    ov = {**SHORT, "noise.ratio_lining": 0.0, "noise.ratio_pavement": 0.0,
          "noise.stray_ratio": 0.0, "noise.edge_fraction": 0.0,
          **{f"ancillary.{k}.enabled": False for k in ("track", "walkway", "cables", "pipes",
                                                       "surface_cables", "fixtures")}}
    t = generate(apply_overrides(load_preset("wuxi"), ov), 8)
    qa = qa_of_labels(t.xyz, np.full(len(t.xyz), LINING), FULL)
    assert qa["status"] == "ok", qa["reasons"]
    assert qa["clutter_share"] < QAThresholds().inside_min_share


def test_guard_flags_a_network_that_removes_almost_nothing():
    """A model that removes nothing, on a tunnel whose clutter lies on the surface (noise
    clusters, no fittings hanging inside: the clutter rule has nothing to judge), is suspect by
    its class shares: it removed 0 % where its training data held about 15 % of removed classes.
    The truth of the same tunnel (about 5 % noise) stays ok with the same shares."""
    import json

    rec = json.loads((REPO / "data" / "models" / "tunnel" / "record.json").read_text())
    shares = training_shares(rec, FULL)
    ov = {**SHORT, **{f"ancillary.{k}.enabled": False for k in (
        "track", "walkway", "cables", "pipes", "surface_cables", "fixtures")}}
    t = generate(apply_overrides(load_preset("wuxi"), ov), 8)
    truth = np.asarray(t.classification)
    ok = qa_of_labels(t.xyz, truth, FULL, train_shares=shares)
    assert ok["status"] == "ok", ok["reasons"]
    bad = qa_of_labels(t.xyz, np.where(truth == 7, LINING, truth), FULL, train_shares=shares)
    assert bad["clutter_share"] < QAThresholds().inside_min_share        # the clutter rule: mute
    assert bad["status"] == "suspect"
    (why,) = bad["reasons"]
    assert "removed almost nothing" in why and "0.00 %" in why and "training data" in why


@pytest.mark.parametrize("preset,seed", [("wuxi", 19), ("any", 13), ("any-rough", 12),
                                         ("any-rough", 20)])
def test_the_truth_of_synthetic_tunnels_stays_ok(preset, seed):
    """The false-alarm record: the synthetic truths nearest each new limit (the most surface
    removed in patches, a wide box's roof seen at a grazing angle, rough horseshoes' clutter
    and lower walls) are ok."""
    t = generate(apply_overrides(load_preset(preset), {"length": 20.0, "resolution": 0.05}), seed)
    qa = qa_of_labels(t.xyz, t.classification, FULL)
    assert qa["status"] == "ok", qa["reasons"]
    assert not qa["removed_stretches"]
