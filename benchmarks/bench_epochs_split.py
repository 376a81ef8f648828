"""Repeatability on a real rough lining: two epochs made of two random halves of one labelled
scan (each point in one epoch only: the same surface sampled twice, as two scans sample it), with
no change, and with the second half's crown settled. What compare says about a tunnel that did not
move is its false-alert rate; the scatter of its changes against their SEs says whether the SEs
are honest.

    python benchmarks/bench_epochs_split.py [--scan ../shared/data/real/ringo.laz]
        [--settle 0,0.010] [--spacing 2] [--out out/bench_epochs_split]

The scan is labelled by the default model (denoise, about a minute) unless --labelled gives a
labelled cloud. The settlement: every point above the springline (ringo: z 2.18 m, centre x 1.90
m) moves down by settle x sin(phi), as in bench_epochs_real.py. Each epoch holds half the
points, so its SEs are about 1.4x a whole scan's.
"""
from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def robust_sd(z) -> float:
    z = np.asarray(z, dtype=float)
    z = z[np.isfinite(z)]
    return float(1.4826 * np.median(np.abs(z - np.median(z)))) if len(z) else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scan", type=Path, default=REPO.parent / "shared/data/real/ringo.laz")
    ap.add_argument("--labelled", type=Path, default=None)
    ap.add_argument("--settle", default="0,0.010")
    ap.add_argument("--spacing", type=float, default=2.0)
    ap.add_argument("--out", type=Path, default=Path("out/bench_epochs_split"))
    a = ap.parse_args()
    import pandas as pd

    from tunnelclean.io import PointCloud, read, write
    from tunnelclean.section_tables import compare_epochs, run_sections
    from tunnelclean_schemas.sections import CompareParams, SectionsParams

    a.out.mkdir(parents=True, exist_ok=True)
    labelled = a.labelled
    if labelled is None:
        from tunnelclean.denoise import denoise
        from tunnelclean_schemas.denoise import DenoiseParams

        labelled = a.out / "scan" / f"{a.scan.stem}.labelled.laz"
        if not labelled.is_file():
            denoise(DenoiseParams(input=a.scan, out=a.out / "scan", overwrite=True))
    c = read(labelled)
    xyz, cls = c.world, c.attributes["classification"]
    half = np.random.default_rng(0).random(len(xyz)) < 0.5
    print(f"{labelled.name}: {len(xyz):,} points, halves of {half.sum():,} and {(~half).sum():,}")
    for settle in (float(v) for v in a.settle.split(",")):
        root = a.out / f"settle-{1000 * settle:g}mm"
        shutil.rmtree(root, ignore_errors=True)
        root.mkdir()
        tables = []
        for k, keep in enumerate((half, ~half)):
            p = xyz[keep].copy()
            if k == 1 and settle:
                x, z = p[:, 0], p[:, 2]
                xc = 0.5 * (np.percentile(x, 1) + np.percentile(x, 99))
                zs = np.percentile(z, 99.5) - 0.5 * (np.percentile(x, 99) - np.percentile(x, 1))
                phi = np.arctan2(z - zs, x - xc)
                up = z > zs
                p[up, 2] -= settle * np.sin(phi[up])
            f = write(root / f"e{k}.laz", PointCloud(xyz=p, attributes={"classification": cls[keep]}))
            kw = dict(input=f, out=root / f"s{k}", source="clean", spacing=a.spacing, fit="arcs",
                      lining_only=True, lining_codes=[64], plots=False)
            if k == 1:
                kw.update(centreline=root / "s0" / "centreline.json", levels_from=tables[0])
            run_sections(SectionsParams(**kw))
            tables.append(root / f"s{k}" / "sections.parquet")
        res = compare_epochs(CompareParams(old=tables[0], new=tables[1], out=root / "cmp"))
        ch = pd.read_parquet(res["table"])
        print(f"\nsettle {1000 * settle:g} mm (truth d_crown {-1000 * settle:g} mm at the apex, "
              f"d_span 0): {res['alerts']} station alert(s) of {len(ch)}")
        for q, truth in (("d_crown", -settle), ("d_span", 0.0)):
            v = ch[q]
            ok = v.notna()
            se = ch.loc[ok, f"se_{q}"]
            print(f"  {q}: n {int(ok.sum())}, median {1000 * v[ok].median():+.2f} mm, sd "
                  f"{1000 * v[ok].std():.2f} mm, median SE {1000 * se.median():.2f} mm, robust sd "
                  f"of (change - truth) / SE {robust_sd((v[ok] - truth) / se):.2f}, alerts "
                  f"{int((ch.alert & ch.reason.str.contains(q[2:])).sum())}")
        d = pd.read_parquet(res["angle_change"])
        crown = d.angle_deg.between(45, 135)
        passes = (d.compared & (d.change.abs() > 0.005) & (d.change.abs() > 3 * d.se_change))
        for name, al in (("one degree", passes), ("with a neighbour (the product)", d.alert)):
            print(f"  per degree, {name}: {int(al.sum())} alerts of {len(d):,}, "
                  f"{int((al & crown).sum())} in 45-135 deg, {int((al & ~crown).sum())} "
                  f"elsewhere")


if __name__ == "__main__":
    main()
