"""The pipeline stages as cached Prefect tasks, shared by the denoise and inspect flows: each
task executes one stage record of :mod:`tunnelclean.denoise.sequence`, which defines the order of
the stages and what each stage's key is made of.

Caching is explicit and content-addressed: each stage's key (its record's ``key``) is made from
the input file's SHA-256, the stage's own parameters, the keys of the stages it depends on, the
model's weights hash and the code version (never Prefect's default hashing of the inputs). A
stage writes its files into ``<cache root>/<stage>/<key>/`` (built under a temporary name,
renamed when complete) and returns only paths. A cached record whose folder has gone is treated
as a miss, so the cache can be deleted at any time (the flows refresh a stage whose folder is
missing).

A complete folder holds ``.complete``: the size, modification time and SHA-256 of each of its
files. An entry is reused only while every file is intact (same size, and the same time or,
where the time changed, the same content hash); a damaged entry, such as a run's hard-linked
output edited in place, is recomputed. Building folders of processes that died are removed by
the next build of the same key.
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import socket
import uuid
from pathlib import Path

from prefect import task

from tunnelclean.denoise.methods import MethodSpec, get_method
from tunnelclean.denoise.sequence import (AxisResult, AxisStage, IngestStage, Ingested,
                                          InferenceResult, InferenceStage, MergeResult,
                                          MergeStage, MethodRecord, OutputsResult, OutputsStage,
                                          TileFile, TilesResult, TileStage, VoxelResult,
                                          VoxelStage, key_of, relocated)
from tunnelclean.errors import naming

__all__ = ["stage_key", "is_built", "damage", "key_of", "axis_stage", "tile_stage", "voxel_stage", "inference_stage",
           "merge_stage", "outputs_stage", "sections_stage", "STAGE_TASKS", "method_info_task",
           "ingest_task", "hash_file_cached"]

COMPLETE = ".complete"


def stage_key(context, parameters: dict) -> str:
    """Prefect cache key function: the key the flow computed for this stage."""
    return parameters["key"]


def _manifest(folder: Path) -> dict:
    """Size, modification time (ns) and SHA-256 of every file under ``folder``."""
    from tunnelclean.io import file_hash

    files = {}
    for f in sorted(folder.rglob("*")):
        if f.is_file() and f.name != COMPLETE:
            st = f.stat()
            files[f.relative_to(folder).as_posix()] = {
                "size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": file_hash(f)}
    return {"files": files}


def damage(cache_dir: str | Path) -> str | None:
    """Why a stage's folder cannot be reused (missing, incomplete, a file changed or gone), or
    None when it is intact."""
    from tunnelclean.io import file_hash

    folder = Path(cache_dir)
    try:
        files = json.loads((folder / COMPLETE).read_text())["files"]
    except FileNotFoundError:
        return "not built"
    except (ValueError, KeyError, TypeError):
        return f"{COMPLETE} holds no file record (built by an older version)"
    for rel, rec in files.items():
        f = folder / rel
        try:
            st = f.stat()
        except FileNotFoundError:
            return f"{rel} is gone"
        if st.st_size != rec["size"]:
            return f"{rel} changed size ({rec['size']} -> {st.st_size} bytes)"
        if st.st_mtime_ns != rec["mtime_ns"] and file_hash(f) != rec["sha256"]:
            return f"{rel} was modified"
    return None


def is_built(cache_dir: str | Path) -> bool:
    """Whether a stage's folder is complete and intact (see :func:`damage`)."""
    return damage(cache_dir) is None


def _pid_alive(pid: int) -> bool:
    from tunnelclean.io.publish import pid_alive

    return pid_alive(pid)


class _Building:
    """Build a cache folder under a temporary name; rename it into place when complete."""

    def __init__(self, cache_dir: str):
        self.final = Path(cache_dir)
        self.host = re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname())
        self.tmp = self.final.parent / (f".{self.final.name}.tmp-{self.host}-{os.getpid()}-"
                                        f"{uuid.uuid4().hex[:8]}")

    def _remove_stale(self) -> None:
        """Building folders of this key left by processes on this machine that died."""
        pat = re.compile(re.escape(f".{self.final.name}.tmp-{self.host}-") + r"(\d+)-[0-9a-f]+$")
        if not self.final.parent.is_dir():
            return
        for p in self.final.parent.iterdir():
            m = pat.match(p.name)
            if m and not _pid_alive(int(m.group(1))):
                shutil.rmtree(p, ignore_errors=True)

    def __enter__(self) -> Path:
        self._remove_stale()
        self.tmp.mkdir(parents=True)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        (self.tmp / COMPLETE).write_text(json.dumps(_manifest(self.tmp)))
        if is_built(self.final) and not _refreshing():
            # a concurrent run built the same key first: its folder is identical, keep it
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        if self.final.exists():
            shutil.rmtree(self.final, ignore_errors=True)
        try:
            os.replace(self.tmp, self.final)
        except OSError:
            if not is_built(self.final):
                raise
            shutil.rmtree(self.tmp, ignore_errors=True)
        return False

    def rebase(self, obj):
        """Replace the temporary folder by the final one in every path of a result (a stage
        record of :mod:`tunnelclean.denoise.sequence`, or a JSON dict)."""
        if dataclasses.is_dataclass(obj):
            return relocated(obj, self.tmp, self.final)
        s = json.dumps(obj)
        return json.loads(s.replace(str(self.tmp), str(self.final)))


