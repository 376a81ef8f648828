"""The denoise stage sequence, defined once: method -> ingest -> axis -> tile -> per tile (voxel,
inference) -> guard -> merge -> outputs.

Each stage is a typed record: what it takes (its parameters and the keys of the stages it
depends on, which are its cache-key inputs) and what it returns (a small record of paths and
counts, never big arrays). A stage does its work in one of two twins with one signature each:
``run(ctx, *upstream)`` on files (a :class:`StageContext` says where), and
``in_memory(arrays, *upstream)`` on the arrays of :class:`InMemory` (the cloud read once).
:func:`run_sequence` wires the stages in that order through a runner, which only executes and
times them: the streamed runner and the Prefect flows (``tunnelclean_flows.pipeline``: each
stage in a cached task) call ``run``, the in-memory runner (:mod:`tunnelclean.denoise.runners`)
calls ``in_memory``; every route times each stage under its name. Keys chain, so a change
upstream invalidates everything downstream and nothing else; the code version is part of every
key.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol

from tunnelclean._version import code_version
from tunnelclean.denoise import tilefiles
from tunnelclean.denoise.methods import MethodSpec
from tunnelclean.denoise.outputs import OUTPUTS
from tunnelclean.denoise.qa import qa_from_files
from tunnelclean.denoise.arrays import grid_origin_of
from tunnelclean.progress import reporting
from tunnelclean.errors import ConfigError
from tunnelclean_schemas.denoise import SENSOR_VOXEL
from tunnelclean_schemas.methods import method_entry

__all__ = ["Progress", "ProgressFn", "StageContext", "InMemory", "RunRequest", "method_spec",
           "decide_voxel", "grid_origin", "key_of", "relocated", "MethodRecord", "IngestStage", "Ingested", "AxisStage",
           "AxisResult", "TileStage", "TileFile", "TilesResult", "VoxelStage", "VoxelResult",
           "InferenceStage", "InferenceResult", "TileJob", "QAStage", "MergeStage", "MergeResult",
           "OutputsStage", "OutputsResult", "DenoiseRun", "StageRunner", "run_sequence"]


@dataclass(frozen=True)
class Progress:
    """One progress event of a run: ``done`` of ``total`` items of ``stage`` finished (the
    denoise routes report each tile's inference, and within it the network's ``slabs``)."""

    stage: str
    done: int
    total: int = 1


#: What every route's ``progress`` callback receives.
ProgressFn = Callable[[Progress], None]


def key_of(stage: str, *parts) -> str:
    """A stage's cache key: its name, parameters and upstream keys, and the code version."""
    blob = json.dumps([stage, code_version(), *parts], sort_keys=True, default=str)
    return f"{stage}-{hashlib.sha256(blob.encode()).hexdigest()[:24]}"


def relocated(record, old, new):
    """``record`` (a stage result: dataclasses, dicts, lists, strings) with every path under the
    folder ``old`` under ``new`` instead (a stage built in a temporary folder, then renamed)."""
    old, new = str(old), str(new)
    if isinstance(record, str):
        return record.replace(old, new)
    if dataclasses.is_dataclass(record) and not isinstance(record, type):
        return dataclasses.replace(record, **{f.name: relocated(getattr(record, f.name), old, new)
                                              for f in dataclasses.fields(record) if f.init})
    if isinstance(record, dict):
        return {k: relocated(v, old, new) for k, v in record.items()}
    if isinstance(record, (list, tuple)):
        return type(record)(relocated(v, old, new) for v in record)
    return record


def method_spec(p) -> MethodSpec:
    """The method a denoise run's parameters ask for (:class:`DenoiseParams`): its spec carries
    the parameters the method's entry in the table names (a flag only when set, so runs that do
    not ask keep their stage-cache keys)."""
    entry = method_entry(p.method)
    missing = [k for k in entry.options if not hasattr(p, k)]
    if missing:
        raise ConfigError(f"method {p.method!r} takes {', '.join(missing)}, which the denoise "
                          "parameters do not have")
    opts = {k: getattr(p, k) for k in entry.options if getattr(p, k) is not False}
    # a shipped name with --method point-transformer resolves to its -pt sibling (NetworkMethod)
    return MethodSpec(method=p.method, model=p.model, device=p.device, stride=p.stride,
                      slabs=p.slabs, options=json.dumps(opts, sort_keys=True))


