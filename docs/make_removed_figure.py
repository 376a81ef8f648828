"""A picture of what runs removed: labelled clouds side by side, each as one 0.5 m cross-section
and the whole tunnel unrolled (chainage x angle about its axis), kept classes pale and removed
ones in strong colours.

    .venv/bin/python docs/make_removed_figure.py NAME LABELLED.laz [NAME LABELLED.laz ...] \\
        --out docs/img/unrolled-railway-tunnel.png

The generalisation page's picture (the unrolled network's 38-epoch weights against the shipped
ones on ringo) came from the two ``bench_generalise.py --models unrolled=tunnel-unrolled`` runs'
``runs/unrolled=tunnel-unrolled/ringo/ringo.labelled.laz``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tunnelclean.geometry.axis import axis_sample_step, fit_centreline
from tunnelclean.io import read

#: LAS code -> colour: lining and pavement pale, noise red, ancillary orange.
COLOURS = {64: "#c9d3e0", 2: "#d8cfc4", 7: "#d62728", 65: "#ff7f0e"}
KEPT = (64, 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", help="NAME LABELLED.laz, repeated")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--points", type=int, default=300_000, help="points drawn per unrolled view")
    a = ap.parse_args()
    if len(a.pairs) % 2:
        ap.error("give NAME LABELLED.laz pairs")
    pairs = [a.pairs[i:i + 2] for i in range(0, len(a.pairs), 2)]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(pairs), 2, figsize=(14, 4.5 * len(pairs)), squeeze=False,
                             gridspec_kw={"width_ratios": [1, 2]})
    for row, (name, path) in enumerate(pairs):
        cloud = read(path)
        codes = np.asarray(cloud.attributes["classification"])
        world = cloud.world
        local = fit_centreline(world[::axis_sample_step(len(world))]).to_local(world)
        s, x, z = local[:, 0], local[:, 1], local[:, 2]
        mid = float(np.median(s))
        section = np.abs(s - mid) < 0.25
        theta = np.degrees(np.arctan2(z, x))
        pick = np.random.default_rng(0).random(len(s)) < min(1.0, a.points / len(s))
        kept = float(np.isin(codes, KEPT).mean())
        for code, colour in COLOURS.items():
            m = codes == code
            small = code in KEPT
            axes[row, 0].scatter(x[section & m], z[section & m], s=1 if small else 3, c=colour)
            axes[row, 1].scatter(s[pick & m], theta[pick & m], s=0.3 if small else 1, c=colour)
        axes[row, 0].set_aspect("equal")
        axes[row, 0].set_title(f"{name}: 0.5 m at {mid:.1f} m")
        axes[row, 0].set_xlabel("across (m)")
        axes[row, 0].set_ylabel("up (m)")
        axes[row, 1].set_title(f"{name}, unrolled (red noise, orange ancillary): "
                               f"{100 * (1 - kept):.1f} % removed")
        axes[row, 1].set_xlabel("chainage (m)")
        axes[row, 1].set_ylabel("angle about the axis (deg; 90 = crown)")
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=70)
    print(a.out)


if __name__ == "__main__":
    main()
