"""The default model on tunnels outside the sizes it was trained on: synthetic tunnels of the
``any`` preset's kinds, scanned by its static TLS sensor, with the size pushed past the training
range, one sample each (seed 77, 10 m).

    .venv/bin/python benchmarks/bench_sizes.py [--model tunnel] [--out out/sizes] [--seed 77]

Prints per case: the training range, lining / pavement / noise / ancillary IoU, mIoU and the
guard's verdict. The clouds stay in --out for looking at (never committed).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: (name, any-preset variant, overrides, what training covered)
CASES = [
    ("box 22 m wide", "box", {"profile.half_width": 11.0, "profile.box_height": 7.0},
     "box half-width 2.5-8 m"),
    ("circle R 1.1 m", "utility", {"profile.scale": 0.4}, "circle radius from 1.4 m"),
    ("circle R 6 m", "metro-circle", {"profile.scale": 2.15},
     "metro circle radius up to 3.7 m"),
    ("horseshoe 12 m wide", "horseshoe-double-track", {"profile.scale": 1.45},
     "double-track horseshoe scale 0.9-1.4"),
]


def main():
    from tunnelclean.defaults import DEFAULT_MODEL

    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=DEFAULT_MODEL)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "sizes")
    ap.add_argument("--seed", type=int, default=77)
    ap.add_argument("--length", type=float, default=10.0)
    args = ap.parse_args()
    from tunnelclean.denoise import denoise
    from tunnelclean.io import read
    from tunnelclean.labels import get_scheme
    from tunnelclean.metrics import confusion, scores
    from tunnelclean.synth.generator import generate
    from tunnelclean.synth.writer import write_sample
    from tunnelclean_schemas.denoise import DenoiseParams
    from tunnelclean_schemas.synth import apply_overrides, load_preset

    preset = load_preset("any")
    variants = {v.name: v for v in preset.variants}
    tls = next(s for s in preset.sensors if s.name == "tls")
    rows = []
    for k, (name, variant, overrides, trained) in enumerate(CASES):
        stem = args.out / f"case{k}_{variant}"
        stem.parent.mkdir(parents=True, exist_ok=True)
        q = preset.with_variant(variants[variant], tls).model_copy(update={"length": args.length})
        q = apply_overrides(q, overrides)
        if not stem.with_suffix(".laz").exists():
            write_sample(stem, generate(q, np.random.default_rng([args.seed, k])), q, args.seed, k)
        s = denoise(DenoiseParams(input=stem.with_suffix(".laz"), out=args.out / f"out{k}",
                                  model=args.model, overwrite=True))
        scheme = get_scheme(s["scheme"])
        truth = scheme.codes_to_index(np.asarray(read(stem.with_suffix(".laz")).attributes["classification"]))
        pred = scheme.codes_to_index(np.asarray(
            read(args.out / f"out{k}" / s["outputs"]["labelled"]).attributes["classification"]))
        sc = scores(confusion(truth, pred, scheme.num_classes), list(scheme.classes))
        iou = sc["iou"]
        rows.append((name, trained, iou, sc["miou"], s["qa"]["status"], s["points"]))
        print(name, json.dumps({k2: round(v, 4) for k2, v in iou.items()}), round(sc["miou"], 4),
              s["qa"]["status"], flush=True)
    classes = list(rows[0][2])
    print(f"\nmodel {args.model}; one {args.length:g} m TLS sample per case, seed {args.seed}\n")
    print("| case | training covered | points | " + " | ".join(f"{c} IoU (%)" for c in classes) +
          " | mIoU (%) | guard |")
    print("|---|---|---:|" + "---:|" * (len(classes) + 1) + "---|")
    for name, trained, iou, miou, qa, n in rows:
        print(f"| {name} | {trained} | {n:,} | " + " | ".join(f"{100 * iou[c]:.1f}" for c in classes) +
              f" | {100 * miou:.1f} | {qa} |")


if __name__ == "__main__":
    main()
