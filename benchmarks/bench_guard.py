"""The guard re-scored on finished runs, against the truth it stands in for.

    .venv/bin/python benchmarks/bench_guard.py [--root out/generalise] [--sizes out/sizes]
        [--roll 90,-90,180] [--synthetic 4]

Reads the run folders ``bench_generalise.py`` left (``<root>/runs/<model>/<case>``, each with its
labelled output and summary.json) and the synthetic test sets (``<root>/sets``), and scores each
run again with the current guard (:mod:`tunnelclean.denoise.qa`), from the labelled output: the
label of a voxel's representative point is the voxel's label, so this reproduces a run's own
guard without running the network again. For every synthetic run it prints the share of the
true lining the run kept (lining recall), which the guard is meant to tell without labels, and
the guard on the true labels themselves (a run as good as the truth must come out ok). The
summary counts, per model, the runs called suspect among those that kept at least 80 % of the
lining (false alarms) and among those that kept less (missed failures: they should all be
suspect). ``--sizes`` adds the runs ``bench_sizes.py`` left (``out<k>`` beside ``case<k>_*.laz``).
``--synthetic N`` instead generates N tunnels of each preset (and N rough horseshoes) and scores
their true labels, everything labelled lining, and the stand-ins of the guard's blind spots
(:func:`ring_removed`, :func:`patches_removed`): the truths must be ok, the rest suspect.
``--roll`` instead rolls each test tunnel (and the real scans' labelled outputs,
``<root>/runs/tunnel/{ringo,moshnet}``) about its own axis by the given angles, as a cloud read with the wrong up
axis is, and counts the clouds the guard's flatness check calls suspect, upright and rolled.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from tunnelclean.geometry.axis import axis_sample_step, fit_centreline
from tunnelclean.denoise.qa import label_groups, qa_of_labels, training_shares
from tunnelclean.io import read
from tunnelclean.labels import get_scheme
from tunnelclean.model.patches import section_envelope

ROOT = Path(__file__).resolve().parents[1]
LINING, ANCILLARY = 64, 65


def rescore(path: Path, scheme_name: str, voxel: float | None, codes=None, world=None) -> dict:
    """The guard of a labelled cloud (its classification, or ``codes``), as a run computes it
    (``world``: other coordinates for its points)."""
    cloud = read(path)
    world = cloud.world if world is None else world
    codes = np.asarray(cloud.attributes["classification"] if codes is None else codes)
    return qa_of_labels(world, codes, get_scheme(scheme_name), voxel)


# --- stand-ins of the guard's failures, made from a synthetic tunnel's true labels ----------

def tunnel_frame(world: np.ndarray) -> np.ndarray:
    """Tunnel-frame coordinates (s, x, z; m) of a cloud, by the run's own axis fit."""
    cl = fit_centreline(world[::axis_sample_step(len(world))], "auto")
    return cl.to_local(world)


def ring_removed(local: np.ndarray, codes: np.ndarray, start: float, length: float = 4.0,
                 share: float = 0.95, seed: int = 0) -> np.ndarray:
    """``codes`` with ``share`` of every point of the chainage stretch [start, start + length)
    (m) relabelled ancillary: a model that takes the whole ring for clutter over metres."""
    rng = np.random.default_rng(seed)
    s = local[:, 0]
    hit = (s >= start) & (s < start + length) & (rng.random(len(s)) < share)
    return np.where(hit, ANCILLARY, codes)


def station_thinned(local: np.ndarray, codes: np.ndarray, start: float = 10.0,
                    length: float = 5.0, share: float = 0.45, seed: int = 0) -> np.ndarray:
    """``codes`` with ``share`` of the lining of the stretch [start, start + length) relabelled
    ancillary, scattered: the default model on sparse profiles (one per metre), each losing
    10-60 % of its ring over a few metres."""
    rng = np.random.default_rng(seed)
    s = local[:, 0]
    hit = (codes == LINING) & (s >= start) & (s < start + length) & (rng.random(len(s)) < share)
    return np.where(hit, ANCILLARY, codes)