def decide_voxel(asked: float | None, method: str, method_voxel: float | None,
                 sensor: str) -> float | None:
    """The voxel size (m) of a run, on every route: as asked, else the method's (a network was
    trained at it), else the sensor's default; the filters (a method that sees every point)
    work on the raw points (None), as their users run them."""
    if asked:
        return asked
    if method_entry(method).every_point:
        return None
    return method_voxel or SENSOR_VOXEL[sensor]


def grid_origin(input_path, world_min) -> list[float]:
    """The voxel grid's origin (m), on every route: the floor of the LAS/LAZ header's minimum,
    else of the coordinates' minimum, which the axis stage measures as it reads the cloud."""
    return [float(v) for v in grid_origin_of(input_path, world_min)]


@dataclass(frozen=True)
class RunRequest:
    """What a denoise run asks of the stages (from :class:`DenoiseParams` or an inspection)."""

    input: str
    spec: MethodSpec
    voxel: float | None          # asked; None: decided by :func:`decide_voxel`
    sensor: str
    tile_length: float
    margin: float
    curved: str
    chunk_size: int
    seed: int
    outputs: tuple[str, ...] = OUTPUTS
    up: str = "z"

    @classmethod
    def of(cls, p, input=None) -> RunRequest:
        """The request of a run's options (:class:`RunOptions`: a denoise run's or an
        inspection's parameters); ``input``: the cloud, when not ``p.input`` (an inspection's
        scan found in a folder)."""
        return cls(input=str(input if input is not None else p.input), spec=method_spec(p),
                   voxel=p.voxel, sensor=p.sensor, tile_length=p.tile_length, margin=p.margin,
                   curved=p.curved, chunk_size=p.chunk_size, seed=p.seed,
                   outputs=tuple(p.outputs), up=p.up)


@dataclass(frozen=True)
class MethodRecord:
    """The method stage's record: what the other stages need of the method."""

    voxel: float | None          # the method's own voxel size (m), None: every point
    scheme: str                  # class scheme name
    features: tuple[str, ...]
    describe: dict               # summary.json's "method"

    @classmethod
    def of(cls, method) -> MethodRecord:
        return cls(method.voxel, method.scheme.name, tuple(method.features), method.describe())

    @property
    def weights(self):
        """What identifies the method's parameters in the inference key."""
        return self.describe.get("weights_sha256") or self.describe


@dataclass(frozen=True)
class StageContext:
    """What a stage runs with, from its runner; every stage's ``run(ctx, *upstream)`` takes it.
    ``work``: the folder the stage's files go to; ``out``: where the outputs stage writes the
    run's clouds (on the cached routes, the stage's own folder too); ``method``: the loaded
    method (inference, guard); ``hasher``: a path's SHA-256 (ingest; default
    :func:`tunnelclean.io.file_hash`); ``validate``: ingest reads the cloud now, for a clear
    error before any work on a route whose stages run elsewhere."""

    work: Path | None = None
    out: Path | None = None
    method: Any = None
    hasher: Callable[[Path], str] | None = None
    validate: bool = False

    def at(self, folder) -> StageContext:
        """The same context with every file of the stage in ``folder`` (a cache entry)."""
        return dataclasses.replace(self, work=Path(folder), out=Path(folder))


@dataclass
class InMemory:
    """The in-memory route's arrays, carried from stage to stage (each stage's ``in_memory``,
    the twin of its ``run`` on files: the cloud is read once and written once). ``out``: where
    the outputs go; ``method``: the loaded method."""

    out: Path
    method: Any
    cloud: Any = None            # the PointCloud
    xyz: Any = None              # its world coordinates (m)
    extra: dict | None = None    # the method's extra features per point
    sample: Any = None           # the axis sample
    centreline: Any = None
    local: Any = None            # (s, x, z) of every point in the centreline's frame
    plan: list | None = None     # TileSpec of every tile
    core: Any = None             # the tile whose core holds each point
    check: Any = None            # the guard's SurfaceCheck
    tile: tuple | None = None    # the current tile: (its points, those it owns, its voxel grid)
    probs: Any = None            # class probabilities of every point
    decided: tuple | None = None  # (codes, keep, removal probability) of every point


