"""Cross-section extraction to Parquet: fits per station, the raw-vs-clean comparison (the
method's Table 3), design deviation, and the change between two inspection epochs."""
from __future__ import annotations

import logging
import uuid
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from tunnelclean.errors import InputFileError, OutputExistsError, TunnelcleanError, naming
from tunnelclean.geometry.axis import (Centreline, axis_sample_step, fit_centreline,
                                       steep_axis_note)
from tunnelclean.geometry.design import DesignCurve, align_design, clearance, deviations
from tunnelclean.geometry.extremes import POSITION_TOLERANCE, POSITIONS
from tunnelclean.geometry.frame import (check_on_reference, frame_id, load_alignment,
                                        save_centreline)
from tunnelclean.geometry.sections import (angle_mask, choose_fit, fit_sections, opening_note,
                                           slice_sections)
from tunnelclean.io import atomic_path, check_input_file, file_hash, read
from tunnelclean.io.common import strict_json
from tunnelclean.io.tables import write_table
from tunnelclean.io.publish import abandon_stage, open_stage, publish_stage
from tunnelclean.progress import counted_within
from tunnelclean_schemas.sections import CompareParams, SectionsParams
from tunnelclean_schemas.tables import (ANGLE_CHANGE, CLEARANCE, COMPARISON, DEVIATION, EPOCH_CHANGE,
                            SECTIONS, conform)

__all__ = ["run_sections", "compare_sources", "compare_epochs", "compare_angles", "source_of",
           "markdown_table", "load_design_curve", "SECTIONS_FILES"]

#: Every file a sections run may write; ``sections.parquet`` last, the mark of a complete set.
SECTIONS_FILES = ("centreline.json", "table3.parquet", "table3.md", "along_chainage.png",
                  "section_fit.png", "deviation.parquet", "clearance.parquet",
                  "deviation_map.png", "span_crown.png", "sections.parquet")

log = logging.getLogger(__name__)


def source_of(path: Path) -> str:
    name = Path(path).name
    for tag in ("clean", "labelled", "noise", "reference"):
        if f".{tag}." in name:
            return tag
    return "raw"


def _centreline(p: SectionsParams, xyz: np.ndarray) -> Centreline:
    """The frame the sections are cut in: the given reference (``--centreline``), else the
    cloud's own axis."""
    # the same axis sample and fit as denoise, so sections and denoise agree on the axis
    sample = xyz[:: axis_sample_step(len(xyz))]

    def own() -> Centreline:
        with naming(p.input):
            return fit_centreline(sample, p.curved, p.up)

    if not p.centreline:
        return own()
    given = load_alignment(p.centreline)
    try:
        mine = own()
    except TunnelcleanError:       # a part of a tunnel with no axis of its own: the given one
        return given
    # a scan of another tunnel, or in other coordinates, would be cut across, not along; a given
    # axis may sit anywhere inside the section (a design axis at rail level): half its radius
    radius = float(np.median(np.hypot(*mine.to_local(sample)[:, 1:].T))) if len(sample) else 0.0
    check_on_reference(given, mine, str(p.input), tolerance=max(1.0, 0.5 * radius), remedy=(
        f"register the scan to the coordinates of {p.centreline}, or leave out --centreline "
        "to cut it on its own axis"))
    return given


def reference_positions(path, cl: Centreline):
    """Where a reference epoch measured span and crown (``sections --levels-from``): a function
    of a source and a section giving its (crown_x, span_y_left, span_y_right), or None where
    the reference has no such station (then the section's own extremes). Stations match by
    ring, else by chainage within 1 mm (one frame, one spacing: the same chainages). The
    reference must be cut in ``cl``'s frame: positions in another frame mean nothing here."""
    ref = _read_sections(Path(path))
    missing = [c for c in POSITIONS if c not in ref]
    if missing:
        raise InputFileError(path, "records no span and crown positions (cut by an older "
                             "version)", "re-run sections on the reference epoch, then pass its "
                             "sections.parquet")
    frames, mine = _frames(ref), frame_id(cl)
    if frames and frames != {mine}:
        raise InputFileError(path, f"was cut in frame {', '.join(sorted(frames))}, this run in "
                             f"{mine}", f"cut this scan with --centreline "
                             f"{Path(path).parent / 'centreline.json'}")
    tables = {}
    for src, sub in ref.groupby("source", sort=False):
        sub = sub.dropna(subset=["station"]).groupby("station", as_index=False).first()
        tables[src] = sub
    order = list(dict.fromkeys(["clean", *tables]))

    def at(source: str, sec) -> tuple | None:
        sub = tables.get(source)
        if sub is None:
            sub = next((tables[s] for s in order if s in tables), None)
        if sub is None or not len(sub):
            return None
        if sec.ring is not None and "ring" in sub and sub.ring.notna().any():
            hit = sub[sub.ring == sec.ring]
        else:
            hit = sub[(sub.station - sec.station).abs() <= 1e-3]
        if hit.empty:
            return None
        return tuple(float(hit.iloc[0][c]) for c in POSITIONS)
    return at


