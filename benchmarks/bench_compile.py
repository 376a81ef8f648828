"""torch.compile as a lever for inference: the default model's forward pass eager against compiled.

    .venv/bin/python benchmarks/bench_compile.py [--cloud ../shared/data/real/moshnet-1-1.laz]
        [--threads 2] [--repeats 5] [--batches 4]

Builds ``--batches`` batches of 4 slabs of the cloud's voxels (the patches denoise predicts),
then in each of ``--repeats`` rounds times the eager and the compiled model over them,
alternating, and prints min / median / max of the per-round speed-up and the largest output
difference. The first call of the compiled model is timed twice, each in its own process: with
an empty inductor cache (cold: what the first run on a machine pays) and with the cache the
first process left (warm: every later run). Compiling pays only where a run's network time
saved exceeds the warm first call.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
import numpy as np, torch
from tunnelclean.io import read
from tunnelclean.denoise.arrays import voxelize_tile
from tunnelclean.geometry.axis import axis_sample_step, fit_centreline
from tunnelclean.denoise.methods import MethodSpec, get_method
from tunnelclean.model.patches import collate, make_patch, make_tile, slab_starts
cloud, threads, repeats, nb = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
torch.set_num_threads(threads)
xyz = read(cloud).world
m = get_method(MethodSpec(method="randla", model="tunnel", device="cpu", stride=0.5, options="{}"))
cl = fit_centreline(xyz[::axis_sample_step(len(xyz))], "auto")
g = voxelize_tile(xyz, m.voxel, np.floor(xyz.min(0)))
tile = make_tile(cl.to_local(xyz[g.index]))
rng = np.random.default_rng(0)
starts = slab_starts(len(tile), m.cfg.num_points, 1.0)[: 4 * nb]
patches = [make_patch(tile, int(s), m.cfg, rng, train=False, workers=1) for s in starts]
batches = [collate(patches[i:i + 4]) for i in range(0, len(patches), 4)]
model = m.model
with torch.inference_mode():
    t0 = time.perf_counter(); compiled = torch.compile(model, dynamic=False); compiled(batches[0])
    first = time.perf_counter() - t0
    model(batches[0])
    eager_t, comp_t, diff = [], [], 0.0
    for _ in range(repeats):
        t0 = time.perf_counter(); ref = [model(b) for b in batches]; eager_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter(); out = [compiled(b) for b in batches]; comp_t.append(time.perf_counter() - t0)
        diff = max(diff, max(float((a - b).abs().max()) for a, b in zip(ref, out)))
print(json.dumps({"first": first, "eager": eager_t, "compiled": comp_t, "diff": diff,
                  "points": len(batches) * 4 * m.cfg.num_points}))
"""


def child(cache: str, *args) -> dict:
    env = dict(os.environ, TORCHINDUCTOR_CACHE_DIR=cache)
    r = subprocess.run([sys.executable, "-c", CHILD, *map(str, args)], capture_output=True,
                       text=True, cwd=ROOT, env=env)
    if r.returncode:
        raise SystemExit(r.stderr[-3000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def main():
    import numpy as np

    ap = argparse.ArgumentParser()
    ap.add_argument("--cloud", type=Path,
                    default=ROOT.parent / "shared" / "data" / "real" / "moshnet-1-1.laz")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batches", type=int, default=4)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        cold = child(cache, args.cloud, args.threads, args.repeats, args.batches)
        warm = child(cache, args.cloud, args.threads, args.repeats, args.batches)
    ratios = [e / c for r in (cold, warm) for e, c in zip(r["eager"], r["compiled"])]
    eager = float(np.median(cold["eager"] + warm["eager"]))
    comp = float(np.median(cold["compiled"] + warm["compiled"]))
    n = cold["points"]
    print(f"default model, {args.threads} thread(s), {n:,} voxels per round ({args.batches} batches "
          f"of 4 slabs), {2 * args.repeats} rounds in two processes\n")
    print("| eager, median (s) | compiled, median (s) | speed-up min / median / max | max output diff "
          "| first compiled call, cold cache (s) | warm cache (s) |")
    print("|---:|---:|---:|---:|---:|---:|")
    print(f"| {eager:.2f} | {comp:.2f} | {min(ratios):.2f} / {float(np.median(ratios)):.2f} / "
          f"{max(ratios):.2f} | {max(cold['diff'], warm['diff']):.1e} | {cold['first']:.1f} | "
          f"{warm['first']:.1f} |")
    saved = (eager - comp) / n
    if saved <= 0:
        print("\ncompiled is no faster here: compiling never pays")
        return
    print(f"\nnetwork time saved per voxel prediction: {1e6 * saved:.1f} us; the warm first call "
          f"is repaid after {warm['first'] / saved / 1e6:.2f} M voxel predictions "
          "(denoise predicts each voxel twice)")


if __name__ == "__main__":
    main()