@dataclass(frozen=True)
class Ingested:
    input: str
    sha256: str
    format: str


@dataclass(frozen=True)
class IngestStage:
    """Identify the input: its format and content hash (the root of every key)."""

    name: ClassVar[str] = "ingest"
    input: str

    def run(self, ctx: StageContext) -> Ingested:
        """``ctx.hasher``: a path's SHA-256 (default :func:`tunnelclean.io.file_hash`);
        ``ctx.validate``: read the cloud now (non-LAS) or its header, for a clear error before
        any work on a route whose stages run elsewhere."""
        from tunnelclean.io import file_hash, format_of, read

        path = Path(self.input)
        fmt = format_of(path)
        if ctx.validate:
            if fmt != "las":
                read(path)
            else:
                from tunnelclean.io.las import read_header, read_las

                if read_header(path).point_count == 0:
                    read_las(path)           # raises the package's EmptyCloudError
        return Ingested(self.input, (ctx.hasher or file_hash)(path), fmt)

    def in_memory(self, mem: InMemory) -> Ingested:
        from tunnelclean.io import file_hash, format_of, read
        from tunnelclean.model.labelled_tiles import extra_features

        mem.cloud = read(self.input)
        mem.xyz = mem.cloud.world
        mem.extra = extra_features(mem.cloud, mem.method.features)
        return Ingested(self.input, file_hash(self.input), format_of(self.input))


@dataclass(frozen=True)
class AxisResult:
    centreline: str | None       # centreline.json (file-based routes)
    curved: bool
    length: float                # m
    world_min: tuple[float, ...] | None  # the coordinates' minimum (m): non-LAS grid origin


@dataclass(frozen=True)
class AxisStage:
    """Fit the centreline on every k-th point."""

    name: ClassVar[str] = "axis"
    input: str
    input_sha256: str
    curved: str
    chunk_size: int
    up: str = "z"

    @property
    def key(self) -> str:
        up = () if self.up == "z" else (self.up,)       # z-up runs keep their earlier keys
        return key_of("axis", self.input_sha256, self.curved, *up)

    def run(self, ctx: StageContext) -> AxisResult:
        path = tilefiles.axis_file(Path(self.input), self.curved, self.chunk_size, ctx.work,
                                   self.up)
        meta = json.loads(path.read_text())
        cl = tilefiles.load_centreline(path)
        lo = meta.get("world_min")
        return AxisResult(str(path), cl.curved, cl.length, tuple(lo) if lo is not None else None)

    def in_memory(self, mem: InMemory) -> AxisResult:
        from tunnelclean.geometry.axis import axis_sample_step, fit_centreline

        mem.sample = mem.xyz[:: axis_sample_step(len(mem.xyz))]
        mem.centreline = cl = fit_centreline(mem.sample, self.curved, self.up)
        mem.local = cl.to_local(mem.xyz)
        return AxisResult(None, cl.curved, cl.length, tuple(float(v) for v in mem.xyz.min(axis=0)))


@dataclass(frozen=True)
class TileFile:
    index: int
    path: str | None             # tile_NNNNN.npz (file-based routes)
    points: int | None
    tile: dict                   # TileSpec.to_dict()


@dataclass(frozen=True)
class TilesResult:
    n: int                       # points of the input
    plan: list[dict]             # every planned tile (TileSpec.to_dict()), summary.json's "tiles"
    tiles: list[TileFile]        # the tiles to process, in order