def load_design_curve(path) -> DesignCurve | None:
    """The design profile of a YAML file as a curve (None without a file)."""
    if path is None:
        return None
    from tunnelclean_schemas.design import load_design
    from tunnelclean.geometry.design import design_curve

    return design_curve(load_design(path))


def _fits_for(p: SectionsParams, path: Path, source: str, cl: Centreline, run_id: str,
              lining_only: bool, design: DesignCurve | None = None, fit: str | None = None,
              sections_only: bool = False):
    """Fits of one cloud's sections (a frame), the sections, and the per-degree deviations
    (and clearance, when the design has an envelope) of the same points. ``fit`` "auto" is
    decided here (see :func:`_resolve_fit`); ``extras["fit"]`` holds the fit used. With
    ``sections_only``, only the decided fit and its reason are returned."""
    cloud = read(path)
    xyz = cloud.world
    keep = np.ones(len(xyz), bool)
    if lining_only:
        cls = cloud.attributes.get("classification")
        if cls is None:
            raise InputFileError(path, "has no classification; --lining-only needs a labelled cloud")
        keep = np.isin(cls, p.lining_codes)
        if not keep.any():
            raise InputFileError(path, f"no points with classification in {p.lining_codes}")
    rings = None
    if p.by_ring:
        if p.ring_field not in cloud.attributes:
            raise InputFileError(path, f"has no {p.ring_field!r} attribute for --by-ring")
        rings = np.asarray(cloud.attributes[p.ring_field])[keep]
    sections = slice_sections(xyz[keep], cl, spacing=p.station_spacing, chainages=p.chainages,
                              rings=rings, thickness=p.thickness, min_points=p.min_points)
    if p.levels_from is not None:         # span and crown where the reference measured them
        at = reference_positions(p.levels_from, cl)
        sections = [replace(sec, at=at(source, sec)) for sec in sections]
        if sections and all(sec.at is None for sec in sections):
            log.warning("%s: none of its %d stations is one of %s's (another spacing, or rings "
                        "against chainages?): span and crown at this scan's own extremes", path,
                        len(sections), p.levels_from)
    mask = (lambda sec: angle_mask(sec.xy, p.exclude_angles)) if p.exclude_angles else None
    if design is not None and design.align and design.shift == (0.0, 0.0):
        design = align_design(design, sections, mask)
    fit, reason = _resolve_fit(fit or p.fit, sections, design, mask, p)
    if sections_only:
        return fit, reason
    fits = ["circle", "ellipse"] if fit == "both" else [fit]
    robust = None if p.robust == "none" else p.robust
    design_radius = p.design_radius
    if design_radius is None and design is not None and design.circle is not None:
        design_radius = design.circle
    rows = []
    n = len(sections)
    for k, f in enumerate(fits):      # one count over the fits (``both``: circles, then ellipses)
        with counted_within(k * n, (len(fits) - 1 - k) * n):
            rows += fit_sections(sections, fit=f, robust=robust, design_radius=design_radius,
                                 mask_fn=mask, min_points=p.min_points, poor_rmse=p.poor_rmse,
                                 n_arcs=p.n_arcs, invert=p.invert)
    df = pd.DataFrame(rows)
    df["source"] = source
    df["input_hash"] = file_hash(path)
    df["run_id"] = run_id
    df["frame_id"] = frame_id(cl)
    dev, _ = deviations(sections, design, source, mask_fn=mask)
    dev["run_id"] = run_id
    extras = {"deviation": dev, "design": design, "fit": fit, "fit_reason": reason}
    if design is not None and design.envelope is not None:
        clr = clearance(sections, design, source, mask_fn=mask)
        clr["run_id"] = run_id
        extras["clearance"] = clr
    return df, sections, extras


def _resolve_fit(fit: str, sections, design: DesignCurve | None, mask, p: SectionsParams):
    """The fit to use and why: as asked, or for "auto" the design's kind (a circle design: circle;
    any other profile: arcs), else the sections' shape (:func:`choose_fit`)."""
    if fit != "auto":
        return fit, f"{fit}, as asked"
    if design is not None:
        kind = "circle" if design.circle is not None else "arcs"
        return kind, f"the design {design.name!r} is a {'circle' if kind == 'circle' else 'profile of arcs and lines'}; {kind}"
    return choose_fit(sections, mask_fn=mask, min_points=p.min_points)


