"""Bounded-memory denoising of large clouds: a 30 M-point synthetic LAZ and a 1 km curved tunnel,
streamed (stream=yes), each run in its own process so its peak RSS is its own.

    .venv/bin/python benchmarks/bench_scale.py [--points 30e6] [--km 1.0] [--model wuxi]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

RUN = r"""
import json, resource, sys, time
from tunnelclean.denoise import denoise
from tunnelclean_schemas.denoise import DenoiseParams
t0 = time.perf_counter()
s = denoise(DenoiseParams(input=sys.argv[1], out=sys.argv[2], model=sys.argv[3], stream=sys.argv[4],
                          overwrite=True, chunk_size=2_000_000))
print(json.dumps({"wall": time.perf_counter() - t0, "points": s["points"], "voxels": s["voxels"],
                  "tiles": len(s["tiles"]), "curved": s["axis"]["curved"], "length": s["axis"]["length"],
                  "timings": s["timings_s"],
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def make(path: Path, preset: str, overrides: dict) -> None:
    from tunnelclean_schemas.synth import apply_overrides, load_preset
    from tunnelclean.io import PointCloud, write
    from tunnelclean.synth import generate

    t = generate(apply_overrides(load_preset(preset), overrides), 5)
    write(path, PointCloud(xyz=t.xyz, attributes={"classification": t.classification}), scale=0.001)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=float, default=30e6)
    ap.add_argument("--km", type=float, default=1.0)
    ap.add_argument("--model", default="wuxi")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "tunnelclean-bench")
    ap.add_argument("--only", choices=["big", "curved"], help="run only that cloud")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    big = args.work / f"big_{int(args.points / 1e6)}M.laz"
    if not big.exists():
        # wuxi preset at 1 cm, uniform density: about 0.22 M points per metre
        make(big, "wuxi", {"length": args.points / 221_000, "resolution": 0.01,
                           "density.mode": "uniform", "pose.offset": [512000.0, 5402000.0, 80.0]})
    curved = args.work / f"curved_{args.km:g}km.laz"
    if not curved.exists():
        make(curved, "wuxi", {"length": 1000 * args.km, "resolution": 0.04, "density.mode": "uniform",
                              "alignment.horizontal_radius": 600.0, "alignment.grade": 0.015,
                              "pose.offset": [512000.0, 5402000.0, 80.0]})
    rows = []
    runs = [(big, "yes"), (big, "no"), (curved, "yes")]
    for path, mode in [r for r in runs if args.only in (None, r[0].stem.split("_")[0])]:
        r = subprocess.run([sys.executable, "-c", RUN, str(path), str(args.work / "out"), args.model,
                            mode], capture_output=True, text=True, check=True)
        res = json.loads(r.stdout.strip().splitlines()[-1])
        rows.append((path.name, mode, res))
    print("| cloud | streamed | points | tiles | axis | wall (s) | M points/s | peak RSS (MB) | "
          "input size (MB) |")
    print("|---|---|---:|---:|---|---:|---:|---:|---:|")
    for name, mode, r in rows:
        size = (args.work / name).stat().st_size / 2 ** 20
        axis = f"{'curved' if r['curved'] else 'straight'}, {r['length']:.0f} m"
        print(f"| {name} | {mode} | {r['points']:,} | {r['tiles']} | {axis} | {r['wall']:.1f} | "
              f"{r['points'] / r['wall'] / 1e6:.2f} | {r['peak_mb']:.0f} | {size:.0f} |")
    for name, mode, r in rows:
        print(f"{name} stream={mode}: " + json.dumps({k: round(v, 1) for k, v in r["timings"].items()}))


if __name__ == "__main__":
    main()