@dataclass(frozen=True)
class TileStage:
    """Plan the tiles along the axis and bin every point into the tiles that process it."""

    name: ClassVar[str] = "tile"
    input: str
    axis_key: str
    tile_length: float
    margin: float
    chunk_size: int
    features: tuple[str, ...]

    @property
    def key(self) -> str:
        return key_of("tile", self.axis_key, self.tile_length, self.margin, list(self.features))

    def run(self, ctx: StageContext, axis: AxisResult) -> TilesResult:
        res = tilefiles.bin_tiles(Path(self.input), Path(axis.centreline), self.tile_length,
                                  self.margin, self.chunk_size, ctx.work, list(self.features))
        return TilesResult(res["n"], res["plan"], [TileFile(t["index"], t["path"], t["points"],
                                                            t["tile"]) for t in res["tiles"]])

    def in_memory(self, mem: InMemory, axis: AxisResult) -> TilesResult:
        from tunnelclean.denoise.qa import surface_check
        from tunnelclean.geometry.axis import sample_range
        from tunnelclean.geometry.tiling import core_tile, plan_tiles

        mem.plan = plan_tiles(*sample_range(mem.centreline, mem.sample), self.tile_length,
                              self.margin)
        mem.core = core_tile(mem.local[:, 0], mem.plan)
        mem.check = surface_check(mem.method, mem.plan)
        return TilesResult(len(mem.xyz), [t.to_dict() for t in mem.plan],
                           [TileFile(t.index, None, None, t.to_dict()) for t in mem.plan])


@dataclass(frozen=True)
class VoxelResult:
    path: str | None             # voxels_NNNNN.npz (file-based routes)
    voxels: int


@dataclass(frozen=True)
class VoxelStage:
    """Voxelise one tile on the global grid (so neighbouring tiles' voxels line up)."""

    name: ClassVar[str] = "voxel"
    tile_key: str
    index: int
    voxel: float | None
    grid_origin: list[float]

    @property
    def key(self) -> str:
        return key_of("voxel", self.tile_key, self.index, self.voxel, self.grid_origin)

    def run(self, ctx: StageContext, tile: TileFile) -> VoxelResult:
        res = tilefiles.voxel_file(Path(tile.path), self.voxel, self.grid_origin,
                                   out=ctx.work / f"voxels_{self.index:05d}.npz")
        return VoxelResult(res["path"], res["voxels"])

    def in_memory(self, mem: InMemory, tile: TileFile) -> VoxelResult:
        import numpy as np

        from tunnelclean.denoise.arrays import voxelize_tile
        from tunnelclean.geometry.tiling import tile_members

        t = mem.plan[tile.index]
        members = np.flatnonzero(tile_members(mem.local[:, 0], t, t.index == 0,
                                              t.index == len(mem.plan) - 1))
        grid = voxelize_tile(mem.xyz[members], self.voxel, np.asarray(self.grid_origin))
        mem.tile = (members, mem.core[members] == t.index, grid)
        return VoxelResult(None, len(grid))


@dataclass(frozen=True)
class InferenceResult:
    path: str | None             # probs_NNNNN.npy (file-based routes)


@dataclass(frozen=True)
class InferenceStage:
    """Class probabilities of one tile's voxels."""

    name: ClassVar[str] = "inference"
    voxel_key: str
    index: int
    spec: MethodSpec
    weights: Any                 # MethodRecord.weights
    seed: int                    # the run's seed plus the tile's index

    @property
    def key(self) -> str:
        return key_of("inference", self.voxel_key, self.weights, self.spec.method,
                      self.spec.stride, self.spec.slabs, self.spec.options, self.seed)

    def run(self, ctx: StageContext, voxels: VoxelResult) -> InferenceResult:
        res = tilefiles.infer_file(voxels.path, ctx.method, self.seed,
                                   out=ctx.work / f"probs_{self.index:05d}.npy")
        return InferenceResult(res["path"])

    def in_memory(self, mem: InMemory, voxels: VoxelResult) -> InferenceResult:
        import numpy as np

        from tunnelclean.denoise.arrays import predict_grid

        members, owned, g = mem.tile
        local = mem.local[members]
        p = predict_grid(mem.method, mem.xyz[members], local,
                         {k: v[members] for k, v in mem.extra.items()}, g, self.seed)
        mem.check.add(self.index, local[g.index], p)
        if mem.probs is None:
            mem.probs = np.zeros((len(mem.xyz), p.shape[1]), dtype=np.float32)
        mem.probs[members[owned]] = p[g.inverse][owned]
        return InferenceResult(None)