def run_sections(p: SectionsParams) -> dict:
    """Fit every station; writes sections.parquet (+ table3 when comparing, + plots).

    The whole set is staged beside ``out`` under its lock and published at once, replacing every
    output of the folder's previous sections run: a folder never pairs one run's centreline with
    another's sections, and a failed run leaves no folder behind."""
    out = Path(p.out)

    def refuse_existing(o: Path) -> None:
        if (o / "sections.parquet").exists() and not p.overwrite:
            raise OutputExistsError(f"{o}/sections.parquet exists; pass --overwrite or choose "
                                    "another --out")

    stage = open_stage(out, refuse_existing)
    try:
        result = _sections_into(p, stage)
        publish_stage(stage, out, previous=SECTIONS_FILES, marker="sections.parquet")
    except BaseException:
        abandon_stage(stage)
        raise
    paths = {k: str(out / f"{k}.parquet") for k in ("table3", "deviation", "clearance")
             if result.pop(k, False)}
    return {"out": str(out), "run_id": result.pop("run_id"),
            "sections": str(out / "sections.parquet"), **paths, **result}


def _sections_into(p: SectionsParams, out: Path) -> dict:
    """The sections run itself, writing into the (staging) folder ``out``."""
    run_id = p.run_id or uuid.uuid4().hex[:12]
    first = read(p.input)
    cl = _centreline(p, first.world)
    del first
    src = p.source or source_of(p.input)
    design = load_design_curve(p.design)
    fit, judged = p.fit, None
    if fit == "auto" and p.compare_with and p.compare_lining_only and not p.lining_only:
        # the shape is judged on the lining: the second cloud's, where only it is lining-only
        fit, judged = _fits_for(p, p.compare_with, "probe", cl, run_id, True, design,
                                sections_only=True)
    df, secs, extras = _fits_for(p, p.input, src, cl, run_id, p.lining_only, design, fit)
    if judged:
        extras["fit_reason"] = f"{judged} (judged on the lining of {Path(p.compare_with).name})"
    design = extras["design"]     # shifted onto the input's points when the design asks
    fit = extras["fit"]
    log.info("sections of %s: %s", Path(p.input).name, extras["fit_reason"])
    save_centreline(cl, out / "centreline.json")
    frames = [df]
    result = {"run_id": run_id, "fit": fit, "fit_reason": extras["fit_reason"],
              "frame_id": frame_id(cl),
              "frame": "given" if p.centreline else "own axis"}
    up_note = (None if p.centreline else steep_axis_note(cl)) or \
        (opening_note(secs, p.up or "z") if p.lining_only else None)     # a whole cloud may miss a wall
    if up_note:
        log.warning("%s: %s", Path(p.input).name, up_note)
        result["warnings"] = [up_note]
    other_secs = None
    src2 = None
    if p.compare_with:
        src2 = p.compare_source or source_of(p.compare_with)
        if src2 == src:
            src2 = f"{src2}-2"
        # one count over both clouds: the second's stations follow the first's (a bar that
        # restarted at 0 read as the same work done again)
        with counted_within(len(df)):        # after the first cloud's fits
            df2, other_secs, extras2 = _fits_for(p, p.compare_with, src2, cl, run_id,
                                                 p.compare_lining_only, design, fit)
        frames.append(df2)
        extras = {k: pd.concat([v, extras2[k]], ignore_index=True)
                  if isinstance(v, pd.DataFrame) else v for k, v in extras.items()}
        table3 = compare_sources(df, df2)
        write_table(conform(table3, COMPARISON), out / "table3.parquet")
        with atomic_path(out / "table3.md") as tmp:
            tmp.write_text(markdown_table(table3, src, src2))
        result["table3"] = True
    allrows = pd.concat(frames, ignore_index=True)
    write_table(conform(allrows, SECTIONS), out / "sections.parquet")
    write_table(conform(extras["deviation"], DEVIATION), out / "deviation.parquet")
    result["deviation"] = True
    if design is not None:
        result["design"] = {"name": design.name, "shift_m": list(design.shift)} if design.align \
            else {"name": design.name}
    if "clearance" in extras:
        write_table(conform(extras["clearance"], CLEARANCE), out / "clearance.parquet")
        result["clearance"] = True
        mine = extras["clearance"][extras["clearance"].source == src]
        result["clearance_breaches"] = int((mine.n_inside > 0).sum())
    if p.plots:
        from tunnelclean.report.plots import (plot_deviation_map, plot_profile_along,
                                              plot_section_fit, plot_span_crown)

        plot_profile_along(allrows, out / "along_chainage.png")
        dev = extras["deviation"]
        if len(dev):
            plot_deviation_map(dev[dev.source == src], out / "deviation_map.png")
        first_fit = "circle" if fit == "both" else fit
        mine = allrows[(allrows.source == src) & (allrows.fit == first_fit)]
        if np.isfinite(mine.span).any() or np.isfinite(mine.crown).any():
            plot_span_crown({src: mine}, out / "span_crown.png")
        rows_src = allrows[(allrows.source == src) & (allrows.fit == first_fit)].reset_index(drop=True)
        pick = _representative(rows_src)
        if pick is not None:
            match = [] if other_secs is None else [
                i for i, sec in enumerate(other_secs)
                if (sec.ring is not None and sec.ring == secs[pick].ring)
                or (sec.ring is None and abs(sec.station - secs[pick].station) < 1e-6)]
            if match:  # the cleaned cloud (the subset: fewer points) on top, the other grey under
                rows2 = allrows[(allrows.source == src2) & (allrows.fit == first_fit)].reset_index(drop=True)
                a = (secs[pick], rows_src.iloc[pick], src)
                b = (other_secs[match[0]], rows2.iloc[match[0]], src2)
                top, under = (a, b) if len(a[0].xy) <= len(b[0].xy) else (b, a)
                plot_section_fit(top[0], top[1], out / "section_fit.png", under=under[0],
                                 under_row=under[1], labels=(top[2], under[2]), design=design)
            else:
                plot_section_fit(secs[pick], rows_src.iloc[pick], out / "section_fit.png",
                                 labels=(src, None), design=design)
    ok = allrows[allrows.status == "ok"]
    result.update(n_sections=int(len(allrows)), n_ok=int(len(ok)),
                  statuses=allrows.status.value_counts().to_dict())
    return result


