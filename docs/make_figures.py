"""Regenerate the README's pictures of synthetic samples into docs/img/.

    .venv/bin/python docs/make_figures.py

(The denoise, section and evaluation pictures are written by the commands shown in the README
next to them; this script only draws the generator's samples.)
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tunnelclean.geometry.axis import fit_axis
from tunnelclean.report.plots import _plt, save
from tunnelclean.synth import generate
from tunnelclean_schemas.classes import COMPONENTS
from tunnelclean_schemas.synth import apply_overrides, load_preset

OUT = Path(__file__).resolve().parent / "img"
NAMES = {v: k for k, v in COMPONENTS.items()}


def sample_figure(preset: str, path: Path, seed: int = 4) -> None:
    plt = _plt()
    t = generate(apply_overrides(load_preset(preset), {"length": 12.0, "resolution": 0.02,
                                                       "density.mode": "uniform"}), seed)
    cl = fit_axis(t.xyz)
    loc = cl.to_local(t.xyz)
    fig, ax = plt.subplots(1, 2, figsize=(15, 6), gridspec_kw={"width_ratios": [1, 1.6]})
    mid = np.median(loc[:, 0])
    m = np.abs(loc[:, 0] - mid) < 0.25
    cmap = plt.get_cmap("tab20")
    for cid in np.unique(t.component):
        mm = m & (t.component == cid)
        ax[0].scatter(loc[mm, 1], loc[mm, 2], s=0.5, color=cmap(cid % 20), label=NAMES[cid])
    ax[0].set_aspect("equal")
    ax[0].set_title(f"{preset}: 0.5 m cross-section slab, by component")
    ax[0].legend(markerscale=12, fontsize=7, loc="center")
    ang = np.degrees(np.arctan2(loc[:, 2], loc[:, 1]))
    s = slice(None, None, 3)
    ax[1].scatter(loc[s, 0], ang[s], s=0.05, c=[cmap(c % 20) for c in t.component[s]])
    ax[1].set_xlabel("chainage (m)")
    ax[1].set_ylabel("angle about the axis (deg)")
    ax[1].set_title("unrolled: cavities, noise clusters, joints, bolt pockets, cables, shadows")
    save(fig, path, dpi=80)


if __name__ == "__main__":
    OUT.mkdir(parents=True, exist_ok=True)
    sample_figure("wuxi", OUT / "synthetic_wuxi.png")
    sample_figure("dpt", OUT / "synthetic_dpt.png")
    print("written", sorted(p.name for p in OUT.iterdir()))