@dataclass(frozen=True)
class TileJob:
    """One tile's voxel and inference stages (the flow runs the tiles in parallel)."""

    tile: TileFile
    voxel: VoxelStage
    inference: InferenceStage

    @property
    def index(self) -> int:
        return self.tile.index


@dataclass(frozen=True)
class QAStage:
    """The label-free guard (:mod:`tunnelclean.denoise.qa`) over every tile's voxels and
    predictions; seconds from files the other stages hold, so never cached."""

    name: ClassVar[str] = "qa"
    spec: MethodSpec

    def run(self, ctx: StageContext, tiles: TilesResult, voxels: list[VoxelResult],
            probs: list[InferenceResult]) -> dict:
        return qa_from_files(ctx.method, tiles.plan, [{"index": t.index} for t in tiles.tiles],
                             [{"path": v.path} for v in voxels], [{"path": p.path} for p in probs])

    def in_memory(self, mem: InMemory, tiles, voxels, probs) -> dict:
        return mem.check.result()


@dataclass(frozen=True)
class MergeResult:
    codes: str | None            # codes.npy, keep.npy, prob.npy (file-based routes)
    keep: str | None
    prob: str | None


@dataclass(frozen=True)
class MergeStage:
    """Every point's class code, keep flag and removal probability, from the tile whose core
    holds it, in input order."""

    name: ClassVar[str] = "merge"
    inference_keys: list[str]
    scheme: str

    @property
    def key(self) -> str:
        return key_of("merge", self.inference_keys, self.scheme)

    def run(self, ctx: StageContext, tiles: TilesResult, voxels: list[VoxelResult],
            probs: list[InferenceResult]) -> MergeResult:
        from tunnelclean.labels import get_scheme

        res = tilefiles.merge_files([{"path": t.path} for t in tiles.tiles],
                                    [{"path": v.path} for v in voxels],
                                    [{"path": p.path} for p in probs], tiles.n,
                                    get_scheme(self.scheme), ctx.work)
        return MergeResult(res["codes"], res["keep"], res["prob"])

    def in_memory(self, mem: InMemory, tiles, voxels, probs) -> MergeResult:
        from tunnelclean.denoise.arrays import decide

        mem.decided = decide(mem.probs, mem.method.scheme)
        return MergeResult(None, None, None)


@dataclass(frozen=True)
class OutputsResult:
    names: dict[str, str]        # output kind -> file name
    counts: dict[int, int]       # LAS class code -> points
    paths: dict[str, str]        # output kind -> where the stage wrote it


@dataclass(frozen=True)
class OutputsStage:
    """Stream the input again and write the outputs asked for (labelled, clean, noise)."""

    name: ClassVar[str] = "outputs"
    input: str
    merge_key: str
    chunk_size: int
    outputs: tuple[str, ...]

    @property
    def key(self) -> str:
        return key_of("outputs", self.merge_key, self.chunk_size, list(self.outputs))

    def run(self, ctx: StageContext, merged: MergeResult) -> OutputsResult:
        folder = ctx.out
        outs, counts = tilefiles.write_outputs(Path(self.input), dataclasses.asdict(merged), folder,
                                               self.chunk_size, tuple(self.outputs))
        return OutputsResult(dict(outs.names), {int(k): int(v) for k, v in counts.items()},
                             {k: str(folder / v) for k, v in outs.names.items()})

    def in_memory(self, mem: InMemory, merged: MergeResult) -> OutputsResult:
        import numpy as np

        from tunnelclean.denoise.outputs import OutputSet

        codes, keep, remove_p = mem.decided
        outs = OutputSet(mem.out, self.input,
                         mem.cloud.las.header if mem.cloud.las is not None else None, self.outputs)
        outs.write_chunk(mem.cloud, codes, keep, remove_p)
        outs.close()
        counts = {int(c): int(k) for c, k in zip(*np.unique(codes, return_counts=True))}
        return OutputsResult(dict(outs.names), counts,
                             {k: str(mem.out / v) for k, v in outs.names.items()})


