"""The denoise pipeline without an orchestrator (:func:`denoise`, its summary.json) and its two
local runners: in memory, or streamed for LAS/LAZ larger than memory (bounded by one tile plus
one chunk). Both execute the one stage sequence of :mod:`tunnelclean.denoise.sequence`, as the
Prefect flows do (``tunnelclean_flows.pipeline``), and time each stage under its name.

Stages: method -> ingest -> axis (from every k-th point) -> tiles (40 m cores + margins) ->
per tile: voxelise, segment -> guard -> merge (each point from the tile whose core holds it) ->
outputs (labelled, clean, noise), then summary.json.
"""
from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from tunnelclean._version import code_version
from tunnelclean.denoise.methods import get_method
from tunnelclean.denoise.outputs import prepare_out_dir, publish, write_summary
from tunnelclean.denoise.sequence import (DenoiseRun, InMemory, MethodRecord, ProgressFn,
                                          RunRequest, StageContext, method_spec, run_sequence)
from tunnelclean.errors import MissingFileError, naming
from tunnelclean.io import format_of
from tunnelclean.io.publish import abandon_stage
from tunnelclean.labels import get_scheme
from tunnelclean_schemas.denoise import DenoiseParams

__all__ = ["denoise", "method_spec", "should_stream", "build_summary", "class_counts",
           "flow_cache_dir", "cache_limit_bytes", "CACHE_MAX_ENV", "DEFAULT_CACHE_MAX_GB",
           "tile_warning", "Timer", "peak_rss_mb", "MemoryRunner",
           "StreamedRunner"]

log = logging.getLogger(__name__)


def should_stream(p: DenoiseParams) -> bool:
    if p.stream != "auto":
        return p.stream == "yes"
    if format_of(p.input) != "las":
        return False
    from tunnelclean.io.las import read_header

    return read_header(p.input).point_count > p.memory_points


def class_counts(scheme, counts: dict[int, int]) -> dict:
    """Points per class name and per LAS code, from a {code: count} mapping."""
    by_code = {str(c): int(counts.get(c, 0)) for c in scheme.codes}
    return {"counts_by_class": {n: by_code[str(c)] for n, c in zip(scheme.classes, scheme.codes)},
            "counts_by_code": by_code}


def build_summary(p: DenoiseParams, run: DenoiseRun, timings: dict) -> dict:
    """The run's summary.json (the same fields from every route): ``run`` is the sequence's
    record, ``timings`` the seconds per stage."""
    scheme = get_scheme(run.method.scheme)
    return {
        "input": str(p.input), "input_sha256": run.ingest.sha256, "points": int(run.tiles.n),
        **class_counts(scheme, run.outputs.counts), "method": run.method.describe,
        "scheme": scheme.name, "kept_classes": list(scheme.keep), "voxel": run.voxel,
        "voxels": int(run.n_voxels), "params": p.model_dump(mode="json"),
        "axis": {"curved": run.axis.curved, "length": run.axis.length},
        "tiles": list(run.tiles.plan), "streamed": run.streamed, "timings_s": timings,
        "total_s": float(sum(timings.values())), "peak_rss_mb": peak_rss_mb(),
        "code_version": code_version(), "warnings": tile_warning(run.axis.length, p),
        "qa": run.qa, "outputs": dict(run.outputs.names),
    }


def denoise(p: DenoiseParams, progress: ProgressFn | None = None) -> dict:
    """Run the pipeline; returns the summary (also written to ``out/summary.json``).
    ``progress`` receives a :class:`tunnelclean.denoise.sequence.Progress` per tile."""
    if not Path(p.input).is_file():
        raise MissingFileError(p.input, "no such file", "check the path")
    format_of(p.input)
    stage_dir = prepare_out_dir(p.out, p.overwrite)
    try:
        with naming(p.input):
            runner = (StreamedRunner if should_stream(p) else MemoryRunner)(stage_dir)
            try:
                run = run_sequence(RunRequest.of(p), runner, progress)
            finally:
                runner.close()
            summary = build_summary(p, run, runner.timer.stages)
        write_summary(stage_dir, summary)
        publish(stage_dir, p.out)
        return summary
    finally:
        abandon_stage(stage_dir)      # a no-op after publishing; else removes it, frees the lock


