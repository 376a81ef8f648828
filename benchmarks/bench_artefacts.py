"""What models do with noise types they may not have been trained on: the ``any-artefacts``
preset's bulk grain and fading lines, beside the clusters and objects of the ``any`` preset.

    .venv/bin/python benchmarks/bench_artefacts.py [--models tunnel,unrolled=tunnel-unrolled]
        [--n 12] [--length 12] [--out out/artefacts]

Generates ``--n`` samples of ``any-artefacts`` with unseen seeds (6000, i), denoises each with
every model (``METHOD=MODEL`` as in bench_generalise.py) and prints, per fine-grained component
of the generator's truth, the share of its points each model labelled noise and the share it
removed (labelled anything the clean output does not keep): what cleaning does with grain and
streaks against what it does with the clusters, stray points and objects it was trained on. The
run guard's verdicts are counted too.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

ROWS = ("lining", "pavement", "track_bed", "noise_cluster", "edge_noise", "stray", "grain",
        "streak", "pipe", "cable", "bracket", "rail")


def make_set(out: Path, n: int, length: float) -> list[Path]:
    from tunnelclean_schemas.synth import load_preset
    from tunnelclean.synth.generator import generate
    from tunnelclean.synth.writer import write_sample

    p = load_preset("any-artefacts")
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for i in range(n):
        stem = out / f"artefacts_{i:03d}"
        if not stem.with_suffix(".laz").exists():
            rng = np.random.default_rng([6000, i])
            v = p.variants[int(rng.integers(len(p.variants)))]
            w = np.array([s.weight for s in p.sensors], float)
            s = p.sensors[int(rng.choice(len(p.sensors), p=w / w.sum()))]
            q = p.with_variant(v, s).model_copy(update={"length": length})
            write_sample(stem, generate(q, rng), q, 6000, i)
        files.append(stem.with_suffix(".laz"))
    return files


def main():
    from bench_generalise import run
    from tunnelclean.io import read
    from tunnelclean.labels import get_scheme
    from tunnelclean_schemas.classes import COMPONENTS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", default="tunnel,unrolled=tunnel-unrolled")
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--length", type=float, default=12.0)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "artefacts")
    a = ap.parse_args()
    t0 = time.perf_counter()
    models = [m for m in a.models.split(",") if m]
    files = make_set(a.out / "set", a.n, a.length)
    names = {v: k for k, v in COMPONENTS.items()}
    result = {}
    for m in models:
        tot: dict[str, np.ndarray] = {}
        suspect = 0
        for f in files:
            s, lab = run(f, m, a.out / "runs" / Path(m).name / f.stem)
            suspect += s["qa"]["status"] == "suspect"
            truth, pred = read(f), read(lab)
            if len(truth) != len(pred):
                raise SystemExit(f"{lab}: {len(pred)} points, the input {len(truth)}")
            sch = get_scheme(s["scheme"])
            kept = np.isin(pred.attributes["classification"],
                           [sch.codes[sch.classes.index(k)] for k in sch.keep])
            as_noise = pred.attributes["classification"] == sch.codes[sch.classes.index("noise")] \
                if "noise" in sch.classes else np.zeros(len(pred), bool)
            comp = truth.attributes["component"]
            for c in np.unique(comp):
                sel = comp == c
                t = tot.setdefault(names[int(c)], np.zeros(3, np.int64))
                t += [int(sel.sum()), int(as_noise[sel].sum()), int((~kept[sel]).sum())]
        result[m] = {"suspect": suspect, "runs": len(files),
                     "components": {k: {"points": int(v[0]), "as_noise": v[1] / v[0],
                                        "removed": v[2] / v[0]} for k, v in tot.items()}}
        print(f"  {m}: done, guard suspect {suspect}/{len(files)}", flush=True)
    print(f"\n{a.n} samples of any-artefacts, seeds (6000, i), {a.length:g} m each")
    print("\n| component | points | " + " | ".join(f"{m} noise / removed (%)" for m in models) + " |")
    print("|---|---:|" + "---:|" * len(models))
    for k in ROWS:
        if k not in result[models[0]]["components"]:
            continue
        n = result[models[0]]["components"][k]["points"]
        print(f"| {k} | {n:,} | " + " | ".join(
            f"{100 * result[m]['components'][k]['as_noise']:.1f} / "
            f"{100 * result[m]['components'][k]['removed']:.1f}" for m in models) + " |")
    print("| guard suspect | | " + " | ".join(
        f"{result[m]['suspect']} / {result[m]['runs']}" for m in models) + " |")
    result["wall_s"] = time.perf_counter() - t0
    (a.out / "artefacts.json").write_text(json.dumps(result, indent=1))
    print(f"\n({result['wall_s']:.0f} s; {a.out / 'artefacts.json'})")


if __name__ == "__main__":
    main()
