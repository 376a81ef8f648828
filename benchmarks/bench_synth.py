"""Synthetic generator speed on one core: points per second at 5, 40 and 200 m.

    .venv/bin/python benchmarks/bench_synth.py [--presets dpt wuxi] [--lengths 5 40 200]

Prints a Markdown table. Generation only (writing LAZ is I/O, measured separately in the
last column). The method's own generator, per the issue, made 134 k points/s at 5 m and
17.8 k points/s at 40 m on this machine with the dpt settings.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from tunnelclean.synth import generate, sample_seed, write_sample  # noqa: E402
from tunnelclean_schemas.synth import apply_overrides, load_preset  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["dpt", "wuxi"])
    ap.add_argument("--lengths", nargs="+", type=float, default=[5.0, 40.0, 200.0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    generate(apply_overrides(load_preset("dpt"), {"length": 2.0}), 0)  # warm imports and caches
    rows = []
    for preset in args.presets:
        for length in args.lengths:
            params = apply_overrides(load_preset(preset), {"length": length})
            reps = args.repeats if length <= 40 else 1
            best, npts = float("inf"), 0
            for r in range(reps):
                t0 = time.perf_counter()
                tunnel = generate(params, sample_seed(0, r))
                dt = time.perf_counter() - t0
                if dt < best:
                    best, npts, keep = dt, len(tunnel), tunnel
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                write_sample(Path(d) / "s", keep, params, 0, 0)
                wdt = time.perf_counter() - t0
            rows.append((preset, length, npts, best, npts / best, npts / wdt))
            del keep
    print("| preset | length (m) | points | generate (s) | generate (M pts/s) | write LAZ (M pts/s) |")
    print("|---|---:|---:|---:|---:|---:|")
    for preset, length, npts, dt, rate, wrate in rows:
        print(f"| {preset} | {length:g} | {npts:,} | {dt:.2f} | {rate / 1e6:.2f} | {wrate / 1e6:.2f} |")


if __name__ == "__main__":
    main()
