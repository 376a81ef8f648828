"""One inspection of one tunnel, end to end, as a core function: the denoise stages -> sections
cut in the tunnel's reference frame -> comparison with the previous epoch (when there is one)
-> reports, all into the run's own folder ``<runs>/<tunnel>/<epoch>/<run id>/``.

:func:`run_inspection` holds the run: its folder, its record (``run.json``, built from the
denoise summary of :func:`tunnelclean.denoise.runners.build_summary`), the reference frame, the
sections request and its key, the previous epoch, the failure record. *How* each step executes
is the caller's :class:`InspectionSteps`: :class:`LocalSteps` runs them in this process with no
server and no stage cache (``inspect --engine local``); the inspect flow
(``tunnelclean_flows.inspection``) runs them as cached Prefect tasks on Dask and adds artifacts.

Every run writes to its own folder, so two runs at once never touch each other's files; an
edit of one run's file changes no other (files come from the cache as reflinks or copies,
:func:`place`). Every epoch of a tunnel is cut in one reference frame,
``<runs>/<tunnel>/reference/`` (:mod:`tunnelclean.geometry.frame`).
"""
from __future__ import annotations

import dataclasses
import datetime as dt
import json
import logging
import os
import shutil
import socket
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from tunnelclean.denoise.sequence import DenoiseRun, Progress, ProgressFn, RunRequest, key_of
from tunnelclean.errors import ConfigError, naming
from tunnelclean.io import file_hash, resolve_scan
from tunnelclean.io.common import check_room, strict_json
from tunnelclean.io.publish import space_needed
from tunnelclean.progress import reporting
from tunnelclean_schemas.inspect import InspectParams, epoch_order
from tunnelclean_schemas.tables import SECTIONS

__all__ = ["run_inspection", "InspectionSteps", "LocalSteps", "SectionsRequest", "find_previous",
           "reference_frame", "sections_request", "place", "names_for", "lining_codes",
           "write_reports", "record_failure", "compare_request", "inspect_local"]

log = logging.getLogger(__name__)


# --- the pieces: previous epoch, frame, names, placement -----------------------------------

