"""The denoise pipeline without an orchestrator: in memory, or streamed for LAS/LAZ larger than
memory (bounded by one tile plus one chunk). Both execute the one stage sequence of
:mod:`tunnelclean.denoise.sequence`, as the Prefect flows do (``tunnelclean_flows.pipeline``).

Stages: method -> ingest -> axis (from every k-th point) -> tiles (40 m cores + margins) ->
per tile: voxelise, segment -> guard -> merge (each point from the tile whose core holds it) ->
outputs (labelled, clean, noise), then summary.json.
"""
from __future__ import annotations

import logging
import shutil
import tempfile
from pathlib import Path

import numpy as np

from tunnelclean._version import code_version
from tunnelclean.denoise.methods import get_method
from tunnelclean.denoise.outputs import OutputSet, prepare_out_dir, publish, write_summary
from tunnelclean.denoise.qa import surface_check
from tunnelclean.denoise.sequence import (AxisResult, DenoiseRun, Ingested, InferenceResult,
                                          MergeResult, MethodRecord, OutputsResult, ProgressFn,
                                          RunRequest, TileFile, TilesResult, VoxelResult,
                                          method_spec, run_sequence)
from tunnelclean.denoise.ops import (Timer, axis_sample_step, decide, fit_centreline,
                                        peak_rss_mb, plan, sample_range, segment_points,
                                        tiles_for)
from tunnelclean.errors import MissingFileError, naming
from tunnelclean.io import file_hash, format_of, read
from tunnelclean.io.publish import abandon_stage
from tunnelclean.labels import get_scheme
from tunnelclean.model.labelled_tiles import extra_features
from tunnelclean_schemas.denoise import DenoiseParams

__all__ = ["denoise", "method_spec", "should_stream", "build_summary", "class_counts",
           "flow_cache_dir", "tile_warning", "MemoryRunner", "StreamedRunner"]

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


def tile_warning(length: float, p) -> list[str]:
    """The summary's note for a tunnel shorter than one tile (every route)."""
    if length < p.tile_length:
        return [f"tunnel is {length:.1f} m long, shorter than one {p.tile_length:g} m tile: "
                "processed as a single tile"]
    return []


class _LocalRunner:
    """Executes the stages in this process, timing them (summary.json's ``timings_s``);
    outputs go into ``out`` (the run's staging folder)."""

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
        return getattr(self, f"_{stage.name}")(stage, *upstream)

    def close(self) -> None:
        pass


class MemoryRunner(_LocalRunner):
    """The stages on arrays held in memory: the cloud is read once and written once."""

    def _ingest(self, st) -> Ingested:
        with self.timer.stage("ingest"):
            self.cloud = read(st.input)
            self.xyz = self.cloud.world
            self.extra = extra_features(self.cloud, self.m.features)
        return Ingested(st.input, file_hash(st.input), format_of(st.input))

    def _axis(self, st) -> AxisResult:
        with self.timer.stage("axis"):
            self.sample = self.xyz[:: axis_sample_step(len(self.xyz))]
            self.cl = fit_centreline(self.sample, st.curved, st.up)
            self.local = self.cl.to_local(self.xyz)
        return AxisResult(None, self.cl.curved, self.cl.length,
                          tuple(float(v) for v in self.xyz.min(axis=0)))

    def _tile(self, st, axis) -> TilesResult:
        with self.timer.stage("axis"):
            self.plan = plan(*sample_range(self.cl, self.sample), st.tile_length, st.margin)
        self.check = surface_check(self.m, self.plan)
        self.probs = None
        return TilesResult(len(self.xyz), [t.to_dict() for t in self.plan],
                           [TileFile(t.index, None, None, t.to_dict()) for t in self.plan])

    def run_tiles(self, jobs):
        n = len(self.xyz)
        with self.timer.stage("segment"):
            for job, (t, mem, owned) in zip(jobs, tiles_for(self.local[:, 0], self.plan)):
                pr, nv = segment_points(self.m, self.xyz[mem], self.local[mem],
                                        {k: v[mem] for k, v in self.extra.items()},
                                        job.voxel.voxel, np.asarray(job.voxel.grid_origin),
                                        seed=job.inference.seed, check=self.check,
                                        tile_index=t.index)
                if self.probs is None:
                    self.probs = np.zeros((n, pr.shape[1]), dtype=np.float32)
                self.probs[mem[owned]] = pr[owned]
                yield VoxelResult(None, nv), InferenceResult(None)

    def _qa(self, st, tiles, voxels, probs) -> dict:
        return self.check.result()

    def _merge(self, st, tiles, voxels, probs) -> MergeResult:
        self.codes, self.keep, self.remove_p = decide(self.probs, self.m.scheme)
        return MergeResult(None, None, None)

    def _outputs(self, st, merged) -> OutputsResult:
        with self.timer.stage("write"):
            outs = OutputSet(self.out, st.input,
                             self.cloud.las.header if self.cloud.las is not None else None,
                             st.outputs)
            outs.write_chunk(self.cloud, self.codes, self.keep, self.remove_p)
            outs.close()
        counts = {int(c): int(k) for c, k in zip(*np.unique(self.codes, return_counts=True))}
        return OutputsResult(dict(outs.names), counts,
                             {k: str(self.out / v) for k, v in outs.names.items()})


class StreamedRunner(_LocalRunner):
    """The file-based stages in one work folder inside the staging folder (bounded memory):
    stream to find the axis, bin points into per-tile files, voxelise and segment each tile,
    merge labels into memory maps, stream the input again to write."""

    streamed = True
    #: summary.json's timer of each stage
    TIMERS = {"axis": "axis", "tile": "tile", "qa": "segment", "merge": "merge",
              "outputs": "write"}

    def __init__(self, out: Path):
        super().__init__(out)
        self.work = Path(tempfile.mkdtemp(prefix=".tiles-", dir=self.out))

    def run(self, stage, *upstream):
        if stage.name == "ingest":
            return stage.run()
        with self.timer.stage(self.TIMERS[stage.name]):
            if stage.name == "qa":
                return stage.run(self.m, *upstream)
            return stage.run(self.out if stage.name == "outputs" else self.work, *upstream)

    def run_tiles(self, jobs):
        for job in jobs:
            with self.timer.stage("voxel"):
                v = job.voxel.run(self.work, job.tile)
            with self.timer.stage("segment"):
                p = job.inference.run(self.work, v, self.m)
            yield v, p

    def close(self) -> None:
        shutil.rmtree(self.work, ignore_errors=True)
