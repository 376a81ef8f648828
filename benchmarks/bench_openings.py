"""Which clouds the sections' opening rule warns about (a lining-only cloud opens at its invert;
one that opens sideways was likely read with the wrong up): the real scans' linings as they
are and turned y-up, and synthetic tunnels of the ``any`` and ``any-rough`` presets, lining-only
and whole (whole clouds are not judged: printed for their openings). Prints one line per
cloud: sections, how many open sideways, warned or not.

    python benchmarks/bench_openings.py [--n 8] [--out out/bench_openings]

The real scans' lining: moshnet-1-1's own labels (1..6); ringo's from a default-model denoise
(run here, about a minute).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "data" / "real"


def judge(name: str, xyz: np.ndarray, lining: bool = True) -> None:
    from tunnelclean.errors import TunnelcleanError
    from tunnelclean.geometry.axis import fit_centreline
    from tunnelclean.geometry.sections import (OPENING_MIN_DEG, OPENING_SIDEWAYS_DEG, opening,
                                               opening_note, slice_sections)

    try:
        cl = fit_centreline(xyz[::max(1, len(xyz) // 200_000)])
    except TunnelcleanError as e:
        print(f"  {name}: no axis ({str(e)[:60]}...)")
        return
    secs = slice_sections(xyz, cl, spacing=2.0, min_points=50)
    dirs = [d for w, d in map(lambda s: opening(s.xy), secs) if OPENING_MIN_DEG <= w < 360]
    side = sum(min(abs(d), 180 - abs(d)) <= OPENING_SIDEWAYS_DEG for d in dirs)
    said = ("WARNS" if opening_note(secs) else "no warning") if lining else \
        "not judged (sections judge --lining-only runs)"
    print(f"  {name}: {len(secs)} sections, {len(dirs)} open, {side} sideways: {said}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--out", type=Path, default=Path("out/bench_openings"))
    a = ap.parse_args()
    from tunnelclean.io import read

    turn = [1, 2, 0]                      # (x, y, z) -> (y, z, x): z-up along y becomes y-up along x
    print("real scans:")
    if (REAL / "moshnet-1-1.laz").is_file():
        c = read(REAL / "moshnet-1-1.laz")
        lin = c.world[c.attributes["classification"] > 0]
        judge("moshnet-1-1 lining", lin)
        judge("moshnet-1-1 whole", c.world, lining=False)
    if (REAL / "ringo.laz").is_file():
        from tunnelclean.denoise import denoise
        from tunnelclean_schemas.denoise import DenoiseParams

        out = a.out / "ringo"
        if not (out / "ringo.labelled.laz").is_file():
            denoise(DenoiseParams(input=REAL / "ringo.laz", out=out, overwrite=True))
        c = read(out / "ringo.labelled.laz")
        lin = c.world[c.attributes["classification"] == 64]
        judge("ringo lining", lin)
        judge("ringo lining turned y-up", lin[:, turn])
        judge("ringo whole turned y-up", c.world[:, turn], lining=False)
    from tunnelclean.synth.batch import synthesize_local
    from tunnelclean_schemas.synth import SynthesizeParams

    for preset in ("any", "any-rough"):
        print(f"synthetic, {preset}:")
        m = synthesize_local(SynthesizeParams(preset=preset, n=a.n, out=a.out / preset, seed=11,
                                              workers=2, overwrite=True))
        for smp in m["samples"]:
            c = read(a.out / preset / smp["laz"])
            judge(f"{smp['laz']} lining", c.world[c.attributes["classification"] == 64])
            judge(f"{smp['laz']} whole", c.world, lining=False)


if __name__ == "__main__":
    main()
