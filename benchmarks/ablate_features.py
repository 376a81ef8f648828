"""Which input features the default model relies on: each one neutralised at inference.

    .venv/bin/python benchmarks/ablate_features.py [--model tunnel] [--data DIR] [--tiles 6]

A trained network is scored on labelled synthetic tiles (default: a generated set of unseen
seeds, 5000+, one per tunnel kind of the ``any`` preset) with every feature as trained, then with
one feature replaced by an uninformative constant: ``envelope`` (depth inside the section's outer
surface, m) set to its median over the tile's lining, ``scale`` (log section size) set to the
metro ring's, and the ``section`` frame replaced by metres (no scaling to one section size). The
drop in mIoU says how much of the model's accuracy comes from each. This is an inference-time
ablation (one training, no retraining per feature), so it measures reliance, not what a network
trained without the feature would reach.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def tiles_for(data: Path | None, n: int, work: Path):
    from tunnelclean.labels import get_scheme
    from tunnelclean.model.labelled_tiles import load_tile

    if data is None:
        import sys

        sys.path.insert(0, str(ROOT / "benchmarks"))
        from bench_generalise import make_sets

        sets = make_sets(work, 1, 12.0)
        files = [f for name, fs in sets.items() if name.startswith("family") for f in fs][:n]
    else:
        files = sorted(Path(data).glob("*.laz"))[:n]
    sch = get_scheme("full")
    return [load_tile(f, sch, 0.04, ["xyz"]) for f in files]


def score(model, cfg, tiles, device="cpu") -> float:
    from tunnelclean.metrics import confusion, scores
    from tunnelclean.model.predict import predict_tile

    cm = np.zeros((cfg.num_classes,) * 2, np.int64)
    for i, t in enumerate(tiles):
        p = predict_tile(model, t, cfg, device=device, seed=i)
        cm += confusion(t.labels, p.argmax(1), cfg.num_classes)
    return scores(cm, [str(c) for c in range(cfg.num_classes)])["miou"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="tunnel")
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--tiles", type=int, default=8)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "ablation")
    a = ap.parse_args()
    import tunnelclean.model.patches as data
    from tunnelclean_schemas.model import ModelConfig
    from tunnelclean.model.store import load_model

    model, rec = load_model(a.model)
    model.fuse_for_inference()
    cfg = ModelConfig.model_validate(rec["model"])
    tiles = tiles_for(a.data, a.tiles, a.out / "sets")
    real_envelope = data.section_envelope
    rows = []
    t0 = time.perf_counter()
    base = score(model, cfg, tiles)
    rows.append(("all features (as trained)", base))
    if "envelope" in cfg.features:
        def flat_envelope(xz, *args, **kw):
            depth, scale = real_envelope(xz, *args, **kw)
            return np.full_like(depth, np.median(depth)), scale

        data.section_envelope = flat_envelope
        rows.append(("envelope depth -> constant", score(model, cfg, tiles)))
        data.section_envelope = real_envelope
    if "scale" in cfg.features:
        # the scale feature is log(scale / ref): a metro ring's size for every section, but the
        # frame's scaling still needs the true scale, so only the feature channel is replaced
        orig = data.patch_features

        def patched(cfg_, xyz, extra, neigh0, stats=None, geometry=None):
            g = dict(geometry or {})
            g["scale"] = data.SECTION_REF
            return orig(cfg_, xyz, extra, neigh0, stats, g)

        data.patch_features = patched
        rows.append(("section scale -> metro ring", score(model, cfg, tiles)))
        data.patch_features = orig
    if cfg.frame == "section":
        metric = cfg.model_copy(update={"frame": "metric"})
        rows.append(("section frame -> metres", score(model, metric, tiles)))
    print(f"\nmodel {a.model}, {len(tiles)} synthetic tiles ({sum(len(t) for t in tiles):,} voxels), "
          f"{time.perf_counter() - t0:.0f} s\n")
    print("| input | mIoU (%) | change (points) |")
    print("|---|---:|---:|")
    for name, m in rows:
        print(f"| {name} | {100 * m:.2f} | {100 * (m - base):+.2f} |")


if __name__ == "__main__":
    main()