def _representative(sub: pd.DataFrame) -> int | None:
    good = sub.index[sub.status.isin(["ok", "poor_fit"])]
    return int(good[len(good) // 2]) if len(good) else None


def compare_sources(a: pd.DataFrame, b: pd.DataFrame) -> pd.DataFrame:
    """Side by side fits of the same stations (Table 3): radius change, centre shift, chi2 ratio."""
    by_ring = a.ring.notna().all() and b.ring.notna().all() and len(a) and len(b)
    keys = ["ring", "fit"] if by_ring else ["station", "fit"]
    m = a.merge(b, on=keys, suffixes=("_raw", "_clean"))
    out = pd.DataFrame({
        "station": m.station_raw if by_ring else m.station,
        "ring": m.ring if by_ring else m.ring_raw, "fit": m.fit,
        "r_raw": m.r_raw, "r_clean": m.r_clean, "dr": m.r_clean - m.r_raw,
        "se_dr": np.hypot(m.se_r_raw, m.se_r_clean),
        "x_c_raw": m.x_c_raw, "y_c_raw": m.y_c_raw, "x_c_clean": m.x_c_clean,
        "y_c_clean": m.y_c_clean,
        "centre_shift": np.hypot(m.x_c_clean - m.x_c_raw, m.y_c_clean - m.y_c_raw),
        "chi2_raw": m.chi2_red_raw, "chi2_clean": m.chi2_red_clean,
        "chi2_ratio": m.chi2_red_clean / m.chi2_red_raw, "rmse_raw": m.rmse_raw,
        "rmse_clean": m.rmse_clean, "n_raw": m.n_points_raw, "n_clean": m.n_points_clean,
        "status_raw": m.status_raw, "status_clean": m.status_clean,
    })
    return out


def markdown_table(t: pd.DataFrame, a: str = "raw", b: str = "clean", max_rows: int = 60) -> str:
    """The Table 3 comparison as Markdown (millimetres), with the medians at the bottom."""
    head = (f"| station (m) | ring | r {a} (m) | r {b} (m) | dr (mm) | centre shift (mm) | "
            f"chi2 {a} | chi2 {b} | chi2 ratio |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    lines = []
    for _, r in t.head(max_rows).iterrows():
        ring = "" if pd.isna(r.ring) else int(r.ring)
        lines.append(f"| {r.station:.2f} | {ring} | {r.r_raw:.4f} | {r.r_clean:.4f} | "
                     f"{1000 * r.dr:+.1f} | {1000 * r.centre_shift:.1f} | {r.chi2_raw:.1f} | "
                     f"{r.chi2_clean:.1f} | {r.chi2_ratio:.3f} |")
    med = (f"\nMedian |dr| {1000 * np.nanmedian(np.abs(t.dr)):.1f} mm, median centre shift "
           f"{1000 * np.nanmedian(t.centre_shift):.1f} mm, median chi2 ratio "
           f"{np.nanmedian(t.chi2_ratio):.3f} over {len(t)} stations.\n")
    return head + "\n".join(lines) + "\n" + med


def _se_ovalisation(m: pd.DataFrame, sfx: str):
    """Standard error of ovalisation 2 (a - b) / (a + b) from those of a and b (first order)."""
    a, b = m[f"a{sfx}"], m[f"b{sfx}"]
    return 4.0 / (a + b) ** 2 * np.hypot(b * m[f"se_a{sfx}"], a * m[f"se_b{sfx}"])


#: The reason of a station whose global fit is not ok in both epochs: no radius or centre alert
#: (and blank values, for a chain of arcs or a failed fit); span and crown come from local fits
#: and stand.
NO_FIT_NOTE = "radius and centre not compared (fit not ok)"


def compare_epochs(p: CompareParams) -> dict:
    """Per-station change between two inspection runs, combined uncertainty, alerts."""

    out = Path(p.out)
    old = _read_sections(p.old)
    new = _read_sections(p.new)
    hashes = {"old_sha256": file_hash(p.old), "new_sha256": file_hash(p.new)}
    if hashes["old_sha256"] == hashes["new_sha256"]:
        log.warning("%s and %s are the same table: every change is zero", p.old, p.new)
    frame = _common_frame(p, old, new)
    fit = p.fit or _common_fit(p, old, new)
    out.mkdir(parents=True, exist_ok=True)
    for name, df in (("old", old), ("new", new)):
        held = sorted(set(df.fit.dropna()))
        df.drop(df[df.fit != fit].index, inplace=True)
        if df.empty:
            raise InputFileError(getattr(p, name), f"has no {fit} fits",
                                 f"pass the --fit it holds ({', '.join(held)})")
    # one source on both sides: an inspection's table holds the clean cloud's fits and the raw's
    common = [s for s in dict.fromkeys(new.source) if s in set(old.source)]
    src = p.source or (common[0] if common else None)
    held = {name: sorted(set(df.source.dropna())) for name, df in (("old", old), ("new", new))}
    if src is None:
        raise InputFileError(p.new, f"shares no source with {p.old} (its fits are of "
                             f"{', '.join(held['new'])}; the other's of {', '.join(held['old'])})",
                             "cut both with the same --source (e.g. sections --source clean), "
                             "or pass compare --source of one of them")
    for name, df in (("old", old), ("new", new)):
        if src not in set(df.source):
            raise InputFileError(getattr(p, name), f"has no {fit} fits of source {src!r} (it "
                                 f"holds {', '.join(held[name])})",
                                 "cut both with the same --source, or pass the source both "
                                 "tables hold")
        df.drop(df[df.source != src].index, inplace=True)
    by_ring = old.ring.notna().all() and new.ring.notna().all()
    old = old.groupby("ring" if by_ring else "station", as_index=False).first() if by_ring else old
    new = new.groupby("ring" if by_ring else "station", as_index=False).first() if by_ring else new
    if by_ring:
        m = old.merge(new, on="ring", suffixes=("_old", "_new"))
        m["station"] = m.station_new
    else:
        o = old.sort_values("station")
        n = new.sort_values("station")
        m = pd.merge_asof(n, o, on="station", direction="nearest", tolerance=p.station_tolerance,
                          suffixes=("_new", "_old")).dropna(subset=["r_old"])
        m["ring"] = pd.NA
    if m.empty:
        raise InputFileError(p.new, f"has no {'ring' if by_ring else 'station'} of {p.old}'s "
                             + ("" if by_ring else f"(within {p.station_tolerance:g} m) ")
                             + "to compare: another tunnel, or stations cut elsewhere",
                             "cut both epochs on one centreline with the same --spacing "
                             "(sections --centreline, as inspect does)")
    dr = m.r_new - m.r_old
    se_dr = np.hypot(m.se_r_new, m.se_r_old)
    dx, dy = m.x_c_new - m.x_c_old, m.y_c_new - m.y_c_old
    shift = np.hypot(dx, dy)
    se_shift = np.sqrt((np.hypot(m.se_x_c_new, m.se_x_c_old) * dx) ** 2 +
                       (np.hypot(m.se_y_c_new, m.se_y_c_old) * dy) ** 2) / np.maximum(shift, 1e-12)
    se_dov = np.hypot(_se_ovalisation(m, "_new"), _se_ovalisation(m, "_old"))
    bad = (m.status_new != "ok") | (m.status_old != "ok")
    col = lambda name: m[name] if name in m else pd.Series(np.nan, index=m.index)  # noqa: E731
    d_span, d_crown = col("span_new") - col("span_old"), col("crown_new") - col("crown_old")
    se_span = np.hypot(col("se_span_new"), col("se_span_old"))
    se_crown = np.hypot(col("se_crown_new"), col("se_crown_old"))
    # measured at positions far apart (two epochs' own extremes of a nearly straight wall): the
    # change would be the positions', not the tunnel's
    moved = lambda c: (col(f"{c}_new") - col(f"{c}_old")).abs()  # noqa: E731
    wall = np.fmax(moved("span_y_left"), moved("span_y_right"))
    apart_span = (wall > POSITION_TOLERANCE).to_numpy()
    apart_crown = (moved("crown_x") > POSITION_TOLERANCE).to_numpy()
    note = np.array([
        "; ".join(t for t, on in ((f"span not compared: walls measured {w:.2f} m apart in "
                                   "height", a), (f"crown not compared: measured {c:.2f} m "
                                                  "apart across", b)) if on)
        for w, c, a, b in zip(wall, moved("crown_x"), apart_span, apart_crown)], dtype=object)
    d_span, se_span = d_span.where(~apart_span), se_span.where(~apart_span)
    d_crown, se_crown = d_crown.where(~apart_crown), se_crown.where(~apart_crown)
    if apart_span.any() or apart_crown.any():
        log.warning("%s: span or crown not compared at %d stations, measured at positions more "
                    "than %.2f m apart in the two epochs; cut the later epoch with --levels-from "
                    "%s to measure it where the earlier one was (inspect does)", p.new,
                    int((apart_span | apart_crown).sum()), POSITION_TOLERANCE, p.old)

    def alert(change, se):
        return ((change.abs() > p.threshold) & (change.abs() > p.sigma_factor * se)).to_numpy()

    # span and crown are measured where they are, whatever the global fit's status (NaN where
    # they cannot be); a circle's or ellipse's radius and centre count where both fits are ok
    # (an arcs chain's crown element trades its radius and centre off against the joints: the
    # profile is judged by its span and crown alone)
    fit_ok = ~bad.to_numpy()
    checks = [] if fit == "arcs" else [("radius", alert(dr, se_dr) & fit_ok),
                                       ("centre", alert(shift, se_shift) & fit_ok)]
    checks += [("span", alert(d_span, se_span)), ("crown", alert(d_crown, se_crown))]
    fired = np.array([flag for _, flag in checks]).reshape(len(checks), -1)
    any_alert = fired.any(axis=0)
    reason = np.array([" and ".join(n for (n, _), f in zip(checks, col_) if f)
                       for col_ in fired.T], dtype=object).reshape(-1)
    # a global fit not ok in both epochs raises no radius or centre alert, and the reason says
    # so; span and crown (local fits) stand
    reason = np.array([r if ok_ else (f"{r}; " if r else "") + NO_FIT_NOTE
                       for r, ok_ in zip(reason, fit_ok)], dtype=object).reshape(-1)
    # a chain of arcs (or a failed fit) not ok in both epochs: its radius and centre mean nothing;
    # a circle or ellipse that fits poorly keeps its robust centre (a whole-tunnel move shows)
    # but raises no radius or centre alert
    failed = ~np.isin(m.status_new, ("ok", "poor_fit")) | ~np.isin(m.status_old, ("ok", "poor_fit"))
    meaningless = ~fit_ok & ((fit == "arcs") | np.asarray(failed))
    blank = lambda v: v.where(~meaningless)  # noqa: E731
    dr, se_dr, dx, dy, shift, se_shift = map(blank, (dr, se_dr, dx, dy, shift, se_shift))
    dov = blank(m.ovalisation_new - m.ovalisation_old)
    res = pd.DataFrame({
        "station": m.station, "ring": m.ring, "fit": fit, "r_old": m.r_old, "r_new": m.r_new,
        "dr": dr, "se_dr": se_dr, "dx_c": dx, "dy_c": dy, "centre_shift": shift,
        "se_centre_shift": se_shift, "ovalisation_old": m.ovalisation_old,
        "ovalisation_new": m.ovalisation_new, "dovalisation": dov,
        "se_dovalisation": blank(pd.Series(se_dov, index=m.index)),
        "span_old": col("span_old"), "span_new": col("span_new"), "d_span": d_span,
        "se_d_span": se_span, "crown_old": col("crown_old"), "crown_new": col("crown_new"),
        "d_crown": d_crown, "se_d_crown": se_crown, "span_crown_note": note,
        "alert": any_alert, "reason": reason,
    })
    path = write_table(conform(res, EPOCH_CHANGE), out / "epoch_change.parquet")
    from tunnelclean.report.plots import plot_epoch_change, plot_span_crown

    plot_epoch_change(res, out / "epoch_change.png", p.threshold)
    ok = res[fit_ok]

    def detectable(se):      # where there is a change: the threshold or sigma SEs, the larger
        se = pd.Series(se, index=res.index)
        return np.fmax(p.threshold, p.sigma_factor * se).where(se.notna())

    def mm(values, how):
        v = values.dropna()
        return float(1000 * how(v)) if len(v) else float("nan")

    summary = {"table": str(path), "stations": int(len(res)), "stations_fit_ok": int(len(ok)),
               "alerts": int(res.alert.sum()), "fit": fit, "frame_id": frame,
               "span_crown_not_compared": int((apart_span | apart_crown).sum()),
               "max_abs_dr_mm": mm(ok.dr.abs(), np.max),
               "median_d_crown_mm": mm(res.d_crown, np.median),
               "median_d_span_mm": mm(res.d_span, np.median),
               "max_abs_d_span_mm": mm(res.d_span.abs(), np.max),
               "max_abs_d_crown_mm": mm(res.d_crown.abs(), np.max),
               "threshold_mm": 1000 * p.threshold, "sigma_factor": p.sigma_factor,
               # the smallest change that can alert at a typical station (threshold and sigma)
               "detectable_d_span_mm": mm(detectable(se_span), np.median),
               "detectable_d_crown_mm": mm(detectable(se_crown), np.median)}
    if np.isfinite(res.d_span).any() or np.isfinite(res.d_crown).any():
        plot_span_crown({"old": old, "new": new}, out / "span_crown.png", change=res)
    summary["source"] = src
    summary.update(compare_angles(p, old, new, out))
    # which table was the earlier: swapped arguments flip every sign, so the folder says it
    record = {"old": str(Path(p.old).absolute()), "new": str(Path(p.new).absolute()),
              **hashes,
              "threshold_m": p.threshold, "sigma_factor": p.sigma_factor, "summary": summary}
    with atomic_path(out / "compare.json") as tmp:
        tmp.write_text(strict_json(record))
    summary["record"] = str(out / "compare.json")
    return summary


def _read_sections(path: Path) -> pd.DataFrame:
    import pyarrow as pa
    import pyarrow.parquet as pq

    check_input_file(path)
    try:
        df = pq.read_table(path).to_pandas()
    except (OSError, pa.ArrowInvalid) as exc:
        raise InputFileError(path, f"is not a readable Parquet table ({exc})") from None
    missing = {"station", "fit", "source", "status", "r"} - set(df.columns)
    if missing:
        raise InputFileError(path, f"is not a sections table (no {', '.join(sorted(missing))})",
                             "give the sections.parquet of a sections or inspect run")
    return df


def _frames(df: pd.DataFrame) -> set:
    return set(df.frame_id.dropna()) if "frame_id" in df else set()


def _common_frame(p: CompareParams, old: pd.DataFrame, new: pd.DataFrame) -> str | None:
    """The one frame both tables were cut in; refuse two frames (the change would be the fits',
    not the tunnel's). Tables from before frames were recorded pass with a warning."""
    a, b = _frames(old), _frames(new)
    if not a or not b:
        log.warning("%s does not record the frame it was cut in; the change assumes both "
                    "tables share one", p.old if not a else p.new)
        return next(iter(a or b), None)
    if a != b or len(a) != 1:
        raise InputFileError(
            p.new, f"was cut in frame {', '.join(sorted(b))}, {Path(p.old).name} of "
            f"{Path(p.old).parent} in frame {', '.join(sorted(a))}",
            f"re-run sections on the later scan with --centreline "
            f"{Path(p.old).parent / 'centreline.json'}; inspect does this for every epoch of one "
            "--tunnel")
    return next(iter(a))


_FIT_ORDER = ("arcs", "circle", "ellipse")


def _common_fit(p: CompareParams, old: pd.DataFrame, new: pd.DataFrame) -> str:
    """The fit both tables hold (arcs before circle before ellipse)."""
    both = set(old.fit.dropna()) & set(new.fit.dropna())
    for f in _FIT_ORDER:
        if f in both:
            return f
    raise InputFileError(p.new, f"holds {', '.join(sorted(set(new.fit.dropna()))) or 'no'} "
                         f"fits, {Path(p.old).name} holds "
                         f"{', '.join(sorted(set(old.fit.dropna()))) or 'none'}",
                         "fit both epochs alike (sections --fit)")


#: A degree is compared only where the epoch with fewer points in it (relative to its median
#: degree at the station) holds at least this share of the other's (``n_old`` / ``n_new`` in
#: angle_change.parquet).
ANGLE_SUPPORT_RATIO = 0.5


def _with_a_neighbour(station, angle, passes, sign) -> np.ndarray:
    """A degree's alert stands where the degree next to it (one degree either side, the same
    station) passes the rule too, with the same sign: a lining deforms over more than one
    degree (5 cm at 3 m), while a degree's median on a rough lining, from 5-15 points, passes
    a 3-sigma test by chance about once per station (ringo's two random halves of one scan,
    no change: 308 single-degree alerts, 4 with a neighbour; benchmarks/bench_epochs_split.py)."""
    key = {(s, int(round(a)) % 360): sg for s, a, ok, sg in zip(station, angle, passes, sign) if ok}
    return np.array([ok and any(key.get((s, (int(round(a)) + d) % 360)) == sg for d in (-1, 1))
                     for s, a, ok, sg in zip(station, angle, passes, sign)], dtype=bool)


def compare_angles(p: CompareParams, old: pd.DataFrame, new: pd.DataFrame, out: Path) -> dict:
    """The per-degree change between two epochs, from the ``deviation.parquet`` beside each
    sections table: radius about the pole new - old (m, + outward), its combined standard
    error, and the alert rule of the radius (where both epochs see the degree alike:
    :data:`ANGLE_SUPPORT_RATIO`; and a neighbouring degree passes too). Both runs must share
    the pole (and so the centreline and design centre); otherwise no table, and the reason is
    returned."""
    import pyarrow.parquet as pq

    paths = [Path(p.old).parent / "deviation.parquet", Path(p.new).parent / "deviation.parquet"]
    if not all(q.is_file() for q in paths):
        return {"angle_change": None,
                "angle_change_note": "no deviation.parquet beside both tables"}
    tabs = []
    for q, secs in zip(paths, (old, new)):
        d = pq.read_table(q).to_pandas()
        srcs = list(secs.source.dropna().unique()) if "source" in secs else []
        pick = srcs[0] if srcs and srcs[0] in set(d.source) else \
            (d.source.iloc[0] if len(d) else None)
        tabs.append(d[d.source == pick])
    o, n = tabs
    if not len(o) or not len(n):
        return {"angle_change": None, "angle_change_note": "an empty deviation table"}
    poles = [(t.pole_x.iloc[0], t.pole_y.iloc[0]) for t in tabs]
    if np.hypot(poles[0][0] - poles[1][0], poles[0][1] - poles[1][1]) > 1e-3:
        note = f"the runs measure angles about different poles {poles[0]} and {poles[1]}"
        log.warning("no per-degree change: %s", note)
        return {"angle_change": None, "angle_change_note": note}
    by_ring = o.ring.notna().all() and n.ring.notna().all()
    if by_ring:
        m = n.merge(o, on=["ring", "angle_deg"], suffixes=("_new", "_old"))
        m["station"] = m.station_new
    else:
        so, un = np.unique(o.station.to_numpy()), np.unique(n.station.to_numpy())
        near = so[np.abs(so[None, :] - un[:, None]).argmin(axis=1)]
        near = np.where(np.abs(near - un) <= p.station_tolerance, near, np.nan)
        n = n.assign(station_old=n.station.map(dict(zip(un, near))))
        m = n.merge(o.rename(columns={"station": "station_old"}), on=["station_old", "angle_deg"],
                    suffixes=("_new", "_old"))
    change = m.radius_new - m.radius_old
    se = np.hypot(m.se_deviation_new, m.se_deviation_old)
    # a degree one epoch sees with under half the other's points compares different parts of
    # the surface (a fixture kept in one epoch, removed or occluded in the other): no alert.
    # Counts are relative to each epoch's median degree at the station, so an epoch scanned
    # sparser throughout (another resolution, range or slab) is still compared
    rel = [m[c] / m.groupby("station")[c].transform("median") for c in ("n_points_new",
                                                                          "n_points_old")]
    alike = (np.minimum(*rel) >= ANGLE_SUPPORT_RATIO * np.maximum(*rel)).to_numpy()
    passes = alike & (change.abs() > p.threshold) & (change.abs() > p.sigma_factor * se)
    res = pd.DataFrame({
        "station": m.station, "ring": m.ring if by_ring else pd.NA, "angle_deg": m.angle_deg,
        "radius_old": m.radius_old, "radius_new": m.radius_new, "change": change,
        "se_change": se, "n_old": m.n_points_old, "n_new": m.n_points_new, "compared": alike,
        "alert": _with_a_neighbour(m.station.to_numpy(), m.angle_deg.to_numpy(),
                                   np.asarray(passes, bool), np.sign(change.to_numpy()))})
    path = write_table(conform(res, ANGLE_CHANGE), out / "angle_change.parquet")
    from tunnelclean.report.plots import plot_deviation_map

    if len(res):
        plot_deviation_map(res.rename(columns={"change": "deviation"}), out / "angle_change.png",
                           title="radial change between epochs (+ outward)")
    return {"angle_change": str(path), "angle_alerts": int(res.alert.sum()),
            "angle_support_changed": int((~alike).sum())}