def _refreshing() -> bool:
    """Whether the running task was asked to refresh its cache (then it replaces the folder)."""
    from prefect.context import TaskRunContext

    ctx = TaskRunContext.get()
    return bool(ctx is not None and ctx.task.refresh_cache)


def _cached(name: str, **kw):
    return task(name=name, cache_key_fn=stage_key, persist_result=True, **kw)


def hash_file_cached(path: Path, cache_root: Path) -> str:
    """SHA-256 of a file, remembered by (path, size, mtime) so re-runs do not re-read it."""
    from tunnelclean.io import file_hash

    path = Path(path).resolve()
    st = path.stat()
    memo = Path(cache_root) / "hashes.json"
    ident = f"{path}|{st.st_size}|{st.st_mtime_ns}"
    try:
        table = json.loads(memo.read_text())
    except (FileNotFoundError, ValueError):
        table = {}
    if ident not in table:
        table[ident] = file_hash(path)
        memo.parent.mkdir(parents=True, exist_ok=True)
        tmp = memo.with_suffix(f".tmp-{os.getpid()}")
        tmp.write_text(json.dumps(table))
        os.replace(tmp, memo)
    return table[ident]


@task(name="ingest")
def ingest_task(stage: IngestStage, cache_root: str) -> Ingested:
    """The input's format and hash (remembered under ``cache_root``), validated before any work."""
    return stage.run(hasher=lambda p: hash_file_cached(p, Path(cache_root)), validate=True)


@task(name="method")
def method_info_task(spec: MethodSpec) -> MethodRecord:
    return MethodRecord.of(get_method(spec))


def _build(cache_dir: str, make):
    """Run ``make(folder)`` into a cache folder built under a temporary name and renamed into
    place when complete (:class:`_Building`); its result with paths moved to the final folder."""
    b = _Building(cache_dir)
    with b as d:
        res = make(d)
    return b.rebase(res)


@_cached("axis")
def axis_stage(key: str, cache_dir: str, stage: AxisStage) -> AxisResult:
    def make(d):
        with naming(stage.input):
            return stage.run(d)

    return _build(cache_dir, make)


@_cached("tile")
def tile_stage(key: str, cache_dir: str, stage: TileStage, axis: AxisResult) -> TilesResult:
    return _build(cache_dir, lambda d: stage.run(d, axis))


@_cached("voxel", task_run_name="voxel-tile-{index}")
def voxel_stage(key: str, cache_dir: str, stage: VoxelStage, tile: TileFile,
                index: int) -> VoxelResult:
    return _build(cache_dir, lambda d: stage.run(d, tile))


@_cached("inference", task_run_name="inference-tile-{index}")
def inference_stage(key: str, cache_dir: str, stage: InferenceStage, voxels: VoxelResult,
                    index: int) -> InferenceResult:
    # get_method caches per worker process: the model is loaded once per worker, not per tile
    return _build(cache_dir, lambda d: stage.run(d, voxels, get_method(stage.spec)))


@_cached("merge")
def merge_stage(key: str, cache_dir: str, stage: MergeStage, tiles: TilesResult,
                voxels: list[VoxelResult], probs: list[InferenceResult]) -> MergeResult:
    return _build(cache_dir, lambda d: stage.run(d, tiles, voxels, probs))


@_cached("outputs")
def outputs_stage(key: str, cache_dir: str, stage: OutputsStage,
                  merged: MergeResult) -> OutputsResult:
    return _build(cache_dir, lambda d: stage.run(d, merged))


@_cached("sections")
def sections_stage(key: str, cache_dir: str, params: dict) -> dict:
    from tunnelclean_schemas.sections import SectionsParams
    from tunnelclean.section_tables import run_sections

    return _build(cache_dir, lambda d: run_sections(
        SectionsParams.model_validate({**params, "out": str(d), "overwrite": True})))


STAGE_TASKS = {"axis": axis_stage, "tile": tile_stage, "voxel": voxel_stage,
               "inference": inference_stage, "merge": merge_stage, "outputs": outputs_stage,
               "sections": sections_stage}
