"""The inspection's short report in Markdown (``report.md`` in a run folder, and the Prefect
summary artifact), and the rows of its section-fit table artifact."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tunnelclean.geometry.extremes import POSITION_TOLERANCE

__all__ = ["read_sections", "qa_line", "inspection_markdown", "section_rows", "SECTION_COLUMNS",
           "code"]

#: The section-fit columns the table artifact shows.
SECTION_COLUMNS = ["station", "ring", "source", "fit", "status", "r", "se_r", "x_c", "y_c",
                   "span", "se_span", "crown", "se_crown", "rmse", "n_points"]


def read_sections(run_dir: str | Path):
    """A run's ``sections.parquet`` as a pandas DataFrame."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(run_dir) / "sections.parquet").to_pandas()


def qa_line(qa: dict | None) -> str:
    """The guard's verdict as one Markdown list item."""
    if not qa:
        return "- guard: not run"
    line = (f"- guard: **{qa['status']}** (surface removed {100 * qa['surface_removed']:.1f} %, "
            f"{qa['stations_flagged']} of {qa['stations_judged']} stations flagged)")
    if qa["status"] == "suspect":
        line += ": " + "; ".join(qa["reasons"])
    return line


def finite_number(d: dict, key: str) -> bool:
    """``d[key]`` is a number and finite (a record read back from run.json holds null there)."""
    v = d.get(key)
    return isinstance(v, (int, float)) and bool(np.isfinite(v))


def max_dr_text(cmp: dict) -> str:
    """"max |dr| X mm" of a comparison, or why there is none (no station whose fit is ok in
    both epochs: NaN is not a number a reader should see)."""
    if not finite_number(cmp, "max_abs_dr_mm"):
        return "max |dr|: none (no station with a good fit in both epochs)"
    return f"max |dr| {cmp['max_abs_dr_mm']:.1f} mm"


def change_figures(cmp: dict) -> str:
    """The figures of an epoch comparison after its alert count, one text for the console, the
    reports and the index: median and largest span and crown changes, the change an alert
    needs at a typical station (the threshold or 3 standard errors, whichever is larger: smaller
    changes cannot be told from the measurement's scatter), per-degree alerts, and the stations
    whose span or crown was not compared."""
    medians = [f"{w} change {cmp[f'median_{k}_mm']:+.1f} mm" for k, w in
               (("d_crown", "crown"), ("d_span", "span")) if finite_number(cmp, f"median_{k}_mm")]
    parts = ["median " + ", ".join(medians)] if medians else []
    largest = [f"|{k}| {cmp[f'max_abs_{k}_mm']:.1f} mm" for k in ("d_span", "d_crown")
               if finite_number(cmp, f"max_abs_{k}_mm")]
    parts += ["max " + ", ".join(largest)] if largest else []
    need = [f"{w} {cmp[f'detectable_{k}_mm']:.1f} mm" for k, w in
            (("d_span", "span"), ("d_crown", "crown")) if finite_number(cmp, f"detectable_{k}_mm")]
    if need:
        sigma = cmp.get("sigma_factor", 3)
        parts.append("an alert needs a change of about " + ", ".join(need)
                     + f" (the threshold or {sigma:g} SE at the median station)")
    if isinstance(cmp.get("angle_alerts"), int):
        parts.append(f"{cmp['angle_alerts']} per-degree alert(s)")
    if cmp.get("span_crown_not_compared"):
        parts.append(f"span or crown not compared at {cmp['span_crown_not_compared']} stations "
                     f"(measured at positions more than {POSITION_TOLERANCE:g} m apart)")
    return "; ".join(parts)


def code(text) -> str:
    """``text`` as one Markdown code span, whatever backticks it holds (a file name with
    backticks must not end the span and let the rest through as Markdown or HTML)."""
    import re

    text = str(text).replace("\n", " ").replace("\r", " ")
    fence = "`" * (max((len(m) for m in re.findall(r"`+", text)), default=0) + 1)
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def inspection_markdown(record: dict, sec) -> str:
    """``report.md`` of an inspection: the run record (run.json's fields) and its sections."""
    from tunnelclean.report.html import primary_fit, sections_headline, sections_text

    counts = record["counts_by_class"]
    head = sections_headline(sec, primary_fit(record))
    medians = ", ".join(f"{name} median {head[key]:.4f} m" for name, key in
                        (("radius", "r_median_m"), ("span", "span_median_m"),
                         ("crown", "crown_median_m")) if head[key] is not None)
    frame = record.get("frame") or {}
    lines = [f"# Inspection {record['tunnel']} / {record['epoch']} (run {record['run_id']})", "",
             f"- scan: {code(record['input'])} ({record['points']:,} points, sha256 "
             f"`{record['input_sha256'][7:19]}`)",
             f"- method: {code(record['method']['method'])} / model "
             f"{code(record['method'].get('model', ''))}",
             "- points per class: " + ", ".join(f"{k} {v:,}" for k, v in counts.items()),
             qa_line(record.get("qa")),
             f"- sections: {sections_text(head)}" + (f"; {medians}" if medians else ""),
             "- stage times (s): " + ", ".join(f"{k} {v:.1f}" for k, v in record["timings_s"].items())]
    if frame:
        lines.insert(-1, f"- reference frame: {frame.get('source', '')} (frame "
                         f"`{frame.get('frame_id', '')}`); fit: "
                         f"{record.get('sections_fit_reason') or head['fit']}")
    cmp = record.get("comparison")
    if cmp:
        figures = change_figures(cmp)
        lines.append(f"- against {cmp['previous_epoch']}: {cmp['alerts']} alert(s) over "
                     f"{cmp['stations']} stations, {max_dr_text(cmp)}"
                     + (f"; {figures}" if figures else "")
                     + ("; see `span_crown_note` in epoch_change.parquet"
                        if cmp.get("span_crown_not_compared") else ""))
    else:
        lines.append("- no earlier epoch of this tunnel to compare with")
    return "\n".join(lines) + "\n"


def section_rows(sec, limit: int = 500) -> list[dict]:
    """The first ``limit`` section fits as plain records (rounded to 0.01 mm; NaN as None)."""
    head = sec[[c for c in SECTION_COLUMNS if c in sec]].head(limit)
    rounded = head.round(5)
    num = rounded.select_dtypes("number").columns
    rounded[num] = rounded[num] + 0.0          # -0.0 (a station a hair below 0) reads as 0.0
    return rounded.astype(object).where(head.notna(), None).to_dict("records")
