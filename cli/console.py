"""What the command line shows on the terminal: the orchestrator's log level, progress bars and
the inspection summary. It lives with the command line, its only user: the core shows nothing
on a terminal (no handlers attached by library code, house style 9)."""
from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = ["LOG_LEVELS", "console_level", "orchestrator_logging", "progress", "stage_progress",
           "inspect_summary"]

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")

#: Loggers of the orchestrator whose INFO lines the CLI hides by default.
_QUIET_LOGGERS = ("distributed", "prefect.server", "uvicorn", "fastapi")


def console_level(verbose: bool, log_level: str | None) -> str:
    """The level of the orchestrator's console lines: ``--log-level``, else INFO with
    ``--verbose``, else WARNING."""
    if log_level:
        level = log_level.upper()
        if level not in LOG_LEVELS:
            from tunnelclean.errors import TunnelcleanError

            raise TunnelcleanError(f"--log-level {log_level!r}: choose one of {', '.join(LOG_LEVELS)}")
        return level
    return "INFO" if verbose else "WARNING"


def _env_for(level: str) -> dict[str, str]:
    """Environment read by Prefect and Dask when they start, in this process and in every worker
    it spawns. Only the console handler is raised: Prefect's API handler still records the flow
    and task runs' INFO lines on the server (the UI shows them)."""
    return {"PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL": level,
            "PREFECT_LOGGING_LEVEL": "DEBUG" if level == "DEBUG" else "INFO",
            "PREFECT_SERVER_LOGGING_LEVEL": level,
            "DASK_LOGGING__DISTRIBUTED": level.lower()}


class _Below(logging.Filter):
    """Drops the orchestrator's records below a level; every other logger's pass."""

    PREFIXES = ("prefect", "distributed", "uvicorn", "fastapi")

    def __init__(self, level: int):
        super().__init__()
        self.level = level

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= self.level or not record.name.startswith(self.PREFIXES)


def _console_handlers() -> list[logging.Handler]:
    """The handlers that print to the terminal now: the root's (Prefect's console handler once
    Prefect is imported, or the CLI's own) and those of the loggers that do not propagate."""
    out = []
    for name in (None, "uvicorn", "fastapi"):
        out.extend(h for h in logging.getLogger(name).handlers if h not in out)
    return out


@contextlib.contextmanager
def orchestrator_logging(level: str) -> Iterator[None]:
    """Show the orchestrator's (Prefect's, Dask's) console lines from ``level`` up while the block
    runs; entered before the flows are imported, it reaches the Dask workers too (environment).
    Prefect's API handler still sends the runs' INFO lines to the server. Everything is put back
    afterwards (a test's process runs many commands)."""
    numeric = getattr(logging, level)
    saved_env = {k: os.environ.get(k) for k in _env_for(level)}
    os.environ.update(_env_for(level))
    below = _Below(numeric)
    handlers = _console_handlers()
    loggers = [(lg, lg.level) for lg in map(logging.getLogger, _QUIET_LOGGERS)]
    try:
        for h in handlers:
            h.addFilter(below)
        for lg, _ in loggers:
            lg.setLevel(numeric)
        yield
    finally:
        for k, v in saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        for h in handlers:
            h.removeFilter(below)
        for lg, old in loggers:
            lg.setLevel(old)


@contextlib.contextmanager
def progress(label: str, unit: str, fallback: Callable[[int, int, str], None] | None = None,
             total: int | None = None, stream=None) -> Iterator[Callable[[int, str], None]]:
    """A progress bar on stderr (count, rate, elapsed, ETA) when stderr is a terminal; elsewhere
    (pipes, logs, tests) each step goes to ``fallback(done, total, text)``, deterministic.

    Yields ``step(total, text)``: one more ``unit`` done of ``total`` (known at the first step
    when the caller learns it late)."""
    stream = stream or sys.stderr
    tty = hasattr(stream, "isatty") and stream.isatty()
    state = {"done": 0, "bar": None, "task": None}
    bar = None
    if tty:
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeElapsedColumn, TimeRemainingColumn)

        bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                       _rate_column(unit), TimeElapsedColumn(), TextColumn("ETA"),
                       TimeRemainingColumn(),
                       console=Console(file=stream), transient=False)

    def step(n_total: int | None = None, text: str = "") -> None:
        n_total = n_total or total
        state["done"] += 1
        if bar is not None:
            if state["task"] is None:
                state["task"] = bar.add_task(label, total=n_total)
            bar.update(state["task"], advance=1, total=n_total)
        elif fallback is not None:
            fallback(state["done"], n_total or 0, text)

    if bar is not None:
        with bar:
            if total:
                state["task"] = bar.add_task(label, total=total)
            yield step
    else:
        yield step


def _rate_column(unit: str | None = None):
    """A rich column: the task's items per second (``unit`` per second; default the task's
    own field ``unit``)."""
    from rich.progress import ProgressColumn
    from rich.text import Text

    class Rate(ProgressColumn):
        def render(self, task):
            u = unit or task.fields.get("unit", "")
            speed = task.finished_speed or task.speed
            return Text(f"{speed:.2f} {u}/s" if speed else f"- {u}/s")

    return Rate()


#: What each stage's bar counts.
_STAGE_UNITS = {"inference": "tiles", "slabs": "slabs", "stations": "stations"}

#: Progress within a stage: the stage it is part of, and what its lines count.
_WITHIN = {"slabs": ("inference", "slabs of the tiles running"),
           "stations": ("sections", "stations fitted")}

#: Off a terminal, at most one line per this many seconds about a tile's slabs.
SLAB_LINE_S = 15.0


