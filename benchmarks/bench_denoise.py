"""End-to-end denoise throughput against open3d's SOR filter, on the same cloud, in one run.

    .venv/bin/python benchmarks/bench_denoise.py [--points 10e6] [--model dpt]

The cloud is photogrammetry-like: a synthetic road tunnel sampled at 1 cm with colour (LAZ,
point format 7). "End to end" is read to write: ingest, voxel, axis, tiles, inference, merge,
labelled + clean + noise LAZ outputs. SOR (K=10, sigma=1) is timed on the filter alone (after
reading) and with reading and writing its kept points, so both columns are comparable.
"""
from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

import numpy as np


def make_cloud(path: Path, points: float) -> int:
    from tunnelclean_schemas.synth import apply_overrides, load_preset
    from tunnelclean.io import PointCloud, write
    from tunnelclean.synth import generate

    per_m = 139_000                                   # dpt preset at 1 cm: about 139 k points/m
    p = apply_overrides(load_preset("dpt"), {"length": points / per_m, "resolution": 0.01,
                                             "pose.offset": [512000.0, 5402000.0, 120.0]})
    t = generate(p, 3)
    rng = np.random.default_rng(0)
    base = np.where(t.classification[:, None] == 2, [90, 90, 95], [170, 165, 150]).astype(float)
    rgb = np.clip(base + rng.normal(0, 12, (len(t), 3)), 0, 255) * 257
    attrs = {"red": rgb[:, 0].astype(np.uint16), "green": rgb[:, 1].astype(np.uint16),
             "blue": rgb[:, 2].astype(np.uint16), "classification": t.classification}
    write(path, PointCloud(xyz=t.xyz, attributes=attrs), scale=0.001)
    return len(t)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=float, default=10e6)
    ap.add_argument("--model", default="dpt")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "tunnelclean-bench")
    ap.add_argument("--stride", type=float, default=0.5)
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    cloud = args.work / f"photo_{int(args.points / 1e6)}M.laz"
    if not cloud.exists():
        make_cloud(cloud, args.points)
    import laspy

    n = laspy.open(cloud).header.point_count
    from tunnelclean_schemas.denoise import DenoiseParams
    from tunnelclean.denoise import denoise

    t0 = time.perf_counter()
    s = denoise(DenoiseParams(input=cloud, out=args.work / "out", model=args.model, overwrite=True,
                              stride=args.stride))
    ours = time.perf_counter() - t0
    import open3d as o3d

    from tunnelclean.io import read, write

    t0 = time.perf_counter()
    c = read(cloud)
    t_read = time.perf_counter() - t0
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(c.xyz - c.xyz.mean(axis=0))
    t0 = time.perf_counter()
    _, idx = pcd.remove_statistical_outlier(nb_neighbors=10, std_ratio=1.0)
    t_sor = time.perf_counter() - t0
    t0 = time.perf_counter()
    write(args.work / "sor_kept.laz", c.subset(np.asarray(idx)))
    t_write = time.perf_counter() - t0
    sor_e2e = t_read + t_sor + t_write
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"cloud: {cloud.name}, {n:,} points, model {args.model}, voxel {s['voxel']} m, "
          f"{s['voxels']:,} voxels, {len(s['tiles'])} tiles, slab stride {args.stride}")
    print("stage times (s): " + json.dumps({k: round(v, 2) for k, v in s["timings_s"].items()}))
    print("| method | time (s) | M points/s | vs SOR filter alone | vs SOR read+filter+write |")
    print("|---|---:|---:|---:|---:|")
    print(f"| tunnelclean denoise, end to end (read to 3 LAZ outputs) | {ours:.1f} | {n / ours / 1e6:.2f} "
          f"| {t_sor / ours:.2f}x | {sor_e2e / ours:.2f}x |")
    print(f"| open3d SOR K=10 sigma=1, filter only | {t_sor:.1f} | {n / t_sor / 1e6:.2f} | 1.00x | |")
    print(f"| open3d SOR, read + filter + write kept | {sor_e2e:.1f} | {n / sor_e2e / 1e6:.2f} | | 1.00x |")
    print(f"peak RSS of this process: {peak:.0f} MB (denoise alone: {s['peak_rss_mb']:.0f} MB)")


if __name__ == "__main__":
    main()
