"""Flow: one inspection campaign of one tunnel, end to end.

the denoise stages (:mod:`tunnelclean.denoise.sequence`: ingest -> axis -> tile -> voxel and
inference per tile (Dask) -> merge -> outputs) -> sections -> comparison with the previous epoch
of the same tunnel (when there is one) -> report.

Every run writes to its own folder ``<runs>/<tunnel>/<epoch>/<run id>/`` (its outputs are its own
files, reflinked or copied from the content-addressed cache ``<runs>/.cache``), so two runs at once
never touch each other's files, an edit of one run's file changes no other, and a re-run with only
the section spacing changed reuses the cached inference. Every epoch of a tunnel is cut in one
reference frame, ``<runs>/<tunnel>/reference/`` (geometry.frame).
"""
from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import time
import uuid
from pathlib import Path

from prefect import flow, get_run_logger, task
from prefect.artifacts import (create_link_artifact, create_markdown_artifact,
                               create_table_artifact)

from tunnelclean_flows.pipeline import denoise_stages, stage
from tunnelclean_flows.runners import dask_runner, deployment_runner
from tunnelclean_schemas.inspect import InspectParams
from tunnelclean_tasks.cached_stages import key_of
from tunnelclean.denoise.sequence import RunRequest
from tunnelclean.io import file_hash, resolve_scan
from tunnelclean.io.common import check_room
from tunnelclean.io.publish import space_needed
from tunnelclean.report.html import (primary_fit, sections_headline, write_report,
                                     write_tunnel_index)
from tunnelclean.report.markdown import inspection_markdown, read_sections, section_rows

__all__ = ["inspect_flow", "run_inspect", "find_previous", "resolve_scan"]


def find_previous(runs: Path, tunnel: str, epoch: str) -> Path | None:
    """The newest completed run of an earlier epoch of the same tunnel."""
    base = Path(runs) / tunnel
    best = None
    for rj in base.glob("*/*/run.json"):
        try:
            r = json.loads(rj.read_text())
        except ValueError:
            continue
        if r.get("status") != "complete" or r["epoch"] >= epoch:
            continue
        if best is None or (r["epoch"], r["finished"]) > (best[0], best[1]):
            best = (r["epoch"], r["finished"], rj.parent)
    return best[2] if best else None


def _lining_codes(scheme_name: str) -> list[int] | None:
    """The lining's class codes when the scheme keeps more than the lining (the clean cloud of
    the full and dpt schemes holds the pavement too, which no section fit may take for lining)."""
    from tunnelclean.labels import get_scheme

    scheme = get_scheme(scheme_name)
    if set(scheme.keep) == {"lining"}:
        return None
    return [int(scheme.codes[scheme.index("lining")])]


def _place(src: Path, dst: Path) -> None:
    """Put a cached file into a run folder as the run's own file: a reflink (copy-on-write clone,
    on file systems that have them) or a copy, never a hard link. Runs share the cache, not their
    files: an edit of one run's output in place changes neither the cache nor another run."""
    import fcntl

    dst.parent.mkdir(parents=True, exist_ok=True)
    mode = src.stat().st_mode
    if mode & 0o222:            # the cache is never edited in place (its file record checks it)
        os.chmod(src, mode & ~0o222)
    tmp = dst.with_name(f".{dst.name}.placing")
    try:
        with open(src, "rb") as fi, open(tmp, "wb") as fo:
            try:
                fcntl.ioctl(fo.fileno(), _FICLONE, fi.fileno())
            except OSError:
                shutil.copyfileobj(fi, fo, 16 << 20)
        shutil.copystat(src, tmp)
        os.chmod(tmp, os.stat(tmp).st_mode | 0o200)
        os.replace(tmp, dst)
    finally:
        if tmp.exists():
            tmp.unlink()


#: Linux's FICLONE ioctl: clone a file's extents (btrfs, XFS with reflink, bcachefs...).
_FICLONE = 0x40049409


def _names_for(scan: Path, cached: dict) -> dict:
    """Output file names of this run's scan: the cache may hold outputs of the same content
    under an earlier scan's name (its key is the content, not the name)."""
    stem = cached.get("labelled", next(iter(cached.values()), "")).split(".labelled")[0]
    return {k: (scan.stem + v[len(stem):] if stem and v.startswith(stem + ".") else v)
            for k, v in cached.items()}


