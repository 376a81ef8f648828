"""Two epochs of a real rough lining: a settlement the fits cannot represent, imposed on a scan.

The scan (ringo by default: the real double-track railway horseshoe, rough by 5-15 cm) is the
first epoch; the second is a copy whose crown settled: every point above the springline moved
down by ``--settle`` x sin(phi), phi the angle about the section's springline centre (zero at the
springlines, the full settlement at the apex). Truth: d_crown = -settle at the apex, d_span 0.
Both epochs go through ``tunnelclean inspect --engine local`` into one runs folder (the default
model, the second epoch in the first's frame, span and crown where the first measured them when
its own extreme lies further than 0.25 m), and the comparison is printed.

Then, on the same labelled clouds and stations, the choice of where a later epoch measures span
and crown: at its own extremes, at the first epoch's positions throughout, or (the product's
rule) its own unless further than 0.25 m from the first's. Changes in mm against the truth.

    python benchmarks/bench_epochs_real.py [--scan ../shared/data/real/ringo.laz] [--settle 0.005]
        [--spacing 2] [--out out/bench_epochs_real]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def settled_copy(src: Path, dst: Path, settle: float) -> None:
    import laspy

    las = laspy.read(src)
    x, z = np.asarray(las.x), np.asarray(las.z)
    xc = 0.5 * (np.percentile(x, 1) + np.percentile(x, 99))
    half = 0.5 * (np.percentile(x, 99) - np.percentile(x, 1))
    zs = np.percentile(z, 99.5) - half                  # the springline: a semicircular crown
    phi = np.arctan2(z - zs, x - xc)
    up = (z > zs) & (phi > 0) & (phi < np.pi)
    las.z = z + np.where(up, -settle * np.sin(phi), 0.0)
    las.write(dst)
    print(f"settled copy: {up.mean():.1%} of the points moved (springline z {zs:.2f} m, "
          f"centre x {xc:.2f} m)")


def inspect(scan: Path, epoch: str, runs: Path, spacing: float) -> dict:
    exe = Path(sys.executable).with_name("tunnelclean")
    t0 = time.perf_counter()
    r = subprocess.run([str(exe), "inspect", str(scan), "--tunnel", "t", "--epoch", epoch,
                        "--runs", str(runs), "--engine", "local", "--section-spacing",
                        str(spacing), "--json"], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"inspect {epoch} failed: {r.stderr[-2000:]}")
    print(f"inspect {epoch}: {time.perf_counter() - t0:.0f} s")
    return json.loads(r.stdout)


def _mm(v) -> str:
    v = 1000 * np.asarray(v, float)
    v = v[np.isfinite(v)]
    if not len(v):
        return "none"
    q = np.percentile(v, [0, 10, 50, 90, 100])
    return (f"n {len(v)}: median {q[2]:+.2f}, p10 {q[1]:+.2f}, p90 {q[3]:+.2f}, "
            f"min {q[0]:+.2f}, max {q[4]:+.2f}")


def positions(runs: Path, spacing: float, settle: float) -> None:
    """Own extremes, fixed first-epoch positions, and the product's rule, on the same slabs."""
    from tunnelclean.geometry.extremes import (MEASURE_TOLERANCE, WALL_DEGREE, local_value,
                                               measure_span_crown)
    from tunnelclean.geometry.frame import load_alignment
    from tunnelclean.geometry.sections import slice_sections
    from tunnelclean.io import read

    cl = load_alignment(runs / "t" / "reference" / "centreline.json")
    slabs = {}
    for ep in ("a", "b"):
        clean = next((runs / "t" / ep).glob("*/*.clean.laz"))
        c = read(clean)
        xyz = c.world[c.attributes["classification"] == 64]
        st = np.arange(np.ceil(cl.s[0] / spacing) * spacing, cl.s[-1], spacing)
        slabs[ep] = slice_sections(xyz, cl, chainages=st, thickness=0.1, min_points=20)
    rows = []
    for sa, sb in zip(slabs["a"], slabs["b"]):
        a = measure_span_crown(sa.xy)
        at = (a.crown_x, a.span_y_left, a.span_y_right)
        own, rule = measure_span_crown(sb.xy), measure_span_crown(sb.xy, at=at)
        # fixed throughout: the same local fits evaluated at the first epoch's positions
        x, y = sb.xy[:, 0], sb.xy[:, 1]
        fixed_span = fixed_crown = np.nan
        if np.isfinite(at).all() and len(x) >= 36:
            lo, hi = np.percentile(x, [1, 99])
            ylo, yhi = np.percentile(y, [1, 99])
            w = float(np.clip(0.08 * (hi - lo), 0.25, 0.75))
            mid_x, mid_y = 0.5 * (lo + hi), 0.5 * (ylo + yhi)
            roof = y > mid_y
            c = local_value(x[roof], y[roof], at[0], w, near=0.5 * w)
            ends = []
            for sign, lv in ((1.0, at[2]), (-1.0, at[1])):
                side = sign * (x - mid_x) > 0.25 * (hi - lo)
                ends.append(local_value(y[side], sign * x[side], lv, w, degree=WALL_DEGREE,
                                        near=0.5 * w))
            fixed_crown = np.nan if c is None else c[0]
            fixed_span = np.nan if None in ends else ends[0][0] + ends[1][0]
        moved = np.fmax(abs(own.span_y_left - a.span_y_left),
                        abs(own.span_y_right - a.span_y_right))      # NaN where none
        rows.append((a.span, a.crown, own.span, own.crown, fixed_span, fixed_crown, rule.span,
                     rule.crown, moved, rule.at_reference))
    r = np.array(rows, dtype=float)
    print(f"\nwhere a later epoch measures (the same {len(r)} stations of both labelled clouds; "
          f"truth d_span 0, d_crown {-1000 * settle:+.1f} mm at the apex):")
    for name, k in (("own extremes", 2), ("first epoch's positions", 4),
                    (f"own unless > {MEASURE_TOLERANCE} m away (the product)", 6)):
        print(f"  {name}:\n    d_span  {_mm(r[:, k] - r[:, 0])}\n"
              f"    d_crown {_mm(r[:, k + 1] - r[:, 1])}")
    print(f"  wall levels moved more than {MEASURE_TOLERANCE} m (own extremes): "
          f"{int(np.sum(r[:, 8] > MEASURE_TOLERANCE))} stations; stations where the rule "
          f"measured at one of the first epoch's positions (own extreme too far, or not found): "
          f"{int(np.nansum(r[:, 9]))}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scan", type=Path, default=REPO.parent / "shared/data/real/ringo.laz")
    ap.add_argument("--settle", type=float, default=0.005)
    ap.add_argument("--spacing", type=float, default=2.0)
    ap.add_argument("--out", type=Path, default=Path("out/bench_epochs_real"))
    a = ap.parse_args()
    if not a.scan.is_file():
        raise SystemExit(f"{a.scan}: no such scan (see ../shared/data/real/README.md)")
    a.out.mkdir(parents=True, exist_ok=True)
    runs = a.out / "runs"
    if runs.exists():
        import shutil

        shutil.rmtree(runs)
    settled = a.out / f"{a.scan.stem}-settled.laz"
    settled_copy(a.scan, settled, a.settle)
    inspect(a.scan, "a", runs, a.spacing)
    cmp = inspect(settled, "b", runs, a.spacing)["comparison"]
    import pandas as pd

    ch = pd.read_parquet(cmp["table"])
    print(f"\ninspect, second epoch against the first: {cmp['stations']} stations, "
          f"{cmp['alerts']} alert(s), span or crown not compared at "
          f"{cmp.get('span_crown_not_compared', 0)}")
    print(f"  d_crown {_mm(ch.d_crown)}\n  d_span  {_mm(ch.d_span)}")
    for _, row in ch[ch.alert].iterrows():
        print(f"  alert at {row.station:.1f} m: {row.reason}; d_span "
              f"{1000 * row.d_span:+.1f} mm, d_crown {1000 * row.d_crown:+.1f} mm "
              f"(se {1000 * row.se_d_crown:.1f})")
    angles(Path(cmp["table"]).parent / "angle_change.parquet")
    positions(runs, a.spacing, a.settle)