@contextlib.contextmanager
def stage_progress(stream=None) -> Iterator[Callable]:
    """Progress of a run's stages from its first second: on a terminal a bar per stage (ingest,
    axis, tiles, inference per tile and the slabs within the tile, guard, merge, outputs, and
    an inspection's sections, comparison and report) with count, rate, elapsed time and ETA;
    elsewhere one line as each stage starts and ends (the inference: one per tile, and one
    about the tile's slabs every :data:`SLAB_LINE_S` seconds). Yields the callback for
    :class:`tunnelclean.denoise.sequence.Progress` events."""
    stream = stream or sys.stderr
    tty = hasattr(stream, "isatty") and stream.isatty()
    started: dict[str, float] = {}
    if tty:
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeElapsedColumn, TimeRemainingColumn)

        bar = Progress(TextColumn("{task.description:<10}"), BarColumn(), MofNCompleteColumn(),
                       _rate_column(), TimeElapsedColumn(), TextColumn("ETA"),
                       TimeRemainingColumn(), console=Console(file=stream), transient=False)
        tasks: dict[str, int] = {}

        def on_event(ev) -> None:
            if ev.stage not in tasks:
                tasks[ev.stage] = bar.add_task(ev.stage, total=max(ev.total, 1),
                                               unit=_STAGE_UNITS.get(ev.stage, "steps"))
            bar.update(tasks[ev.stage], completed=ev.done, total=max(ev.total, 1))

        with bar:
            yield on_event
        return

    last_line = [time.perf_counter()]

    def on_event(ev) -> None:
        now = time.perf_counter()
        if ev.stage in _WITHIN:           # within a stage: a line now and then, not per batch
            outer, what = _WITHIN[ev.stage]
            if ev.done < ev.total and now - last_line[0] >= SLAB_LINE_S:
                last_line[0] = now
                took = now - started.get(outer, now)
                print(f"  {outer}: {ev.done}/{ev.total} {what} ({took:.0f} s)", file=stream,
                      flush=True)
            return
        last_line[0] = now
        if ev.done == 0:
            started[ev.stage] = now
            text = f"{ev.stage} of {ev.total} tiles" if ev.total > 1 else ev.stage
            print(f"  {text} ...", file=stream, flush=True)
        elif ev.total > 1 or ev.stage == "inference":
            took = now - started.get(ev.stage, now)
            print(f"  {ev.stage}: tile {ev.done}/{ev.total} ({took:.0f} s)", file=stream,
                  flush=True)
        else:
            print(f"  {ev.stage}: done in {now - started.get(ev.stage, now):.1f} s", file=stream,
                  flush=True)

    yield on_event


def inspect_summary(res: dict, started: float | None = None) -> list[str]:
    """The one-screen summary of an inspection run: where its outputs are, points per class,
    the guard's verdict, the sections and the epoch comparison, and the time."""
    import json

    run = Path(res["run_dir"])
    try:
        record = json.loads((run / "run.json").read_text())
    except (OSError, ValueError):
        record = {}
    lines = [f"inspection {res.get('tunnel')} / {res.get('epoch')}: {res.get('points', 0):,} points"
             f" -> {run}/"]
    outputs = dict(record.get("outputs") or {})
    for k, name in outputs.items():
        lines.append(f"  {k:10s} {run / name}")
    html = (run / "report.html").exists()
    for label, name in (("sections", "sections.parquet"), ("report", "report.html"),
                        ("report.md" if html else "report", "report.md")):
        if (run / name).exists():
            lines.append(f"  {label:10s} {run / name}")
    index = res.get("index")            # the tunnel's index of epochs (runs/<tunnel>/index.html)
    if index and Path(index).exists():
        lines.append(f"  {'index':10s} {index}")
    counts = res.get("counts_by_class") or {}
    total = sum(counts.values()) or 1
    lines.append("  counts:    " + ", ".join(f"{k} {v:,} ({100 * v / total:.1f} %)"
                                            for k, v in counts.items()))
    qa = res.get("qa") or {}
    if qa:
        text = f"  guard:     {qa.get('status')}"
        if "surface_removed" in qa:
            text += (f" (surface removed {100 * qa['surface_removed']:.1f} %, "
                     f"{qa.get('stations_flagged', 0)} of {qa.get('stations_judged', 0)} "
                     "stations flagged)")
        lines.append(text)
    head = record.get("sections_summary")
    if head:
        from tunnelclean.report.html import sections_text

        lines.append(f"  sections:  {sections_text(head)}")
        frame = record.get("frame") or {}
        if frame:
            lines.append(f"  frame:     {frame.get('source')} (frame {frame.get('frame_id')})")
    for note in record.get("warnings") or []:
        lines.append(f"  note:      {note}")
    cmp = res.get("comparison")
    if cmp:
        text = (f"  compared:  with epoch {cmp.get('previous_epoch')}: "
                f"{cmp.get('alerts', 0)} alert(s) over {cmp.get('stations', 0)} stations")
        from tunnelclean.report.markdown import change_figures

        figures = change_figures(cmp)
        lines.append(text + (f"; {figures}" if figures else ""))
    wall = time.perf_counter() - started if started is not None else res.get("total_s")
    run_s = record.get("total_s", res.get("total_s"))
    if wall is not None:
        text = f"  time:      {wall:.1f} s"
        if isinstance(run_s, (int, float)) and wall - run_s >= 1.0:
            # run.json's total_s is the run itself; the command also started the server / flow
            text += f" (the run {run_s:.1f} s, as run.json says; the rest: starting up)"
        lines.append(text)
    return lines