@task(name="compare-epochs")
def compare_stage(old_sections: str, new_sections: str, out: str, threshold: float, fit: str) -> dict:
    from tunnelclean_schemas.sections import CompareParams
    from tunnelclean.section_tables import compare_epochs

    return compare_epochs(CompareParams(old=old_sections, new=new_sections, out=out,
                                        threshold=threshold, fit=fit if fit != "both" else "circle"))


def _record_failure(run: Path, record: dict, exc: BaseException, t0: float) -> None:
    """A failed run says so: ``run.json`` gets ``failed`` and the error's one line, and the
    tunnel's index lists it (a record left at ``running`` would look alive forever)."""
    from tunnelclean.report.html import write_tunnel_index

    text = " ".join(str(exc).split()) or type(exc).__name__
    record.update(status="failed", error=f"{type(exc).__name__}: {text}"[:2000],
                  total_s=time.perf_counter() - t0,
                  finished=dt.datetime.now(dt.timezone.utc).isoformat())
    try:
        tmp = run / ".run.json.tmp"
        tmp.write_text(json.dumps(record, indent=1, default=str))
        os.replace(tmp, run / "run.json")
        write_tunnel_index(run.parent.parent)
    except Exception as err:   # the original error is the one to report
        get_run_logger().warning("could not record the failure in %s: %s", run, err)


def reference_frame(params: InspectParams, tunnel_dir: Path, own_centreline: str) -> dict:
    """The frame this inspection's sections are cut in, and the fit they take: the tunnel's
    reference (its first inspection's centreline, or the ``--alignment`` it was given) where
    there is one, after checking the scan lies on it; else this run's alignment or own axis,
    which becomes the reference once the run's sections are done (``new``: True)."""
    from tunnelclean.errors import ConfigError
    from tunnelclean.geometry.frame import (check_on_reference, frame_id, load_alignment,
                                            read_reference)

    own = load_alignment(own_centreline)
    ref = read_reference(tunnel_dir)
    given = load_alignment(params.alignment) if params.alignment is not None else None
    if ref is not None:
        cl = load_alignment(ref["centreline"])
        if given is not None and frame_id(given) != ref["frame_id"]:
            raise ConfigError(
                f"{params.alignment}: tunnel {params.tunnel!r} already has a reference frame "
                f"({ref['centreline']}, from {ref.get('made_from', 'an earlier run')}); another "
                "alignment would make this epoch incomparable with the others. Leave out "
                f"--alignment, or remove {Path(ref['centreline']).parent} to start a new "
                "reference")
        check_on_reference(cl, own, str(params.input))
        fit = params.fit if params.fit != "auto" else ref.get("fit", "auto")
        return {"centreline": ref["centreline"], "frame_id": ref["frame_id"], "fit": fit,
                "source": f"the tunnel's reference ({ref.get('made_from', '?')})", "new": False}
    if given is not None:
        check_on_reference(given, own, str(params.input))
        return {"centreline": str(params.alignment), "frame_id": frame_id(given),
                "fit": params.fit, "source": f"the alignment {params.alignment}", "new": True}
    return {"centreline": own_centreline, "frame_id": frame_id(own), "fit": params.fit,
            "source": "this scan's own axis (the tunnel's first inspection)", "new": True}


@task(name="report")
def report_stage(run_dir: str, record: dict, class_names: dict, keep_codes: list,
                 max_points: int) -> dict:
    """The run's reports (``report.html``, ``report.md``), and Prefect artifacts: summary,
    section table, links to the HTML report and the outputs. ``class_names``: LAS code -> class
    of the run's scheme; ``keep_codes``: the classes of the cleaned cloud."""
    run = Path(run_dir)
    sec = read_sections(run)
    md = inspection_markdown(record, sec)
    (run / "report.md").write_text(md)
    page = write_report(run, record, class_names, keep_codes, max_points=max_points,
                        seed=(record.get("params") or {}).get("seed", 0))
    key = f"{record['tunnel']}-{record['epoch']}".lower().replace("_", "-").replace(".", "-")
    try:
        create_link_artifact(page.resolve().as_uri(), link_text=page.name, key=f"report-{key}",
                             description="the inspection report: open it in a browser")
        create_markdown_artifact(md, key=f"inspection-{key}", description="inspection summary")
        create_table_artifact(section_rows(sec), key=f"sections-{key}",
                              description="cross-section fits")
        for kind, name in record["outputs"].items():
            create_link_artifact(f"file://{(run / name).resolve()}", link_text=name,
                                 key=f"{kind}-{key}")
    except Exception as exc:  # artifacts are a courtesy; the files are the product
        get_run_logger().warning("could not create artifacts: %s", exc)
    return {"report": str(page), "report_md": str(run / "report.md"),
            "sections_summary": sections_headline(sec, primary_fit(record))}


