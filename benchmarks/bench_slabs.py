"""What the faster slab setting costs in accuracy: half-stride voting (the default) against
``--slabs centre --stride 0.75`` (each voxel predicted once, from the slab it is central in), with
the default model, on the real metro TLS scan and the synthetic test sets of bench_generalise.

    .venv/bin/python benchmarks/bench_slabs.py [--model tunnel] [--n 2] [--out out/generalise]

Prints per setting: moshnet-1-1 OA / mIoU (lining = classification 1..6 against the rest; skipped
when ../shared is absent), its segment-stage time, and the mIoU of all synthetic test tunnels
pooled (the model's scheme; the sets are made by bench_generalise.make_sets when missing).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
SETTINGS = [("vote", 0.5), ("centre", 0.75)]


def main():
    from tunnelclean.defaults import DEFAULT_MODEL

    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=DEFAULT_MODEL)
    ap.add_argument("--n", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "generalise")
    args = ap.parse_args()
    from bench_generalise import make_sets
    from tunnelclean.denoise import denoise
    from tunnelclean.io import read
    from tunnelclean.labels import get_scheme
    from tunnelclean.metrics import confusion, scores
    from tunnelclean_schemas.denoise import DenoiseParams

    files = [f for fs in make_sets(args.out / "sets", args.n, 12.0).values() for f in fs]
    real = ROOT.parent / "shared" / "data" / "real" / "moshnet-1-1.laz"
    work = args.out / "slabs"
    rows = []
    for slabs, stride in SETTINGS:
        kw = dict(model=args.model, overwrite=True, stride=stride, slabs=slabs)
        row = [f"`--slabs {slabs} --stride {stride:g}`"]
        if real.exists():
            s = denoise(DenoiseParams(input=real, out=work / "real", **kw))
            pred = read(work / "real" / s["outputs"]["labelled"]).attributes["classification"] == 64
            truth = read(real).attributes["classification"] > 0
            sc = scores(confusion(truth.astype(int), pred.astype(int), 2))
            row += [f"{100 * sc['oa']:.2f} / {100 * sc['miou']:.2f}", f"{s['timings_s']['voxel'] + s['timings_s']['inference']:.2f}"]
        else:
            row += ["(no ../shared)", ""]
        cm = None
        for f in files:
            s = denoise(DenoiseParams(input=f, out=work / "synth", **kw))
            scheme = get_scheme(s["scheme"])
            pr = scheme.codes_to_index(read(work / "synth" / s["outputs"]["labelled"]).attributes["classification"])
            tr = scheme.codes_to_index(read(f).attributes["classification"])
            c = confusion(tr, pr, scheme.num_classes)
            cm = c if cm is None else cm + c
        row.append(f"{100 * scores(cm)['miou']:.2f}")
        rows.append(row)
        print(" ".join(row), flush=True)
    print(f"\nmodel {args.model}; {len(files)} synthetic test tunnels pooled\n")
    print("| setting | moshnet-1-1 OA / mIoU (%) | moshnet segment stage (s) | synthetic mIoU, pooled (%) |")
    print("|---|---:|---:|---:|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