def flow_cache_dir(out) -> Path:
    """Where the denoise flow keeps its stage cache: beside the output folder, so a later run
    into the same folder (another model, another voxel) reuses every stage that did not change."""
    out = Path(out)
    return out.parent / f".{out.name}.cache"


#: The stage cache's size limit (GB) after each flow run: ``$TUNNELCLEAN_CACHE_MAX_GB``
#: (``none``: no limit); entries used within the last hour are kept whatever the limit.
CACHE_MAX_ENV = "TUNNELCLEAN_CACHE_MAX_GB"
DEFAULT_CACHE_MAX_GB = 50.0


def cache_limit_bytes() -> float | None:
    """The limit :func:`bound_cache` holds the cache to (bytes; None: unbounded)."""
    from tunnelclean.errors import ConfigError

    text = os.environ.get(CACHE_MAX_ENV, "").strip()
    if not text:
        return DEFAULT_CACHE_MAX_GB * 1e9
    if text.lower() in ("none", "off", "unlimited"):
        return None
    try:
        gb = float(text)
    except ValueError:
        gb = float("nan")
    if not (gb >= 0 and gb != float("inf")):
        raise ConfigError(f"${CACHE_MAX_ENV}={text}: give a size in GB of at least 0, or none")
    return gb * 1e9


def tile_warning(length: float, p) -> list[str]:
    """The summary's note for a tunnel shorter than one tile (every route)."""
    if length < p.tile_length:
        return [f"tunnel is {length:.1f} m long, shorter than one {p.tile_length:g} m tile: "
                "processed as a single tile"]
    return []


class Timer:
    """Wall time per stage, in the order they ran."""

    def __init__(self):
        self.stages: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.stages[name] = self.stages.get(name, 0.0) + time.perf_counter() - t0
            log.info("%s: %.2f s", name, self.stages[name])


def peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class _LocalRunner:
    """Executes the stages in this process, timing each under its name (summary.json's
    ``timings_s``: the same keys on every route); outputs go into ``out`` (the run's staging
    folder). The two local runners differ only in which of a stage's twins they call."""

    streamed = False

    def __init__(self, out: Path):
        self.out = Path(out)
        self.timer = Timer()
        self.m = None

    def method(self, spec) -> MethodRecord:
        with self.timer.stage("load_method"):
            self.m = get_method(spec)
        return MethodRecord.of(self.m)

    def run(self, stage, *upstream):
        with self.timer.stage(stage.name):
            return self._execute(stage, *upstream)

    def run_tiles(self, jobs):
        for job in jobs:
            v = self.run(job.voxel, job.tile)
            yield v, self.run(job.inference, v)

    def close(self) -> None:
        pass


class MemoryRunner(_LocalRunner):
    """The stages on arrays held in memory (each stage's ``in_memory``): the cloud is read
    once and written once."""

    def method(self, spec) -> MethodRecord:
        rec = super().method(spec)
        self.arrays = InMemory(self.out, self.m)
        return rec

    def _execute(self, stage, *upstream):
        return stage.in_memory(self.arrays, *upstream)

    @property
    def cl(self):
        """The run's centreline (the axis stage's)."""
        return self.arrays.centreline


class StreamedRunner(_LocalRunner):
    """The file-based stages (each stage's ``run``) in one work folder inside the staging
    folder (bounded memory): stream to find the axis, bin points into per-tile files, voxelise
    and segment each tile, merge labels into memory maps, stream the input again to write."""

    streamed = True

    def __init__(self, out: Path):
        super().__init__(out)
        self.work = Path(tempfile.mkdtemp(prefix=".tiles-", dir=self.out))

    def _execute(self, stage, *upstream):
        return stage.run(StageContext(work=self.work, out=self.out, method=self.m), *upstream)

    def close(self) -> None:
        shutil.rmtree(self.work, ignore_errors=True)