@task(name="tunnel-index")
def index_stage(tunnel_dir: str) -> str:
    """The tunnel's ``index.html``: every complete run, newest epoch first; a link artifact."""
    page = write_tunnel_index(tunnel_dir)
    try:
        name = Path(tunnel_dir).name.lower().replace("_", "-").replace(".", "-")
        create_link_artifact(page.resolve().as_uri(), link_text=f"{Path(tunnel_dir).name}/"
                             f"{page.name}", key=f"index-{name}",
                             description="every inspection of this tunnel")
    except Exception as exc:  # a courtesy, as in report_stage
        get_run_logger().warning("could not create the index artifact: %s", exc)
    return str(page)


@flow(name="inspect", task_runner=deployment_runner())
def inspect_flow(params: InspectParams) -> dict:
    """Run one inspection; returns the run record (also ``run.json`` in the run folder)."""
    from tunnelclean._version import code_version
    from tunnelclean.denoise.ops import peak_rss_mb

    log = get_run_logger()
    t0 = time.perf_counter()
    scan = resolve_scan(params.input)
    epoch = params.epoch or dt.datetime.fromtimestamp(scan.stat().st_mtime, dt.timezone.utc
                                                      ).strftime("%Y-%m-%d")
    run_id = f"{dt.datetime.now(dt.timezone.utc).strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:6]}"
    runs = Path(params.runs)
    check_room(runs, space_needed(scan, work_files=True), "the stage cache and outputs")
    run = runs / params.tunnel / epoch / run_id
    run.mkdir(parents=True)
    cache = runs / ".cache"
    record = {"tunnel": params.tunnel, "epoch": epoch, "run_id": run_id, "input": str(scan),
              "params": params.model_dump(mode="json"), "status": "running",
              "code_version": code_version()}
    (run / "run.json").write_text(json.dumps(record, indent=1))
    try:
        timings = {}

        from prefect.artifacts import create_progress_artifact, update_progress_artifact

        try:
            progress_id = create_progress_artifact(0.0, description="tiles segmented")
        except Exception:
            progress_id = None

        def progress(event):
            if _PROGRESS_SINK is not None:
                _PROGRESS_SINK(event)
            if progress_id is not None and event.stage == "inference" and event.total:
                try:
                    update_progress_artifact(progress_id, 100.0 * event.done / event.total)
                except Exception:
                    pass

        ts = time.perf_counter()
        res = denoise_stages(RunRequest.of_inspection(params, scan), cache, params.refresh,
                             progress=progress)
        timings["denoise"] = time.perf_counter() - ts
        outs = res.outputs
        names = _names_for(scan, outs.names)
        for kind, path in outs.paths.items():
            _place(Path(path), run / names[kind])
        ts = time.perf_counter()
        frame = reference_frame(params, runs / params.tunnel, res.axis.centreline)
        sec_params = {"input": str(run / names["clean"]), "source": "clean",
                      "compare_with": str(scan), "compare_source": "raw",
                      "spacing": params.section_spacing, "thickness": params.section_thickness,
                      "by_ring": params.by_ring, "fit": frame["fit"],
                      "design_radius": params.design_radius,
                      "centreline": frame["centreline"]}
        lining = _lining_codes(res.method.scheme)
        if lining:          # the clean cloud also holds the pavement / track bed: fit the lining alone
            sec_params.update(lining_only=True, lining_codes=lining)
        if params.n_arcs is not None:
            sec_params["n_arcs"] = params.n_arcs
        if params.design is not None:       # the key holds the design file's content
            sec_params["design"] = str(params.design)
        k_sec = key_of("sections", res.keys["outputs"], res.ingest.sha256,
                       {**{k: file_hash(v) if k == "design" else v for k, v in sec_params.items()
                           if k not in ("input", "compare_with", "centreline")},
                        "frame_id": frame["frame_id"]})
        _say("sections", 0)
        secs = stage("sections", params.refresh, str(cache / "sections" / k_sec))(
            k_sec, str(cache / "sections" / k_sec),
                                                 {**sec_params, "run_id": k_sec})
        timings["sections"] = time.perf_counter() - ts
        _say("sections", 1)
        for f in Path(secs["out"]).iterdir():
            if not f.name.startswith("."):
                _place(f, run / f.name)
        if frame["new"]:
            from tunnelclean.geometry.frame import load_alignment, write_reference

            made = {"made_from": f"epoch {epoch}, run {run_id}", "source": frame["source"],
                    "fit": secs["fit"]}
            ref = write_reference(runs / params.tunnel, load_alignment(frame["centreline"]), made)
            if ref["frame_id"] != frame["frame_id"]:
                log.warning("another run made the tunnel's reference first; this epoch was cut in "
                            "its own frame and will not compare with the others")
        log.info("sections cut in %s (frame %s), %s fits: %s", frame["source"], frame["frame_id"],
                 secs["fit"], secs.get("fit_reason", ""))
        from tunnelclean.labels import get_scheme
        from tunnelclean.denoise.run import class_counts

        record.update(
            points=res.tiles.n, input_sha256=res.ingest.sha256, method=res.method.describe,
            **class_counts(get_scheme(res.method.scheme), outs.counts),
            outputs=names, sections="sections.parquet", qa=res.qa,
            frame={"frame_id": frame["frame_id"], "source": frame["source"],
                   "reference": str(runs / params.tunnel / "reference")},
            sections_fit=secs["fit"], sections_fit_reason=secs.get("fit_reason"),
            stage_keys={**res.keys, "sections": k_sec})
        if res.qa["status"] == "suspect":
            log.warning("the result is suspect: %s", "; ".join(res.qa["reasons"]))
        prev = find_previous(runs, params.tunnel, epoch)
        if prev is not None and (prev / "sections.parquet").exists():
            ts = time.perf_counter()
            _say("compare", 0)
            cmp = compare_stage(str(prev / "sections.parquet"), str(run / "sections.parquet"),
                                str(run / "comparison"), params.alert_threshold, secs["fit"])
            timings["compare"] = time.perf_counter() - ts
            _say("compare", 1)
            record["comparison"] = {**cmp, "previous_run": str(prev),
                                    "previous_epoch": json.loads((prev / "run.json").read_text())["epoch"]}
        record["timings_s"] = timings
        ts = time.perf_counter()
        _say("report", 0)
        scheme = get_scheme(res.method.scheme)
        rep = report_stage(str(run), record, dict(zip(scheme.codes, scheme.classes)),
                           [scheme.codes[scheme.index(c)] for c in scheme.keep], params.report_points)
        timings["report"] = time.perf_counter() - ts
        _say("report", 1)
        record.update(reports={"html": Path(rep["report"]).name, "md": Path(rep["report_md"]).name},
                      sections_summary=rep["sections_summary"])
        record.update(status="complete", total_s=time.perf_counter() - t0, peak_rss_mb=peak_rss_mb(),
                      finished=dt.datetime.now(dt.timezone.utc).isoformat())
        tmp = run / ".run.json.tmp"
        tmp.write_text(json.dumps(record, indent=1, default=str))
        os.replace(tmp, run / "run.json")
        index = index_stage(str(runs / params.tunnel))
        log.info("inspection %s/%s done in %.1f s: %s", params.tunnel, epoch, record["total_s"], run)
        return {"run_dir": str(run), **{k: record[k] for k in ("tunnel", "epoch", "run_id", "points",
                                                                "counts_by_class", "total_s")},
                "comparison": record.get("comparison"), "timings_s": timings, "qa": record["qa"],
                "report": rep["report"], "index": index}
    except BaseException as exc:
        _record_failure(run, record, exc, t0)
        raise


#: Where this process's inspection reports its stages (the CLI's progress display); a flow's
#: parameters cannot carry a callable, and the flow runs in the process that calls it.
_PROGRESS_SINK = None


def _say(stage: str, done: int) -> None:
    if _PROGRESS_SINK is not None:
        from tunnelclean.denoise.sequence import Progress

        _PROGRESS_SINK(Progress(stage, done))


def run_inspect(params: InspectParams, progress=None) -> dict:
    """Run the inspect flow here; ``progress`` gets each stage's
    :class:`tunnelclean.denoise.sequence.Progress` events (the denoise stages, then sections,
    compare and report)."""
    global _PROGRESS_SINK
    _PROGRESS_SINK = progress
    try:
        runner = dask_runner(params.workers, params.dask_address)
        return inspect_flow.with_options(task_runner=runner)(params)
    finally:
        _PROGRESS_SINK = None