def patches_removed(local: np.ndarray, codes: np.ndarray, quantile: float = 0.75,
                    recess: float = 0.05, seed: int = 0) -> np.ndarray:
    """``codes`` with the lining relabelled ancillary in patches of several metres (where a
    smooth random field over chainage and arc exceeds its ``quantile``) and wherever the rock
    lies more than ``recess`` (m) inside its 1 m slab's envelope: a metro-only model on a rough
    horseshoe, which takes the rock's recesses and whole patches of its surface for clutter."""
    rng = np.random.default_rng(seed)
    th = np.arctan2(local[:, 2], local[:, 1])
    arc = th * np.median(np.hypot(local[:, 1], local[:, 2]))
    k = rng.normal(size=(12, 2)) / 1.5
    field = np.cos(local[:, :1] * k[:, 0] + arc[:, None] * k[:, 1]
                   + rng.uniform(0, 2 * np.pi, 12)).sum(axis=1)
    depth = np.zeros(len(local))
    for part in label_groups(np.floor(local[:, 0]).astype(np.int64)):
        depth[part] = section_envelope(local[part, 1:], close_deg=45.0)[0]
    lining = codes == LINING
    gone = lining & ((field > np.quantile(field[lining], quantile)) | (depth > recess))
    return np.where(gone, ANCILLARY, codes)


def synthetic_table(n: int, seed: int) -> None:
    """The guard on ``n`` synthetic tunnels of each preset: their true labels (all must be ok),
    everything labelled lining (suspect: clutter kept or almost nothing removed, against the
    default model's training shares), 95 % of a 4 m ring
    relabelled ancillary near the start and in the middle, 45 % of one station's lining
    relabelled ancillary, scattered, and, on rough horseshoes, about half
    the lining removed in patches (all suspect)."""
    from tunnelclean.synth import generate
    from tunnelclean_schemas.synth import apply_overrides, load_preset

    scheme = get_scheme("full")
    # the class shares of the default model's training data, as a run with it has them
    record = Path(__file__).resolve().parents[1] / "data" / "models" / "tunnel" / "record.json"
    shares = training_shares(json.loads(record.read_text()), scheme)
    cases = {"truth": [], "everything lining": [], "ring at start": [], "ring in middle": [],
             "45 % of a station": [], "half the lining": []}
    ov = {"length": 30.0, "resolution": 0.05}
    base = load_preset("any-rough")
    horseshoes = [v for v in base.variants if v.name.startswith("horseshoe")]
    rows = []
    for preset in ("wuxi", "dpt", "any", "any-rough", "horseshoe"):
        for i in range(n):
            if preset == "horseshoe":
                p = base.with_variant(horseshoes[i % len(horseshoes)],
                                      base.sensors[i % len(base.sensors)])
            else:
                p = load_preset(preset)
            t = generate(apply_overrides(p, ov), np.random.SeedSequence([seed, i, len(rows)]))
            local = tunnel_frame(t.xyz)
            truth = np.asarray(t.classification)
            s0 = float(np.percentile(local[:, 0], 0.1))
            runs = {"truth": truth, "everything lining": np.full(len(truth), LINING),
                    "ring at start": ring_removed(local, truth, s0 + 0.5),
                    "ring in middle": ring_removed(local, truth, 13.0),
                    "45 % of a station": station_thinned(local, truth)}
            if preset == "horseshoe":
                runs["half the lining"] = patches_removed(local, truth)
            for name, codes in runs.items():
                qa = qa_of_labels(t.xyz, codes, scheme, train_shares=shares)
                lining = truth == LINING
                lost = float((codes[lining] != LINING).mean())
                cases[name].append(qa["status"])
                rows.append((preset, i, name, qa, lost))
    print("| preset | # | labels | lining removed | guard | surface removed | in patches | "
          "longest stretch (m) | clutter kept | reasons |")
    print("|---|---:|---|---:|---|---:|---:|---:|---:|---|")
    for preset, i, name, qa, lost in rows:
        print(f"| {preset} | {i} | {name} | {100 * lost:.0f} % | {qa['status']} | "
              f"{100 * qa['surface_removed']:.1f} % | "
              f"{100 * qa['surface_removed_in_patches']:.1f} % "
              f"| {qa['longest_removed_stretch_m']:.1f} | {100 * qa['clutter_kept']:.0f} % of "
              f"{100 * qa['clutter_share']:.1f} % | {'; '.join(r[:60] for r in qa['reasons'])} |")
    print("\n| labels | clouds | suspect |")
    print("|---|---:|---:|")
    for name, st in cases.items():
        print(f"| {name} | {len(st)} | {st.count('suspect')} |")


def rolled(world: np.ndarray, deg: float) -> np.ndarray:
    """``world`` turned by ``deg`` about the tunnel's own axis (its sections roll)."""
    d = fit_centreline(world[::axis_sample_step(len(world))], "auto").tangent[0]
    k = np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])
    a = np.radians(deg)
    rot = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
    c = world.mean(axis=0)
    return (world - c) @ rot.T + c