def _complete_runs(runs: Path, tunnel: str):
    """(epoch, finished, run folder) of each completed run of a tunnel."""
    for rj in (Path(runs) / tunnel).glob("*/*/run.json"):
        try:
            r = json.loads(rj.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(r, dict) and r.get("status") == "complete" and "epoch" in r:
            yield str(r["epoch"]), str(r.get("finished", "")), rj.parent


def find_previous(runs: Path, tunnel: str, epoch: str) -> Path | None:
    """The newest completed run of an earlier epoch of the same tunnel (epochs in
    :func:`epoch_order`: numbers as numbers)."""
    earlier = [(epoch_order(e), f, d) for e, f, d in _complete_runs(runs, tunnel)
               if epoch_order(e) < epoch_order(epoch)]
    return max(earlier)[2] if earlier else None


def epoch_notes(runs: Path, tunnel: str, epoch: str) -> list[str]:
    """What an engineer must know about where this epoch falls among the tunnel's others: an
    epoch inspected again, or one that lies before epochs already compared with their own
    predecessors (their comparisons do not include this one)."""
    done = list(_complete_runs(runs, tunnel))
    notes = []
    same = sorted(d.name for e, _, d in done if e == epoch)
    if same:
        notes.append(f"epoch {epoch} already has run(s) {', '.join(same)}; this run is filed "
                     "beside them, and later epochs compare with the newest")
    later = sorted({e for e, _, _ in done if epoch_order(e) > epoch_order(epoch)}, key=epoch_order)
    if later:
        notes.append(f"epoch {epoch} lies before epoch(s) {', '.join(later)} already inspected: "
                     f"their comparisons were made without it; re-run the comparison of "
                     f"{later[0]} (tunnelclean run compare --from its run folder) to compare it "
                     "with this one")
    return notes


#: The path parameters of an inspection, recorded absolute so that ``run --from`` (or anyone
#: reading run.json) finds them from any working directory (a deployment runs in its own).
PATH_PARAMS = ("input", "runs", "design", "alignment")


def absolute_paths(params: dict) -> dict:
    """``params`` with its relative path parameters (and a model given as a folder that exists)
    made absolute against the current directory."""
    out = dict(params)
    for k in PATH_PARAMS:
        if out.get(k):
            out[k] = str(Path(out[k]).absolute())
    m = out.get("model")
    if isinstance(m, str) and m and not Path(m).is_absolute() and Path(m).exists():
        out["model"] = str(Path(m).absolute())
    return out


def lining_codes(scheme_name: str) -> list[int] | None:
    """The lining's class codes when the scheme keeps more than the lining (the clean cloud of
    the full and dpt schemes holds the pavement too, which no section fit may take for lining)."""
    from tunnelclean.labels import get_scheme

    scheme = get_scheme(scheme_name)
    if set(scheme.keep) == {"lining"}:
        return None
    return [int(scheme.codes[scheme.index("lining")])]


#: Linux's FICLONE ioctl: clone a file's extents (btrfs, XFS with reflink, bcachefs...).
_FICLONE = 0x40049409


def place(src: Path, dst: Path) -> None:
    """Put a cached file into a run folder as the run's own file: a reflink (copy-on-write clone,
    on file systems that have them) or a copy, never a hard link. Runs share the cache, not their
    files: an edit of one run's output in place changes neither the cache nor another run."""
    import fcntl

    src, dst = Path(src), Path(dst)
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


def names_for(scan: Path, names: dict) -> dict:
    """Output file names of this run's scan: a cache may hold outputs of the same content
    under an earlier scan's name (its key is the content, not the name)."""
    stem = names.get("labelled", next(iter(names.values()), "")).split(".labelled")[0]
    return {k: (scan.stem + v[len(stem):] if stem and v.startswith(stem + ".") else v)
            for k, v in names.items()}


def reference_frame(params: InspectParams, tunnel_dir: Path, own_centreline: str) -> dict:
    """The frame this inspection's sections are cut in, and the fit they take: the tunnel's
    reference (its first inspection's centreline, or the ``--alignment`` it was given) where
    there is one, after checking the scan lies on it; else this run's alignment or own axis,
    which becomes the reference once the run's sections are done (``new``: True)."""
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
        frame = {"centreline": ref["centreline"], "frame_id": ref["frame_id"], "fit": params.fit,
                 "source": f"the tunnel's reference ({ref.get('made_from', '?')})", "new": False,
                 "levels": ref.get("levels")}
        if params.fit == "auto" and ref.get("fit"):
            # every epoch takes the fit the first one chose, and says so (not "as asked")
            frame["fit"] = ref["fit"]
            frame["fit_reason"] = (f"{ref['fit']}, the tunnel's fit since "
                                   f"{ref.get('made_from', 'its first epoch')}"
                                   + (f" ({ref['fit_reason']})" if ref.get("fit_reason") else ""))
        return frame
    if given is not None:
        check_on_reference(given, own, str(params.input))
        return {"centreline": str(params.alignment), "frame_id": frame_id(given),
                "fit": params.fit, "source": f"the alignment {params.alignment}", "new": True,
                "levels": None}
    return {"centreline": own_centreline, "frame_id": frame_id(own), "fit": params.fit,
            "source": "this scan's own axis (the tunnel's first inspection)", "new": True,
            "levels": None}


@dataclass(frozen=True)
class SectionsRequest:
    """The sections of an inspection: the parameters of :class:`SectionsParams` (less ``out``)
    and the stage key that names them (the clean cloud's key, the frame and the fit options)."""

    params: dict
    key: str


def sections_request(params: InspectParams, res: DenoiseRun, clean: Path, scan: Path,
                     frame: dict) -> SectionsRequest:
    """What the sections of the clean cloud ``clean`` of run ``res`` ask, cut in ``frame``."""
    sec = {"input": str(clean), "source": "clean", "compare_with": str(scan),
           "compare_source": "raw", "spacing": params.section_spacing,
           "thickness": params.section_thickness, "by_ring": params.by_ring,
           "fit": frame["fit"], "design_radius": params.design_radius,
           "centreline": frame["centreline"]}
    if frame.get("levels"):     # span and crown where the tunnel's first epoch measured them
        sec["levels_from"] = frame["levels"]
    lining = lining_codes(res.method.scheme)
    if lining:          # the clean cloud also holds the pavement / track bed: fit the lining alone
        sec.update(lining_only=True, lining_codes=lining)
    if params.n_arcs is not None:
        sec["n_arcs"] = params.n_arcs
    if params.design is not None:       # the key holds the design file's content
        sec["design"] = str(params.design)
    key = key_of("sections", res.keys["outputs"], res.ingest.sha256,
                 {**{k: file_hash(v) if k in ("design", "levels_from") else v
                     for k, v in sec.items()
                     if k not in ("input", "compare_with", "centreline")},
                  "frame_id": frame["frame_id"],
                  "columns": SECTIONS.names})    # a cached table of another layout is not this one
    return SectionsRequest(sec, key)


def write_reports(run: Path, record: dict, max_points: int) -> dict:
    """The run's ``report.md`` and ``report.html``; returns their paths, the section table and
    the sections' headline (what the record's ``sections_summary`` holds)."""
    from tunnelclean.labels import get_scheme
    from tunnelclean.report.html import primary_fit, sections_headline, write_report
    from tunnelclean.report.markdown import inspection_markdown, read_sections

    scheme = get_scheme(record["scheme"])
    sec = read_sections(run)
    md = inspection_markdown(record, sec)
    tmp = run / ".report.md.tmp"
    tmp.write_text(md)
    os.replace(tmp, run / "report.md")
    page = write_report(run, record, dict(zip(scheme.codes, scheme.classes)),
                        [scheme.codes[scheme.index(c)] for c in scheme.keep],
                        max_points=max_points, seed=(record.get("params") or {}).get("seed", 0))
    return {"report": str(page), "report_md": str(run / "report.md"), "markdown": md,
            "sections": sec, "sections_summary": sections_headline(sec, primary_fit(record))}


def _write_record(run: Path, record: dict) -> None:
    tmp = run / ".run.json.tmp"
    tmp.write_text(strict_json(record))
    os.replace(tmp, run / "run.json")


def record_failure(run: Path, record: dict, exc: BaseException, t0: float,
                   logger: logging.Logger | logging.LoggerAdapter = log) -> None:
    """A failed run says so: ``run.json`` gets ``failed`` and the error's one line, and the
    tunnel's index lists it (a record left at ``running`` would look alive forever)."""
    from tunnelclean.report.html import write_tunnel_index

    text = " ".join(str(exc).split()) or type(exc).__name__
    error = f"{type(exc).__name__}: {text}"[:2000]
    if isinstance(exc, KeyboardInterrupt):
        error = "interrupted (Ctrl-C or SIGINT) before the run finished"
    record.update(status="failed", error=error,
                  total_s=time.perf_counter() - t0,
                  finished=dt.datetime.now(dt.timezone.utc).isoformat())
    try:
        _write_record(run, record)
        write_tunnel_index(run.parent.parent)
    except Exception as err:   # the original error is the one to report
        logger.warning("could not record the failure in %s: %s", run, err)


# --- how the steps execute ------------------------------------------------------------------

class InspectionSteps(Protocol):
    """How an inspection's steps execute (in this process, or as cached Prefect tasks)."""

    #: summary.json / run.json's "engine"
    engine: str
    log: logging.Logger | logging.LoggerAdapter

    def denoise(self, request: RunRequest, run: Path, progress: ProgressFn) -> tuple[DenoiseRun, dict]:
        """Run the denoise stages; returns the sequence's record and its stage timings (s)."""
        ...

    def place(self, src: Path, dst: Path) -> None:
        """Make ``src`` (an output of a step) the run's own file ``dst``."""
        ...

    def sections(self, request: SectionsRequest, run: Path) -> dict:
        """Cut and fit the sections; returns run_sections' record (its ``out`` holds the files)."""
        ...

    def compare(self, old: Path, new: Path, out: Path, threshold: float, fit: str) -> dict:
        """Compare two epochs' sections tables into ``out``."""
        ...

    def report(self, run: Path, record: dict, max_points: int) -> dict:
        """Write the reports (:func:`write_reports`)."""
        ...

    def index(self, tunnel_dir: Path) -> Path:
        """Write the tunnel's ``index.html``."""
        ...

    def done(self, run: Path) -> None:
        """Clean up after the run (work folders)."""
        ...


def compare_request(old: Path, new: Path, out: Path, threshold: float, fit: str):
    """The comparison of two epochs' sections tables, as the compare command takes it
    (:class:`CompareParams`; sections fitted ``both`` ways compare their circles)."""
    from tunnelclean_schemas.sections import CompareParams

    return CompareParams(old=old, new=new, out=out, threshold=threshold,
                         fit=fit if fit != "both" else "circle")


class LocalSteps:
    """Every step in this process, no server and no stage cache: the denoise stages in memory
    (or streamed, for LAS/LAZ above ``memory_points``) into a work folder inside the run folder,
    whose outputs are then moved into place."""

    engine = "local"
    log = log

    def __init__(self, params: InspectParams):
        self.params = params

    def _work(self, run: Path, name: str) -> Path:
        d = run / f".{name}-work"
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir()
        return d

    def denoise(self, request, run, progress):
        from tunnelclean.denoise.runners import MemoryRunner, StreamedRunner, should_stream
        from tunnelclean.denoise.sequence import run_sequence

        stream = should_stream(self.params.model_copy(update={"input": Path(request.input)}))
        work = self._work(run, "denoise")
        runner = (StreamedRunner if stream else MemoryRunner)(work)
        try:
            res = run_sequence(request, runner, progress)
        finally:
            runner.close()
        if res.axis.centreline is None:     # the in-memory axis: the frame needs it as a file
            from tunnelclean.geometry.frame import save_centreline

            path = save_centreline(runner.cl, work / "centreline.json")
            res = dataclasses.replace(res, axis=dataclasses.replace(res.axis,
                                                                    centreline=str(path)))
        return res, dict(runner.timer.stages)

    def place(self, src, dst):
        os.replace(src, dst)        # the work folder's files are this run's alone

    def sections(self, request, run):
        from tunnelclean.section_tables import run_sections
        from tunnelclean_schemas.sections import SectionsParams

        out = self._work(run, "sections")
        res = run_sections(SectionsParams.model_validate(
            {**request.params, "run_id": request.key, "out": str(out), "overwrite": True}))
        return {**res, "out": str(out)}

    def compare(self, old, new, out, threshold, fit):
        from tunnelclean.section_tables import compare_epochs

        return compare_epochs(compare_request(old, new, out, threshold, fit))

    def report(self, run, record, max_points):
        return write_reports(run, record, max_points)

    def index(self, tunnel_dir):
        from tunnelclean.report.html import write_tunnel_index

        return write_tunnel_index(tunnel_dir)

    def done(self, run):
        for name in ("denoise", "sections"):
            shutil.rmtree(run / f".{name}-work", ignore_errors=True)


# --- the run --------------------------------------------------------------------------------

def run_inspection(params: InspectParams, steps: InspectionSteps,
                   progress: ProgressFn | None = None) -> dict:
    """Run one inspection; returns its result (the record's headline fields, the run folder,
    the report and index paths); the full record is the run folder's ``run.json``.
    ``progress`` gets each stage's :class:`Progress` events (the denoise stages, then
    sections, compare and report)."""
    from tunnelclean._version import code_version
    from tunnelclean.denoise.runners import build_summary, peak_rss_mb

    def say(stage: str, done: int, total: int = 1) -> None:
        if progress is not None:
            progress(Progress(stage, done, total))

    t0 = time.perf_counter()
    scan = resolve_scan(params.input)
    epoch = params.epoch or dt.datetime.fromtimestamp(scan.stat().st_mtime, dt.timezone.utc
                                                      ).strftime("%Y-%m-%d")
    run_id = f"{dt.datetime.now(dt.timezone.utc).strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:6]}"
    runs = Path(params.runs)
    check_room(runs, space_needed(scan, work_files=True), "the stage cache and outputs")
    run = runs / params.tunnel / epoch / run_id
    run.mkdir(parents=True)
    record = {"tunnel": params.tunnel, "epoch": epoch, "run_id": run_id, "input": str(scan),
              "params": absolute_paths(params.model_dump(mode="json")), "status": "running",
              "engine": steps.engine, "code_version": code_version(),
              # who runs it: a later index marks the run interrupted once that process is gone
              "host": socket.gethostname(), "pid": os.getpid()}
    _write_record(run, record)
    placed = epoch_notes(runs, params.tunnel, epoch)     # before this run completes
    for note in placed:
        steps.log.warning("%s", note)
    try:
        timings = {}
        ts = time.perf_counter()
        with naming(scan):         # "not a tunnel" names the scan, as denoise's error does
            res, stage_timings = steps.denoise(RunRequest.of(params, input=scan), run,
                                               progress or (lambda e: None))
        timings["denoise"] = time.perf_counter() - ts
        names = names_for(scan, res.outputs.names)
        for kind, path in res.outputs.paths.items():
            steps.place(Path(path), run / names[kind])
        ts = time.perf_counter()
        frame = reference_frame(params, runs / params.tunnel, res.axis.centreline)
        request = sections_request(params, res, run / names["clean"], scan, frame)
        say("sections", 0)
        with reporting(None if progress is None else
                       (lambda done, total: say("stations", done, total))):
            secs = steps.sections(request, run)     # the fits report their stations
        timings["sections"] = time.perf_counter() - ts
        say("sections", 1)
        for f in Path(secs["out"]).iterdir():
            if not f.name.startswith("."):
                steps.place(f, run / f.name)
        if frame["new"]:
            from tunnelclean.geometry.frame import load_alignment, write_reference

            made = {"made_from": f"epoch {epoch}, run {run_id}", "source": frame["source"],
                    "fit": secs["fit"], "fit_reason": secs.get("fit_reason", "")}
            ref = write_reference(runs / params.tunnel, load_alignment(frame["centreline"]), made,
                                  levels=run / "sections.parquet")
            if ref["frame_id"] != frame["frame_id"]:
                steps.log.warning("another run made the tunnel's reference first; this epoch was "
                                  "cut in its own frame and will not compare with the others")
        elif not frame.get("levels"):
            from tunnelclean.geometry.frame import add_reference_levels

            if add_reference_levels(runs / params.tunnel, run / "sections.parquet"):
                steps.log.info("the tunnel's reference had no span and crown positions; later "
                               "epochs measure them where this one did")
        if frame.get("fit_reason"):
            secs["fit_reason"] = frame["fit_reason"]
        steps.log.info("sections cut in %s (frame %s), %s fits: %s", frame["source"],
                       frame["frame_id"], secs["fit"], secs.get("fit_reason", ""))
        summary = build_summary(params.model_copy(update={"input": scan}), res, stage_timings)
        record.update(
            {k: v for k, v in summary.items() if k not in ("params", "timings_s", "total_s",
                                                           "peak_rss_mb", "code_version")},
            outputs=names, sections="sections.parquet", stage_timings_s=stage_timings,
            frame={"frame_id": frame["frame_id"], "source": frame["source"],
                   "reference": str(runs / params.tunnel / "reference")},
            sections_fit=secs["fit"], sections_fit_reason=secs.get("fit_reason"),
            stage_keys={**res.keys, "sections": request.key},
            warnings=list(summary.get("warnings") or []) + placed)
        if res.qa["status"] == "suspect":
            steps.log.warning("the result is suspect: %s", "; ".join(res.qa["reasons"]))
        prev = find_previous(runs, params.tunnel, epoch)
        if prev is not None and (prev / "sections.parquet").exists():
            ts = time.perf_counter()
            say("compare", 0)
            cmp = steps.compare(prev / "sections.parquet", run / "sections.parquet",
                                run / "comparison", params.alert_threshold, secs["fit"])
            timings["compare"] = time.perf_counter() - ts
            say("compare", 1)
            record["comparison"] = {**cmp, "previous_run": str(prev), "previous_epoch":
                                    json.loads((prev / "run.json").read_text())["epoch"]}
        record["timings_s"] = timings
        ts = time.perf_counter()
        say("report", 0)
        rep = steps.report(run, record, params.report_points)
        timings["report"] = time.perf_counter() - ts
        say("report", 1)
        record.update(reports={"html": Path(rep["report"]).name, "md": Path(rep["report_md"]).name},
                      sections_summary=rep["sections_summary"])
        record.update(status="complete", total_s=time.perf_counter() - t0, peak_rss_mb=peak_rss_mb(),
                      finished=dt.datetime.now(dt.timezone.utc).isoformat())
        _write_record(run, record)
        index = steps.index(runs / params.tunnel)
        steps.done(run)
        steps.log.info("inspection %s/%s done in %.1f s: %s", params.tunnel, epoch,
                       record["total_s"], run)
        return {"run_dir": str(run), **{k: record[k] for k in ("tunnel", "epoch", "run_id", "points",
                                                                "counts_by_class", "total_s")},
                "comparison": record.get("comparison"), "timings_s": timings, "qa": record["qa"],
                "report": rep["report"], "index": str(index)}
    except BaseException as exc:
        steps.done(run)
        record_failure(run, record, exc, t0, steps.log)
        raise


def inspect_local(params: InspectParams, progress: ProgressFn | None = None) -> dict:
    """An inspection in this process (``inspect --engine local``): no server, no stage cache."""
    return run_inspection(params, LocalSteps(params), progress)