def angles(path: Path, threshold: float = 0.005, sigma: float = 3.0) -> None:
    """The per-degree alerts: inside 45-135 degrees (the settled crown; the truth there is the
    settlement's radial part, at most the settlement) and elsewhere (the truth there is under
    the threshold: every alert is false), by rule: every degree that passes the threshold and
    sigma; only where both epochs hold alike numbers of points in it (``compared``); and with a
    neighbouring degree passing too (the product's ``alert``). An alert beyond 10 mm is false
    anywhere."""
    import pandas as pd

    d = pd.read_parquet(path)
    crown = d.angle_deg.between(45, 135)
    big = (d.change.abs() > threshold) & (d.change.abs() > sigma * d.se_change)
    print(f"\nper-degree change ({len(d):,} station-degrees; truth: the settlement's radial part, "
          "5 mm at most, inside 45-135 degrees):")
    for name, alert in (("every degree", big), ("both epochs alike", big & d.compared),
                        ("and a neighbour (the product)", d.alert)):
        far = alert & (d.change.abs() > 0.01)
        largest = f"{1000 * d.change[alert].abs().max():.0f} mm" if alert.any() else "none"
        print(f"  {name}: {int(alert.sum())} alerts, {int((alert & crown).sum())} in 45-135 deg "
              f"(median {1000 * d.change[alert & crown].median():+.1f} mm), "
              f"{int((alert & ~crown).sum())} elsewhere; {int(far.sum())} beyond 10 mm (false "
              f"wherever they are), the largest {largest}")


if __name__ == "__main__":
    main()
