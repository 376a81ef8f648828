"""Deformation between two epochs at its true size, against truths no fitted model represents.

Part 1 (always): span and crown changes of 4 profiles x 3 deformations (+ the horseshoe's
settlement and convergence), measured on 10 cm slabs (1 cm sampling, 1 mm noise) in repeated
draws: the largest error against the dense deformed lining, and the scatter against the reported
standard errors.

Part 2 (``--inspect``): the issue's tunnel, end to end with the CLI: a 10 m horseshoe (crown
semicircle r 3 m 1.5 m above the floor, walls r 6 m), 1 cm spacing, 1 mm noise; in the second
epoch the crown settles 10 mm and each wall moves 4 mm in (truth d_crown -10, d_span -8 mm).
``tunnelclean inspect`` of both epochs into one runs folder (default model, no option beyond
--tunnel / --epoch), and for contrast sections of each epoch in its own frame.

    python benchmarks/bench_epochs.py [--repeats 6] [--inspect] [--out out/bench_epochs]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tunnelclean.geometry.extremes import measure_span_crown
from tunnelclean.synth.deformed import deformed_profile, ring_points, tunnel_points

CASES = [(k, d, s) for k in ("circle", "horseshoe", "multicentre", "box")
         for d, s in (("ellipse", 0.010), ("crown_squeeze", 0.010), ("wall_bulge", 0.005))]
CASES.append(("horseshoe", "settle_converge", 0.010))


def part1(repeats: int) -> None:
    rng = np.random.default_rng(2026)
    print("| profile | deformation | truth d_crown (mm) | truth d_span (mm) | max err crown | "
          "max err span | scatter / SE crown | scatter / SE span |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for kind, de, size in CASES:
        before, after = deformed_profile(kind), deformed_profile(kind, de, size)
        rows = []
        for _ in range(repeats):
            a, b = (measure_span_crown(np.concatenate([ring_points(p, 0.01, 0.001, rng)
                                                       for _ in range(10)]))
                    for p in (before, after))
            rows.append((b.crown - a.crown, b.span - a.span, np.hypot(a.se_crown, b.se_crown),
                         np.hypot(a.se_span, b.se_span)))
        r = np.asarray(rows)
        tc, ts = after.crown - before.crown, after.span - before.span
        print(f"| {kind} | {de} | {1000 * tc:+.2f} | {1000 * ts:+.2f} | "
              f"{1000 * np.abs(r[:, 0] - tc).max():.2f} | {1000 * np.abs(r[:, 1] - ts).max():.2f} | "
              f"{np.std(r[:, 0], ddof=1) / np.mean(r[:, 2]):.2f} | "
              f"{np.std(r[:, 1], ddof=1) / np.mean(r[:, 3]):.2f} |")


def _cli(*args) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("tunnelclean")
    return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True)


def part2(out: Path) -> None:
    from tunnelclean.io import PointCloud, write
    import pyarrow.parquet as pq

    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(7)
    scans = []
    for k, (de, size) in enumerate((("none", 0.0), ("settle_converge", 0.010))):
        xyz, lining = tunnel_points(deformed_profile("horseshoe", de, size), 10.0, 0.01, 0.001,
                                    rng, floor=True)
        cls = np.where(lining, 64, 2).astype(np.uint8)   # truth, for the own-frame contrast only
        scans.append(write(out / f"hs_{k}.laz", PointCloud(xyz=xyz,
                                                         attributes={"classification": cls})))
    runs = out / "runs"
    import shutil

    shutil.rmtree(runs, ignore_errors=True)
    for scan, epoch in zip(scans, ("2026-01", "2026-06")):
        t0 = time.perf_counter()
        r = _cli("inspect", scan, "--tunnel", "hs", "--epoch", epoch, "--runs", runs, "--json")
        if r.returncode != 0:
            raise SystemExit(f"inspect failed: {r.stderr[-2000:]}")
        res = json.loads(r.stdout)
        print(f"inspect {epoch}: {time.perf_counter() - t0:.0f} s")
    cmp = res["comparison"]
    ch = pq.read_table(cmp["table"]).to_pandas()
    def number(v):                       # the command's JSON gives "no value" as null
        return float("nan") if v is None else float(v)

    print(f"\ninspect, one frame: fit {cmp['fit']}, {len(ch)} stations, median d_crown "
          f"{number(cmp['median_d_crown_mm']):+.2f} mm, median d_span "
          f"{number(cmp['median_d_span_mm']):+.2f} mm "
          f"(d_crown {1000 * ch.d_crown.min():+.2f}..{1000 * ch.d_crown.max():+.2f}, d_span "
          f"{1000 * ch.d_span.min():+.2f}..{1000 * ch.d_span.max():+.2f}), {cmp['alerts']} alerts")
    for label, extra in (("own frames", []), ("first epoch's frame", [
            "--centreline", out / "own0" / "centreline.json"])):
        for k, scan in enumerate(scans):
            if label != "own frames" and k == 0:
                continue
            d = out / (f"own{k}" if label == "own frames" else "ref1")
            r = _cli("sections", scan, "--out", d, "--lining-only", "--overwrite", *extra)
            if r.returncode != 0:
                raise SystemExit(f"sections failed: {r.stderr[-2000:]}")
        new = out / ("own1" if label == "own frames" else "ref1") / "sections.parquet"
        cmp_dir = out / ("cmp-own" if label == "own frames" else "cmp-ref")
        r = _cli("compare", out / "own0" / "sections.parquet", new, "--out", cmp_dir)
        print(f"sections + compare, {label}: "
              + (r.stderr.strip().splitlines()[-1][:200] if r.returncode else
                 _medians(cmp_dir / "epoch_change.parquet")))


def _medians(path: Path) -> str:
    import pyarrow.parquet as pq

    ch = pq.read_table(path).to_pandas()
    return (f"median d_crown {1000 * ch.d_crown.median():+.2f} mm, median d_span "
            f"{1000 * ch.d_span.median():+.2f} mm over {len(ch)} stations")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=6)
    ap.add_argument("--inspect", action="store_true", help="part 2: two inspections end to end")
    ap.add_argument("--out", type=Path, default=Path("out/bench_epochs"))
    a = ap.parse_args()
    part1(a.repeats)
    if a.inspect:
        part2(a.out)


if __name__ == "__main__":
    main()