@dataclass(frozen=True)
class DenoiseRun:
    """The record of a run of the sequence: every stage's result, and the keys that name them."""

    request: RunRequest
    method: MethodRecord
    ingest: Ingested
    voxel: float | None
    grid_origin: list[float]
    axis: AxisResult
    tiles: TilesResult
    voxels: list[VoxelResult]
    probs: list[InferenceResult]
    qa: dict
    merge: MergeResult
    outputs: OutputsResult
    keys: dict[str, str]
    streamed: bool               # the file-based stages ran (the streamed and flow routes)

    @property
    def n_voxels(self) -> int:
        return sum(v.voxels for v in self.voxels)


class StageRunner(Protocol):
    """How a route executes the stages of :func:`run_sequence`."""

    #: Whether the route runs the file-based stages (summary.json's "streamed").
    streamed: bool

    def method(self, spec: MethodSpec) -> MethodRecord:
        """Load the method (once per process) and describe it."""
        ...

    def run(self, stage, *upstream):
        """Execute one stage on its upstream results (its ``run`` or ``in_memory``, timed under
        ``stage.name``); returns the stage's result."""
        ...

    def run_tiles(self, jobs: list[TileJob]) -> Iterable[tuple[VoxelResult, InferenceResult]]:
        """Execute every tile's voxel and inference stages; yields their results in tile order."""
        ...


def run_sequence(req: RunRequest, runner: StageRunner, progress: ProgressFn | None = None
                 ) -> DenoiseRun:
    """The denoise stages in order, each executed by ``runner``; ``progress`` gets a
    :class:`Progress` as each stage starts (done 0 of 1) and ends (1 of 1), and for the
    inference 0 of N when the tiles are known, then one more as each tile's inference finishes."""
    def say(stage: str, done: int, total: int = 1) -> None:
        if progress:
            progress(Progress(stage, done, total))

    def staged(name: str, stage, *upstream):
        say(name, 0)
        res = runner.run(stage, *upstream)
        say(name, 1)
        return res

    method = runner.method(req.spec)
    ingest = staged("ingest", IngestStage(req.input))
    voxel = decide_voxel(req.voxel, req.spec.method, method.voxel, req.sensor)
    axis_stage = AxisStage(req.input, ingest.sha256, req.curved, req.chunk_size, req.up)
    axis = staged("axis", axis_stage)
    tile_stage = TileStage(req.input, axis_stage.key, req.tile_length, req.margin, req.chunk_size,
                           method.features)
    tiles = staged("tiles", tile_stage, axis)
    origin = grid_origin(req.input, axis.world_min)
    jobs = []
    for t in tiles.tiles:
        vs = VoxelStage(tile_stage.key, t.index, voxel, origin)
        jobs.append(TileJob(t, vs, InferenceStage(vs.key, t.index, req.spec, method.weights,
                                                  req.seed + t.index)))
    voxels, probs = [], []
    say("inference", 0, len(jobs))
    # within a tile, its slabs (a network's predict reports them; on routes whose tiles run in
    # this process)
    with reporting((lambda done, total: say("slabs", done, total)) if progress else None):
        for v, p in runner.run_tiles(jobs):
            voxels.append(v)
            probs.append(p)
            say("inference", len(probs), len(jobs))
    qa = staged("guard", QAStage(req.spec), tiles, voxels, probs)
    merge_stage = MergeStage([j.inference.key for j in jobs], method.scheme)
    merged = staged("merge", merge_stage, tiles, voxels, probs)
    outputs_stage = OutputsStage(req.input, merge_stage.key, req.chunk_size, tuple(req.outputs))
    outputs = staged("outputs", outputs_stage, merged)
    return DenoiseRun(request=req, method=method, ingest=ingest, voxel=voxel, grid_origin=origin,
                      axis=axis, tiles=tiles, voxels=voxels, probs=probs, qa=qa, merge=merged,
                      outputs=outputs, keys={"axis": axis_stage.key, "tile": tile_stage.key,
                                             "merge": merge_stage.key,
                                             "outputs": outputs_stage.key},
                      streamed=runner.streamed)
