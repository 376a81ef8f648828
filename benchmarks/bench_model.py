"""Our RandLA-Net against Open3D-ML's RandLANet at the method's configuration, same machine,
same batch, same weights (copied) and float32: training step time and inference throughput.

    .venv/bin/python benchmarks/bench_model.py [--points 16384 40960] [--repeats 5] [--threads 1 2]

The two networks run alternately within each round (so load changes hit both alike); prints a
Markdown table with min / median / max of the per-round speed ratio, and the largest output
difference between the two networks. Run it on a quiet machine.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))

from open3d_ml_randlanet import copy_weights, load_open3d_randlanet  # noqa: E402
from tunnelclean_schemas.model import model_preset  # noqa: E402
from tunnelclean.model.patches import collate, make_tile, make_patch  # noqa: E402
from tunnelclean.model.randlanet import RandLANet, count_parameters  # noqa: E402


def batch_for(n: int, b: int, cfg, seed=0):
    rng = np.random.default_rng(seed)
    m = 3 * n
    s = rng.random(m) * 3.0
    th = rng.random(m) * 2 * np.pi
    r = np.where(rng.random(m) < 0.7, 2.75, rng.uniform(1.5, 2.6, m))
    tile = make_tile(np.c_[s, r * np.cos(th), r * np.sin(th)], (r < 2.7).astype(int) + 0)
    return collate([make_patch(tile, int(rng.integers(0, m - n)), cfg, rng, train=False)
                    for _ in range(b)])


def o3d_inputs(batch, b):
    """The same per-layer arrays in Open3D-ML's layout (indices per sample, not offset)."""
    out = {"features": batch["features"], "coords": batch["xyz"], "neighbor_indices": [],
           "sub_idx": [], "interp_idx": []}
    for i in range(len(batch["xyz"])):
        n_i = batch["xyz"][i].shape[1]
        n_next = batch["pool"][i].shape[1]
        off = (torch.arange(b) * n_i)[:, None, None]
        out["neighbor_indices"].append(batch["neigh"][i] - off)
        out["sub_idx"].append(batch["pool"][i] - off)
        out["interp_idx"].append((batch["up"][i] - (torch.arange(b) * n_next)[:, None])[..., None])
    return out


def alternate(fns: dict, repeats: int) -> dict[str, list[float]]:
    """Each function once as warm-up, then ``repeats`` rounds that run every function in turn
    (so a change of load hits both networks alike); per function, its time in every round."""
    for fn in fns.values():
        fn()
    ts = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            ts[k].append(time.perf_counter() - t0)
    return ts


def spread(a, b) -> str:
    """min / median / max of the per-round ratio a / b."""
    r = np.asarray(a) / np.asarray(b)
    return f"{r.min():.2f} / {np.median(r):.2f} / {r.max():.2f}"


def bench(n: int, b: int, threads: int, repeats: int, O3D) -> dict:
    torch.set_num_threads(threads)
    cfg = model_preset("paper", num_classes=3, num_points=n)
    torch.manual_seed(0)
    theirs = O3D(num_layers=5, dim_output=[16, 64, 128, 256, 512], sub_sampling_ratio=[4, 4, 4, 4, 2],
                 num_classes=3, in_channels=3, num_neighbors=16, num_points=n)
    ours = RandLANet(cfg)
    copy_weights(theirs, ours)
    batch = batch_for(n, b, cfg)
    inp = o3d_inputs(batch, b)
    labels = torch.randint(0, 3, (b, n))
    theirs.eval()
    ours.eval()
    with torch.no_grad():
        diff = (theirs(inp) - ours(batch)).abs().max().item()
    fused = RandLANet(cfg)
    fused.load_state_dict(ours.state_dict())
    fused.eval().fuse_for_inference()

    def stepper(model, x):
        opt = torch.optim.Adam(model.parameters(), lr=0.01)

        def step():
            model.train()
            loss = F.cross_entropy(model(x).reshape(-1, 3), labels.reshape(-1))
            opt.zero_grad()
            loss.backward()
            opt.step()
        return step

    def inferer(model, x):
        def infer():
            model.eval()
            with torch.inference_mode():
                model(x)
        return infer

    train = alternate({"o3d": stepper(theirs, inp), "ours": stepper(ours, batch)}, repeats)
    infer = alternate({"o3d": inferer(theirs, inp), "ours": inferer(ours, batch),
                       "fused": inferer(fused, batch)}, repeats)
    return {"n": n, "threads": threads, "params_o3d": count_parameters(theirs),
            "params_ours": count_parameters(ours), "diff": diff, "train": train, "infer": infer}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", nargs="+", type=int, default=[16384])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    args = ap.parse_args()
    if args.repeats < 5:
        print(f"note: {args.repeats} repeats; figures for the README need at least 5")
    O3D, src = load_open3d_randlanet()
    rows = [bench(n, args.batch, t, args.repeats, O3D) for t in args.threads for n in args.points]
    print(f"Open3D-ML RandLANet source: {src}; torch {torch.__version__}, batch {args.batch}, float32, "
          f"paper configuration (5 layers 16-64-128-256-512, 4-4-4-4-2, K=16); {args.repeats} "
          "rounds, the networks alternating within each round; ratios are O3D time / ours per round")
    print("| points / sample | threads | parameters (O3D / ours) | max output diff | train step O3D, "
          "median (s) | ours, median (s) | train speed-up min / median / max | inference O3D, "
          "median (s) | ours fused, median (s) | inference speed-up (fused) min / median / max |")
    print("|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        tr, inf = r["train"], r["infer"]
        print(f"| {r['n']:,} | {r['threads']} | {r['params_o3d']:,} / {r['params_ours']:,} | "
              f"{r['diff']:.1e} | {np.median(tr['o3d']):.2f} | {np.median(tr['ours']):.2f} | "
              f"{spread(tr['o3d'], tr['ours'])} | {np.median(inf['o3d']):.2f} | "
              f"{np.median(inf['fused']):.2f} | {spread(inf['o3d'], inf['fused'])} |")


if __name__ == "__main__":
    main()