def roll_table(args) -> None:
    clouds = sorted((args.root / "sets").glob("*/*.laz"))
    clouds += [p for p in sorted((args.root / "runs" / "tunnel").glob("*/*.labelled.laz"))
               if p.parent.name in ("ringo", "moshnet")]          # the real scans
    if args.sizes:
        clouds += sorted(args.sizes.glob("case*_*.laz"))
    turns = [0.0] + [float(a) for a in args.roll.split(",")]
    flagged = {t: [] for t in turns}
    for f in clouds:
        world = read(f).world
        for t in turns:
            qa = rescore(f, "full", 0.04, world=world if t == 0 else rolled(world, t))
            if any("--up" in r for r in qa["reasons"]):
                flagged[t].append(f.stem)
    print("| roll (degrees) | clouds | flagged by the flatness check (wrong up axis) |")
    print("|---:|---:|---:|")
    for t in turns:
        print(f"| {t:g} | {len(clouds)} | {len(flagged[t])} |")
    for t in turns:
        missed = sorted(set(f.stem for f in clouds) - set(flagged[t]))
        if t and missed:
            print(f"\nrolled {t:g}: not flagged {missed}")
        if not t and flagged[t]:
            print(f"\nupright, flagged (false alarms): {flagged[t]}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", type=Path, default=ROOT / "out" / "generalise")
    ap.add_argument("--sizes", type=Path, default=None)
    ap.add_argument("--roll", default=None, help="comma list of roll angles (degrees)")
    ap.add_argument("--synthetic", type=int, default=0,
                    help="instead score N synthetic tunnels per preset: truths and stand-ins")
    ap.add_argument("--seed", type=int, default=23)
    args = ap.parse_args()
    if args.synthetic:
        synthetic_table(args.synthetic, args.seed)
        return
    if args.roll:
        roll_table(args)
        return
    truths = {p.stem: p for p in (args.root / "sets").glob("*/*.laz")}
    runs = [(s.parent.parent.name, s.parent, truths.get(s.parent.name))
            for s in sorted((args.root / "runs").glob("*/*/summary.json"))]
    if args.sizes:
        for case in sorted(args.sizes.glob("case*_*.laz")):
            k = case.stem.split("_")[0][len("case"):]
            if (args.sizes / f"out{k}" / "summary.json").exists():
                runs.append((f"sizes:{json.loads((args.sizes / f'out{k}' / 'summary.json').read_text())['method']['model']}",
                             args.sizes / f"out{k}", case))
                truths[case.stem] = case
    rows = []
    for model, run, truth_file in runs:
        s = json.loads((run / "summary.json").read_text())
        labelled = run / s["outputs"]["labelled"]
        qa = rescore(labelled, s["scheme"], s["voxel"])
        recall = None
        if truth_file is not None:
            truth = np.asarray(read(truth_file).attributes["classification"]) == LINING
            kept = np.asarray(read(labelled).attributes["classification"]) == LINING
            recall = float(kept[truth].mean())
        rows.append({"model": model, "case": run.name if truth_file is None or model[:6] != "sizes:"
                     else truth_file.stem, "stored": s["qa"]["status"],
                     "status": qa["status"], "removed": qa["surface_removed"], "recall": recall})
    truth_rows = [(n, rescore(p, "full", 0.04)) for n, p in sorted(truths.items())]

    print("| model | case | lining kept (truth) | surface removed (guard) | guard | guard at the run |")
    print("|---|---|---:|---:|---|---|")
    for r in rows:
        rec = "" if r["recall"] is None else f"{100 * r['recall']:.1f} %"
        print(f"| {r['model']} | {r['case']} | {rec} | {100 * r['removed']:.1f} % | {r['status']} "
              f"| {r['stored']} |")
    print("\n| model | synthetic runs | suspect | false alarms (kept >= 80 % of the lining, suspect) "
          "| missed (kept < 80 %, ok) |")
    print("|---|---:|---:|---:|---:|")
    for m in sorted({r["model"] for r in rows}):
        syn = [r for r in rows if r["model"] == m and r["recall"] is not None]
        print(f"| {m} | {len(syn)} | {sum(r['status'] == 'suspect' for r in syn)} | "
              f"{sum(r['status'] == 'suspect' and r['recall'] >= 0.8 for r in syn)} | "
              f"{sum(r['status'] == 'ok' and r['recall'] < 0.8 for r in syn)} |")
    sus = [n for n, q in truth_rows if q["status"] == "suspect"]
    worst = max(truth_rows, key=lambda t: t[1]["surface_removed"])
    print(f"\nthe true labels of {len(truth_rows)} test tunnels: {len(sus)} suspect {sus}; most "
          f"'removed' {100 * worst[1]['surface_removed']:.1f} % ({worst[0]})")


if __name__ == "__main__":
    main()
