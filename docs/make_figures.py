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


def artefacts_figure(path: Path, seed: int = 3) -> None:
    """The ``any-artefacts`` preset's two extra noise types on 2 m cross-section slabs: fading
    lines behind objects (TLS, metro) and bulk grain in front of the lining (UAV, horseshoe)."""
    plt = _plt()
    p = load_preset("any-artefacts")
    cases = [("tls", "metro-circle", {"noise.streak_ratio": 0.01}),
             ("uav", "horseshoe-rail", {"noise.grain_ratio": 0.06})]
    fig, axes = plt.subplots(1, 2, figsize=(13, 6))
    colours = {"streak": "red", "grain": "magenta", "noise_cluster": "orange",
               "edge_noise": "gold", "stray": "black"}
    structure = [COMPONENTS[n] for n in ("lining", "pavement", "track_bed", "joint")]
    for ax, (sensor, kind, extra) in zip(axes, cases):
        q = p.with_variant(next(v for v in p.variants if v.name == kind),
                           next(x for x in p.sensors if x.name == sensor))
        q = apply_overrides(q, {"length": 12.0, "pose.yaw_deg": 0.0, "alignment.grade": 0.0,
                                **extra})
        t = generate(q, np.random.default_rng([seed, len(kind)]))
        loc = fit_axis(t.xyz).to_local(t.xyz)
        m = np.abs(loc[:, 0] - np.median(loc[:, 0])) < 1.0
        c = t.component
        base = m & np.isin(c, structure)
        ax.scatter(loc[base, 1], loc[base, 2], s=0.2, color="0.75", label="lining, pavement")
        anc = m & ~np.isin(c, structure + [COMPONENTS[n] for n in colours])
        ax.scatter(loc[anc, 1], loc[anc, 2], s=0.4, color="tab:blue", label="ancillary")
        for name, col in colours.items():
            mm = m & (c == COMPONENTS[name])
            if mm.any():
                ax.scatter(loc[mm, 1], loc[mm, 2], s=1.5, color=col, label=name)
        ax.set_aspect("equal")
        ax.set_title(f"{sensor}, {kind}: 2 m slab")
        ax.legend(markerscale=8, fontsize=7, loc="center")
    fig.suptitle("any-artefacts: fading lines behind objects (left), bulk grain in front of the "
                 "lining (right)")
    save(fig, path, dpi=80)


if __name__ == "__main__":
    OUT.mkdir(parents=True, exist_ok=True)
    sample_figure("wuxi", OUT / "synthetic_wuxi.png")
    sample_figure("dpt", OUT / "synthetic_dpt.png")
    artefacts_figure(OUT / "synthetic_artefacts.png")
    print("written", sorted(p.name for p in OUT.iterdir()))
