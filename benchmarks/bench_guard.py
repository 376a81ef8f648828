"""The guard re-scored on finished runs, against the truth it stands in for.

    .venv/bin/python benchmarks/bench_guard.py [--root out/generalise] [--sizes out/sizes]
        [--roll 90,-90,180]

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
``--roll`` instead rolls each test tunnel (and the real scans' labelled outputs,
``<root>/runs/tunnel/{ringo,moshnet}``) about its own axis by the given angles, as a cloud read with the wrong up
axis is, and counts the clouds the guard's flatness check calls suspect, upright and rolled.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from tunnelclean.denoise.ops import (axis_sample_step, fit_centreline, plan, sample_range,
                                     tiles_for, voxelize_tile)
from tunnelclean.denoise.qa import SurfaceCheck
from tunnelclean.io import read
from tunnelclean.labels import get_scheme

ROOT = Path(__file__).resolve().parents[1]
LINING = 64


def rescore(path: Path, scheme_name: str, voxel: float | None, codes=None, world=None) -> dict:
    """The guard of a labelled cloud (its classification, or ``codes``), as a run computes it
    (``world``: other coordinates for its points)."""
    cloud = read(path)
    world = cloud.world if world is None else world
    codes = np.asarray(cloud.attributes["classification"] if codes is None else codes)
    scheme = get_scheme(scheme_name)
    sample = world[::axis_sample_step(len(world))]
    cl = fit_centreline(sample, "auto")
    tiles = plan(*sample_range(cl, sample), 40.0, 2.0)
    local = cl.to_local(world)
    cls = scheme.codes_to_index(codes)
    check = SurfaceCheck(scheme, tiles, None)
    origin = np.floor(world.min(axis=0))
    for t, members, _ in tiles_for(local[:, 0], tiles):
        rep = members[voxelize_tile(world[members], voxel, origin).index]
        check.add(t.index, local[rep], np.eye(scheme.num_classes, dtype=np.float32)[cls[rep]])
    return check.result()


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
    args = ap.parse_args()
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
