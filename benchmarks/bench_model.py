"""Our RandLA-Net against Open3D-ML's RandLANet at the method's configuration, same machine,
same batch, same weights (copied) and float32: training step time and inference throughput.

    .venv/bin/python benchmarks/bench_model.py [--points 40960 16384] [--repeats 3]

Prints a Markdown table and the largest output difference between the two networks.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))

from open3d_ml_randlanet import copy_weights, load_open3d_randlanet  # noqa: E402
from tunnelclean_schemas.model import model_preset  # noqa: E402
from tunnelclean.model.data import collate, make_tile, make_patch  # noqa: E402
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


def timeit(fn, repeats):
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", nargs="+", type=int, default=[16384, 40960])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    O3D, src = load_open3d_randlanet()
    rows = []
    for n in args.points:
        cfg = model_preset("paper", num_classes=3, num_points=n)
        torch.manual_seed(0)
        theirs = O3D(num_layers=5, dim_output=[16, 64, 128, 256, 512], sub_sampling_ratio=[4, 4, 4, 4, 2],
                     num_classes=3, in_channels=3, num_neighbors=16, num_points=n)
        ours = RandLANet(cfg)
        copy_weights(theirs, ours)
        batch = batch_for(n, args.batch, cfg)
        inp = o3d_inputs(batch, args.batch)
        labels = torch.randint(0, 3, (args.batch, n))
        theirs.eval()
        ours.eval()
        with torch.no_grad():
            diff = (theirs(inp) - ours(batch)).abs().max().item()
        res = {"n": n, "params_o3d": count_parameters(theirs), "params_ours": count_parameters(ours),
               "diff": diff}
        for name, model, x in (("o3d", theirs, inp), ("ours", ours, batch)):
            opt = torch.optim.Adam(model.parameters(), lr=0.01)

            def step():
                model.train()
                out = model(x)
                loss = F.cross_entropy(out.reshape(-1, 3), labels.reshape(-1))
                opt.zero_grad()
                loss.backward()
                opt.step()

            def infer():
                model.eval()
                with torch.inference_mode():
                    model(x)

            res[f"train_{name}"] = timeit(step, args.repeats)
            res[f"infer_{name}"] = timeit(infer, args.repeats)
        fused = RandLANet(cfg)
        fused.load_state_dict(ours.state_dict())
        fused.eval().fuse_for_inference()

        def infer_fused():
            with torch.inference_mode():
                fused(batch)

        res["infer_fused"] = timeit(infer_fused, args.repeats)
        rows.append(res)
    print(f"Open3D-ML RandLANet source: {src}; torch {torch.__version__}, {args.threads} threads, "
          f"batch {args.batch}, float32, paper configuration (5 layers 16-64-128-256-512, 4-4-4-4-2, K=16)")
    print("| points / sample | parameters (O3D / ours) | max output diff | train step O3D (s) | "
          "train step ours (s) | speed-up | inference O3D (s) | inference ours (s) | ours fused (s) | "
          "speed-up (fused) | ours (k pts/s) |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        pts = args.batch * r["n"]
        print(f"| {r['n']:,} | {r['params_o3d']:,} / {r['params_ours']:,} | {r['diff']:.1e} | "
              f"{r['train_o3d']:.2f} | {r['train_ours']:.2f} | {r['train_o3d'] / r['train_ours']:.2f}x | "
              f"{r['infer_o3d']:.2f} | {r['infer_ours']:.2f} | {r['infer_fused']:.2f} | "
              f"{r['infer_o3d'] / r['infer_fused']:.2f}x | {pts / r['infer_fused'] / 1e3:.0f} |")


if __name__ == "__main__":
    main()
