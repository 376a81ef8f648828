"""PNG figures an engineer reads at a glance (matplotlib, Agg backend, written atomically)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tunnelclean.io.common import atomic_path

__all__ = ["plot_section_fit", "plot_profile_along", "plot_epoch_change", "plot_deviation_map",
           "plot_span_crown", "save", "CLASS_COLOURS"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path, dpi: int = 110) -> Path:
    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", bbox_inches="tight")
    _plt().close(fig)
    return Path(path)


def _outline(row):
    """Points of the fitted circle / ellipse / chain of arcs of a sections row, and a legend
    text."""
    t = np.linspace(0, 2 * np.pi, 721)
    if row["fit"] == "arcs":
        from tunnelclean.geometry.arcs import chain_from_row

        chain = chain_from_row(row)
        if chain is None:
            return np.zeros((0, 2)), "arcs: no fit"
        span = "" if not np.isfinite(row.span) else f", span {row.span:.4f} m"
        return chain.points(), f"{int(row.n_arcs)} arcs (joints: black){span}"
    if row["fit"] == "circle":
        return (np.stack([row.x_c + row.r * np.cos(t), row.y_c + row.r * np.sin(t)], 1),
                f"circle r = {row.r:.4f} m")
    a, b, th = row.a, row.b, np.radians(row.angle_deg)
    ex = np.stack([a * np.cos(t), b * np.sin(t)], 1) @ np.array(
        [[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
    return ex + [row.x_c, row.y_c], f"ellipse a = {a:.4f}, b = {b:.4f} m"


def _residuals(row, xy):
    if row["fit"] == "arcs":
        from tunnelclean.geometry.arcs import chain_from_row

        chain = chain_from_row(row)
        return chain.distance(xy)[0] if chain is not None else np.full(len(xy), np.nan)
    r = row.r if row["fit"] == "circle" else np.sqrt(row.a * row.b)
    return np.hypot(xy[:, 0] - row.x_c, xy[:, 1] - row.y_c) - r


def plot_section_fit(section, row, path: Path, under=None, under_row=None, labels=("raw", None),
                     design=None) -> Path:
    """A cross-section: points, fitted circle/ellipse/arcs (joints marked) and the design, and
    residuals by angle (method's Fig. 15); ``under`` (grey, its fit dashed) is the same station
    from a second cloud, e.g. raw under cleaned."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1, 1.3]})
    xy = section.xy
    if under is not None:
        ax[0].scatter(under.xy[:, 0], under.xy[:, 1], s=1, c="0.7", label=labels[1])
        if under_row is not None and np.isfinite(under_row.x_c):
            line, text = _outline(under_row)
            ax[0].plot(line[:, 0], line[:, 1], "k--", lw=1, label=f"{labels[1]}: {text}")
    ax[0].scatter(xy[:, 0], xy[:, 1], s=1, c="tab:blue", label=labels[0])
    if design is not None:
        ax[0].plot(design.xy[:, 0], design.xy[:, 1], color="0.2", ls=":", lw=1.2,
                   label=f"design: {design.name}")
        if design.envelope is not None:
            ax[0].plot(design.envelope[:, 0], design.envelope[:, 1], color="tab:orange", lw=1,
                       label="clearance envelope")
    line, text = _outline(row)
    ax[0].plot(line[:, 0], line[:, 1], "r-", lw=1, label=f"{labels[0]}: {text}")
    if row["fit"] == "arcs" and len(line):
        from tunnelclean.geometry.arcs import chain_from_row

        chain = chain_from_row(row)
        if chain is not None:
            j = chain.ends()[0][:-1] if not chain.closed else chain.ends()[0]
            ax[0].plot(j[:, 0], j[:, 1], "kD", ms=3, zorder=6)
    d = _residuals(row, xy)
    ax[0].set_aspect("equal")
    ax[0].set_xlabel("across (m)")
    ax[0].set_ylabel("up (m)")
    ring = "" if row.get("ring") is None or (isinstance(row.get("ring"), float) and np.isnan(row.ring)) \
        else f", ring {int(row.ring)}"
    ax[0].set_title(f"station {row.station:.2f} m{ring}: {row.status}")
    ax[0].legend(loc="lower right", fontsize=8, markerscale=6)
    ang = np.degrees(np.arctan2(xy[:, 1] - row.y_c, xy[:, 0] - row.x_c))
    ax[1].scatter(ang, 1000 * d, s=1, c="tab:blue")
    ax[1].axhline(0, color="r", lw=1)
    lim = max(10.0, 1000 * np.nanpercentile(np.abs(d), 99) * 1.2) if len(d) else 10.0
    ax[1].set_ylim(-lim, lim)
    ax[1].set_xlabel("angle about the centre (deg)" if row["fit"] != "arcs" else
                     "angle about the crown element's centre (deg)")
    ax[1].set_ylabel("radial residual (mm)" if row["fit"] != "arcs" else
                     "residual normal to the arcs (mm)")
    ax[1].set_title(f"{labels[0]}: RMSE {1000 * row.rmse:.2f} mm, chi2_red {row.chi2_red:.1f}, "
                    f"R^2 {row.r2:.6f}, n = {int(row.n_points)}")
    ax[1].grid(alpha=0.3)
    return save(fig, path)


def plot_profile_along(df, path: Path) -> Path:
    """Radius and centre along chainage with 1-sigma error bars, one series per source/fit."""
    plt = _plt()
    fig, ax = plt.subplots(3, 1, figsize=(12, 9), sharex=True)
    for (src, fit), g in df.groupby(["source", "fit"]):
        g = g.sort_values("station")
        ok = g.status.isin(["ok", "poor_fit"])
        lab = f"{src} {fit}"
        ax[0].errorbar(g.station[ok], g.r[ok], yerr=g.se_r[ok], fmt="o-", ms=3, lw=0.8,
                       capsize=2, label=lab)
        ax[1].errorbar(g.station[ok], 1000 * g.x_c[ok], yerr=1000 * g.se_x_c[ok], fmt="o-", ms=3,
                       lw=0.8, capsize=2, label=lab)
        ax[2].errorbar(g.station[ok], 1000 * g.y_c[ok], yerr=1000 * g.se_y_c[ok], fmt="o-", ms=3,
                       lw=0.8, capsize=2, label=lab)
        poor = g.status == "poor_fit"
        if poor.any():
            ax[0].scatter(g.station[poor], g.r[poor], marker="x", c="k", zorder=5)
    dr = df.design_radius.dropna()
    if len(dr):
        ax[0].axhline(dr.iloc[0], color="k", ls="--", lw=1, label=f"design {dr.iloc[0]:.3f} m")
    ax[0].set_ylabel("radius (m)")
    ax[1].set_ylabel("centre across (mm)")
    ax[2].set_ylabel("centre up (mm)")
    ax[2].set_xlabel("chainage (m)")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    ax[0].set_title("cross-section fits along the tunnel (x: poor fit)")
    return save(fig, path)


def plot_deviation_map(dev, path: Path, title: str | None = None,
                       lim_mm: float | None = None) -> Path:
    """The lining unrolled: chainage across, angle about the pole up, deviation (mm, + outward;
    red out, blue in) as colour; white where no points were."""
    plt = _plt()
    st = np.unique(dev.station.to_numpy())
    ang = np.arange(-90, 270)          # the invert (-90) at the edges, the crown (90) mid-way
    grid = np.full((len(ang), len(st)), np.nan)
    i = np.searchsorted(st, dev.station.to_numpy())
    j = (np.rint(dev.angle_deg.to_numpy()).astype(int) + 90) % 360
    grid[j, i] = 1000 * dev.deviation.to_numpy()
    if lim_mm is None:
        finite = np.abs(grid[np.isfinite(grid)])
        lim_mm = max(1.0, float(np.percentile(finite, 98))) if len(finite) else 1.0
    fig, ax = plt.subplots(figsize=(12, 5.5))
    step = np.median(np.diff(st)) if len(st) > 1 else 1.0
    extent = (st[0] - step / 2, st[-1] + step / 2, -90.5, 269.5)
    im = ax.imshow(grid, origin="lower", aspect="auto", extent=extent, cmap="RdBu_r",
                   vmin=-lim_mm, vmax=lim_mm, interpolation="nearest")
    rows = np.flatnonzero(np.isfinite(grid).any(axis=1))
    if len(rows):
        ax.set_ylim(ang[rows[0]] - 2, ang[rows[-1]] + 2)
    fig.colorbar(im, ax=ax, label="mm (+ outward)")
    ax.set_xlabel("chainage (m)")
    ax.set_ylabel("angle about the pole (deg; 0 = +x, 90 = up)")
    name = dev.reference_name.iloc[0] if "reference_name" in dev and len(dev) else "reference"
    ax.set_title(title or f"radial deviation of the lining from the {name}")
    return save(fig, path)


def plot_span_crown(tables: dict, path: Path, change=None) -> Path:
    """Span and crown along the chainage with 1-sigma bars, one series per entry of ``tables``
    (name -> sections rows of one fit, e.g. two epochs); with ``change`` (epoch_change rows) a
    third panel of d_span and d_crown. Sections whose fit is poor are drawn hollow."""
    plt = _plt()
    n = 3 if change is not None else 2
    fig, ax = plt.subplots(n, 1, figsize=(12, 3.2 * n), sharex=True)
    for name, g in tables.items():
        g = g.sort_values("station")
        ok = g.status.isin(["ok", "poor_fit"])
        ax[0].errorbar(g.station[ok], g.span[ok], yerr=g.se_span[ok], fmt="o-", ms=3, lw=0.8,
                       capsize=2, label=name)
        ax[1].errorbar(g.station[ok], g.crown[ok], yerr=g.se_crown[ok], fmt="o-", ms=3, lw=0.8,
                       capsize=2, label=name)
        poor = g.status == "poor_fit"
        if poor.any():
            for k, col in ((0, "span"), (1, "crown")):
                ax[k].plot(g.station[poor], g[col][poor], "o", ms=7, mfc="none", mec="red",
                           label=f"{name}: poor fit" if k == 0 else None)
    ax[0].set_ylabel("span (m)")
    ax[1].set_ylabel("crown height (m)")
    if change is not None:
        c = change.sort_values("station")
        ax[2].errorbar(c.station, 1000 * c.d_span, yerr=1000 * c.se_d_span, fmt="o", ms=3,
                       capsize=2, label="span change")
        ax[2].errorbar(c.station, 1000 * c.d_crown, yerr=1000 * c.se_d_crown, fmt="s", ms=3,
                       capsize=2, label="crown change")
        ax[2].axhline(0, color="k", lw=0.8)
        ax[2].set_ylabel("change (mm)")
        ax[2].legend(fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    ax[-1].set_xlabel("chainage (m)")
    ax[0].set_title("span (greatest width) and crown height along the tunnel, each measured "
                    "locally at its section (whatever the section's fit)")
    return save(fig, path)


def plot_epoch_change(res, path: Path, threshold: float) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(12, 6.5), sharex=True)
    x = res.station
    ax[0].errorbar(x, 1000 * res.dr, yerr=1000 * res.se_dr, fmt="o", ms=3, capsize=2)
    ax[1].errorbar(x, 1000 * res.centre_shift, yerr=1000 * res.se_centre_shift, fmt="o", ms=3,
                   capsize=2)
    for a in ax:
        a.axhline(1000 * threshold, color="r", ls="--", lw=1)
        a.grid(alpha=0.3)
    ax[0].axhline(-1000 * threshold, color="r", ls="--", lw=1)
    from tunnelclean.section_tables import NO_FIT_NOTE

    al = res.alert.astype(bool)
    note = res.reason.fillna("").astype(str)
    reason = note.str.replace(NO_FIT_NOTE, "", regex=False)     # the alerts' names alone
    # each panel marks the alerts of its own quantity (a span or crown alert is drawn in
    # span_crown.png, not as a red dot inside the radius panel's threshold lines)
    for k, (what, values) in enumerate((("radius", res.dr), ("centre", res.centre_shift))):
        mine = al & reason.str.contains(what)
        if mine.any():
            ax[k].scatter(x[mine], 1000 * values[mine], c="r", zorder=5, label=f"{what} alert")
            ax[k].legend()
    ax[0].set_ylabel("radius change (mm)")
    ax[1].set_ylabel("centre shift (mm)")
    ax[1].set_xlabel("chainage (m)")
    others = int((al & ~reason.str.contains("radius|centre")).sum())
    blank = int(note.str.contains(NO_FIT_NOTE, regex=False).sum())
    ax[0].set_title(f"change between epochs: {int(al.sum())} alert(s) at threshold "
                    f"{1000 * threshold:.1f} mm"
                    + (f" ({others} of span or crown: span_crown.png)" if others else "")
                    + (f"; radius and centre not compared at {blank} of {len(res)} stations "
                       "(fit not ok)" if blank else ""))
    return save(fig, path)


#: One colour per class name, shared by the PNG figures and the HTML report's 3D view.
CLASS_COLOURS = {"lining": "#4C72B0", "pavement": "#8C8C8C", "noise": "#DD3333",
                 "ancillary": "#E59400", "other": "#DD3333"}


def plot_confusions(df, scheme, path: Path) -> Path:
    """One row-normalised confusion matrix per method."""
    import json

    plt = _plt()
    n = len(df)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.4), squeeze=False)
    names = list(scheme.classes)
    for ax, (_, r) in zip(axes[0], df.iterrows()):
        cm = np.asarray(json.loads(r.confusion), dtype=float)
        norm = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
        ax.imshow(norm, vmin=0, vmax=1, cmap="Blues")
        for i in range(len(names)):
            for j in range(len(names)):
                ax.text(j, i, f"{100 * norm[i, j]:.1f}", ha="center", va="center",
                        color="white" if norm[i, j] > 0.6 else "black", fontsize=8)
        ax.set_xticks(range(len(names)), names, rotation=45, fontsize=8)
        ax.set_yticks(range(len(names)), names, fontsize=8)
        ax.set_title(f"{r.method}\nOA {100 * r.oa:.1f}, mIoU {100 * r.miou:.1f}", fontsize=8)
        ax.set_xlabel("predicted", fontsize=8)
    axes[0][0].set_ylabel("truth", fontsize=8)
    return save(fig, path)


