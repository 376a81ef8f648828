"""The inspection's short report in Markdown (``report.md`` in a run folder, and the Prefect
summary artifact), and the rows of its section-fit table artifact."""
from __future__ import annotations

from pathlib import Path

__all__ = ["read_sections", "qa_line", "inspection_markdown", "section_rows", "SECTION_COLUMNS"]

#: The section-fit columns the table artifact shows.
SECTION_COLUMNS = ["station", "ring", "fit", "status", "r", "se_r", "x_c", "y_c", "rmse",
                   "n_points"]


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


def inspection_markdown(record: dict, sec) -> str:
    """``report.md`` of an inspection: the run record (run.json's fields) and its sections."""
    ok = sec[sec.status == "ok"]
    counts = record["counts_by_class"]
    lines = [f"# Inspection {record['tunnel']} / {record['epoch']} (run {record['run_id']})", "",
             f"- scan: `{record['input']}` ({record['points']:,} points, sha256 "
             f"`{record['input_sha256'][7:19]}`)",
             f"- method: {record['method']['method']} / model `{record['method'].get('model', '')}`",
             "- points per class: " + ", ".join(f"{k} {v:,}" for k, v in counts.items()),
             qa_line(record.get("qa")),
             f"- sections: {len(sec)} ({len(ok)} good fits); radius median "
             f"{ok.r.median():.4f} m" if len(ok) else f"- sections: {len(sec)} (no good fit)",
             "- stage times (s): " + ", ".join(f"{k} {v:.1f}" for k, v in record["timings_s"].items())]
    arcs = ok[ok.fit == "arcs"] if "span" in ok else ok.iloc[:0]
    if len(arcs):
        lines.insert(-1, f"- arcs: span median {arcs.span.median():.4f} m, crown median "
                         f"{arcs.crown.median():.4f} m (deviation.parquet: per degree)")
    cmp = record.get("comparison")
    if cmp:
        lines.append(f"- against {cmp['previous_epoch']}: {cmp['alerts']} alert(s) over "
                     f"{cmp['stations']} stations, max |dr| {cmp['max_abs_dr_mm']:.1f} mm"
                     + (f", max |d_span| {cmp['max_abs_d_span_mm']:.1f} mm, max |d_crown| "
                        f"{cmp['max_abs_d_crown_mm']:.1f} mm" if "max_abs_d_span_mm" in cmp else ""))
    else:
        lines.append("- no earlier epoch of this tunnel to compare with")
    return "\n".join(lines) + "\n"


def section_rows(sec, limit: int = 500) -> list[dict]:
    """The first ``limit`` section fits as plain records (rounded to 0.01 mm; NaN as None)."""
    head = sec[SECTION_COLUMNS].head(limit)
    return head.round(5).astype(object).where(head.notna(), None).to_dict("records")