def plot_side_by_side(local, truth, preds: dict, scheme, path: Path, slab: float = 1.0) -> Path:
    """Truth against each method (the method's Figures 17 and 18): a cross-section slab in the
    middle of the cloud, and a zoom on the lining near the pavement junction where filters erode
    the edge. Mislabelled points are drawn larger, in black outline."""
    plt = _plt()
    s = local[:, 0]
    mid = np.median(s)
    m = np.abs(s - mid) < slab / 2
    xy = local[m][:, 1:3]
    cols = np.array([CLASS_COLOURS.get(c, "k") for c in scheme.classes])
    panels = [("truth", truth[m])] + [(k, v[m]) for k, v in preds.items()]
    fig, axes = plt.subplots(2, len(panels), figsize=(3.6 * len(panels), 7.4), squeeze=False)
    low = xy[:, 1] < np.percentile(xy[:, 1], 12)
    zx = xy[low, 0]
    cx = np.percentile(zx, 97) if len(zx) else 0.0
    cz = np.percentile(xy[:, 1], 6)
    for k, (name, lab) in enumerate(panels):
        lab = np.maximum(lab, 0)
        wrong = (lab != np.maximum(truth[m], 0)) if k else np.zeros(len(lab), bool)
        for row, (xlim, ylim) in enumerate([(None, None), ((cx - 0.9, cx + 0.9), (cz - 0.4, cz + 1.4))]):
            ax = axes[row][k]
            ax.scatter(xy[~wrong, 0], xy[~wrong, 1], s=0.6, c=cols[lab[~wrong]])
            ax.scatter(xy[wrong, 0], xy[wrong, 1], s=3, c=cols[lab[wrong]], edgecolors="k",
                       linewidths=0.3)
            ax.set_aspect("equal")
            if xlim:
                ax.set_xlim(*xlim)
                ax.set_ylim(*ylim)
            if row == 0:
                ax.set_title(name + ("" if not k else f"\n{100 * (1 - wrong.mean()):.1f} % right"),
                             fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
    handles = [plt.Line2D([], [], ls="", marker="o", color=c, label=n)
               for n, c in zip(scheme.classes, cols)]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9)
    fig.suptitle(f"{slab:g} m slab at chainage {mid:.1f} m; bottom: zoom at the lining-pavement edge")
    return save(fig, path)
