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

The cache grows with every input, model and parameter set (a denoise run keeps about 30 times
its input's size): ``.complete``'s modification time is the entry's last use (built, or found
intact by a run), and :func:`prune_cache` (``tunnelclean cache prune``) removes entries by age
or down to a size, never one whose files a run folder hard-links, one being built, or one
used in the last hour; :func:`cache_summary` (``tunnelclean cache info``) says what it holds.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import shutil
import socket
import time
import uuid
from pathlib import Path

from prefect import task

from tunnelclean.denoise.methods import MethodSpec, get_method
from tunnelclean.denoise.sequence import (AxisResult, AxisStage, IngestStage, Ingested,
                                          InferenceResult, InferenceStage, MergeResult,
                                          MergeStage, MethodRecord, OutputsResult, OutputsStage,
                                          QAStage, StageContext,
                                          TileFile, TilesResult, TileStage, VoxelResult,
                                          VoxelStage, key_of, relocated)
from tunnelclean.denoise.runners import CACHE_MAX_ENV, DEFAULT_CACHE_MAX_GB, cache_limit_bytes
from tunnelclean.errors import naming
from tunnelclean.progress import reporting

__all__ = ["bound_cache", "cache_limit_bytes", "CACHE_MAX_ENV", "DEFAULT_CACHE_MAX_GB",
           "relay_slabs", "SLABS_TOPIC",
           "stage_key", "is_built", "damage", "key_of", "axis_stage", "tile_stage", "voxel_stage", "inference_stage",
           "merge_stage", "outputs_stage", "sections_stage", "STAGE_TASKS", "method_info_task",
           "ingest_task", "qa_task", "hash_file_cached", "CacheEntry", "find_cache", "cache_entries",
           "cache_summary", "cache_note", "prune_cache", "KEEP_RECENT_S"]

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
    None when it is intact (then its ``.complete`` is touched: the entry's last use)."""
    why = _damage(Path(cache_dir))
    if why is None:
        try:
            os.utime(Path(cache_dir) / COMPLETE)
        except OSError:       # a read-only cache is still usable
            pass
    return why


def _damage(folder: Path) -> str | None:
    from tunnelclean.io import file_hash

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


def _host() -> str:
    """This machine's name as building folders carry it."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname())


def _pid_alive(pid: int) -> bool:
    from tunnelclean.io.publish import pid_alive

    return pid_alive(pid)


class _Building:
    """Build a cache folder under a temporary name; rename it into place when complete."""

    def __init__(self, cache_dir: str):
        self.final = Path(cache_dir)
        self.host = _host()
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
def ingest_task(key: None, cache_root: str, stage: IngestStage) -> Ingested:
    """The input's format and hash (remembered under ``cache_root``), validated before any work;
    never cached (a stage key starts from its result)."""
    return stage.run(StageContext(hasher=lambda p: hash_file_cached(p, Path(cache_root)),
                                  validate=True))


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
            return stage.run(StageContext().at(d))

    return _build(cache_dir, make)


@_cached("tile")
def tile_stage(key: str, cache_dir: str, stage: TileStage, axis: AxisResult) -> TilesResult:
    return _build(cache_dir, lambda d: stage.run(StageContext().at(d), axis))


@_cached("voxel", task_run_name="voxel-tile-{index}")
def voxel_stage(key: str, cache_dir: str, stage: VoxelStage, tile: TileFile,
                index: int) -> VoxelResult:
    return _build(cache_dir, lambda d: stage.run(StageContext().at(d), tile))


@_cached("inference", task_run_name="inference-tile-{index}")
def inference_stage(key: str, cache_dir: str, stage: InferenceStage, voxels: VoxelResult,
                    index: int) -> InferenceResult:
    # get_method caches per worker process: the model is loaded once per worker, not per tile
    sink = _worker_reporter(index)              # on a Dask worker: its slabs to the flow
    with reporting(sink) if sink else contextlib.nullcontext():
        return _build(cache_dir, lambda d: stage.run(
            StageContext(method=get_method(stage.spec)).at(d), voxels))


#: The Dask event topic on which tiles running on workers report their slabs.
SLABS_TOPIC = "tunnelclean-slabs"


def _worker_reporter(index: int):
    """On a Dask worker, a progress sink that posts ``(tile index, done, total)`` as an event
    the flow's process relays (:func:`relay_slabs`); elsewhere None (reports stay local)."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return None
    return lambda done, total: worker.log_event(SLABS_TOPIC, (index, int(done), int(total)))


@contextlib.contextmanager
def relay_slabs(client, sink):
    """While the block runs, the slabs the tiles on ``client``'s workers report go to ``sink``
    as one count over the tiles reported so far (several run at once)."""
    if client is None or sink is None:
        yield
        return
    seen: dict[int, tuple[int, int]] = {}

    def on_event(event) -> None:
        index, done, total = event[1]
        seen[index] = (done, total)
        sink(sum(d for d, _ in seen.values()), sum(t for _, t in seen.values()))

    client.subscribe_topic(SLABS_TOPIC, on_event)
    try:
        yield
    finally:
        client.unsubscribe_topic(SLABS_TOPIC)


@_cached("merge")
def merge_stage(key: str, cache_dir: str, stage: MergeStage, tiles: TilesResult,
                voxels: list[VoxelResult], probs: list[InferenceResult]) -> MergeResult:
    return _build(cache_dir, lambda d: stage.run(StageContext().at(d), tiles, voxels, probs))


@_cached("outputs")
def outputs_stage(key: str, cache_dir: str, stage: OutputsStage,
                  merged: MergeResult) -> OutputsResult:
    return _build(cache_dir, lambda d: stage.run(StageContext().at(d), merged))


@_cached("sections")
def sections_stage(key: str, cache_dir: str, params: dict) -> dict:
    from tunnelclean_schemas.sections import SectionsParams
    from tunnelclean.section_tables import run_sections

    return _build(cache_dir, lambda d: run_sections(
        SectionsParams.model_validate({**params, "out": str(d), "overwrite": True})))


@task(name="qa")
def qa_task(key: None, cache_root: str, stage: QAStage, tiles: TilesResult,
            voxels: list[VoxelResult], probs: list[InferenceResult]) -> dict:
    """The label-free guard (:mod:`tunnelclean.denoise.qa`); never cached: it runs in seconds
    from files the cached stages already hold."""
    return stage.run(StageContext(method=get_method(stage.spec)), tiles, voxels, probs)


#: The task of each stage, by the stage's name; every one is called as
#: ``task(key, folder, stage, *upstream)`` (key None: not cached, folder the cache root).
STAGE_TASKS = {"ingest": ingest_task, "axis": axis_stage, "tile": tile_stage,
               "voxel": voxel_stage, "inference": inference_stage, "qa": qa_task,
               "merge": merge_stage, "outputs": outputs_stage, "sections": sections_stage}


# --- the cache as a whole: what it holds, and pruning it (tunnelclean cache info / prune) ---

#: Entries used this recently (s) are kept by :func:`prune_cache`: a run may be reading them.
KEEP_RECENT_S = 3600.0
_BUILDING = re.compile(r"^\.(?P<key>.+)\.tmp-(?P<host>[A-Za-z0-9_-]+)-(?P<pid>\d+)-[0-9a-f]+$")


@dataclasses.dataclass(frozen=True)
class CacheEntry:
    """One folder of a stage cache. ``state``: complete, damaged (why), building (a live
    process's, or another machine's) or abandoned (a dead process's build); ``free_bytes``: what
    removing it frees (its files no run folder links); ``last_used``: seconds since the epoch."""

    path: Path
    stage: str
    state: str
    bytes: int
    free_bytes: int
    linked: bool
    last_used: float


def find_cache(path: str | Path) -> Path:
    """The stage cache a path names: a runs folder (``tunnelclean inspect --runs``: its
    ``.cache``), a cache folder itself, or a ``denoise --engine prefect`` output folder (the
    cache beside it)."""
    from tunnelclean.denoise.runners import flow_cache_dir
    from tunnelclean.errors import InputFileError

    p = Path(path)
    if (p / ".cache").is_dir():
        return p / ".cache"
    if p.is_dir() and ((p / "hashes.json").is_file() or any((p / s).is_dir() for s in STAGE_TASKS)):
        return p
    if flow_cache_dir(p).is_dir():
        return flow_cache_dir(p)
    raise InputFileError(p, "holds no stage cache", "give the runs folder of `tunnelclean "
                         "inspect` (--runs), or the output folder of `denoise --engine prefect`")


def _usage(folder: Path) -> tuple[int, int, bool]:
    """Bytes of a folder's files, bytes only it holds (no other hard link), whether any file
    is linked elsewhere."""
    total = free = 0
    linked = False
    for dirpath, _, files in os.walk(folder):
        for name in files:
            try:
                st = os.lstat(os.path.join(dirpath, name))
            except OSError:
                continue
            total += st.st_size
            if st.st_nlink > 1:
                linked = True
            else:
                free += st.st_size
    return total, free, linked


def cache_entries(root: str | Path) -> list[CacheEntry]:
    """Every entry of a stage cache (no side effect: nothing is touched)."""
    root, host = Path(root), _host()
    out = []
    for stage in STAGE_TASKS:
        d = root / stage
        if not d.is_dir():
            continue
        for p in sorted(d.iterdir()):
            if not p.is_dir():
                continue
            m = _BUILDING.match(p.name)
            if m:
                live = m["host"] != host or _pid_alive(int(m["pid"]))
                state = "building" if live else "abandoned"
            elif p.name.startswith("."):
                continue
            else:
                why = _damage(p)
                state = "complete" if why is None else f"damaged ({why})"
            size, free, linked = _usage(p)
            try:
                last = (p / COMPLETE).stat().st_mtime
            except OSError:
                last = p.stat().st_mtime
            out.append(CacheEntry(p, stage, state, size, free, linked, last))
    return out


def cache_summary(root: str | Path, entries: list[CacheEntry] | None = None) -> dict:
    """What a stage cache holds: its size, its entries by stage and state, how much run folders
    share with it, and when its entries were last used."""
    root = Path(root)
    entries = cache_entries(root) if entries is None else entries
    by_stage: dict[str, int] = {}
    for e in entries:
        by_stage[e.stage] = by_stage.get(e.stage, 0) + 1
    memo = root / "hashes.json"
    uses = [e.last_used for e in entries]
    return {"root": str(root), "entries": len(entries),
            "bytes": sum(e.bytes for e in entries) + (memo.stat().st_size if memo.exists() else 0),
            "linked_bytes": sum(e.bytes - e.free_bytes for e in entries),
            "by_stage": by_stage,
            "damaged": sum(e.state.startswith("damaged") for e in entries),
            "building": sum(e.state == "building" for e in entries),
            "abandoned": sum(e.state == "abandoned" for e in entries),
            "oldest_use": min(uses) if uses else None, "newest_use": max(uses) if uses else None}


def cache_note(root: str | Path, runs: str | Path | None = None) -> str:
    """One line for the end of a run: where the stage cache is, its size, how to prune it."""
    info = cache_summary(root)
    arg = f" --runs {runs if runs is not None else root}"
    limit = cache_limit_bytes()
    bound = (f"kept under {limit / 1e9:g} GB (${CACHE_MAX_ENV})" if limit is not None
             else f"no size limit (${CACHE_MAX_ENV}=none)")
    return (f"stage cache: {root} ({info['bytes'] / 1e9:.2f} GB in {info['entries']} entries, "
            f"{bound}); see `tunnelclean cache info{arg}`, free it with `tunnelclean cache "
            f"prune{arg} --max-gb N` or `--older-than DAYS`")


def bound_cache(root: str | Path) -> dict | None:
    """After a flow run: prune the least recently used entries of ``root`` beyond the cache's
    limit (:func:`cache_limit_bytes`), never a run folder's files or what the last hour used
    (the run that just ended). None when there is no limit or no cache."""
    limit = cache_limit_bytes()
    if limit is None or not Path(root).is_dir():
        return None
    return prune_cache(root, max_bytes=limit)


def prune_cache(root: str | Path, *, max_bytes: float | None = None,
                older_than_s: float | None = None, keep_recent_s: float = KEEP_RECENT_S,
                dry_run: bool = False, now: float | None = None) -> dict:
    """Remove stage-cache entries: always those that can never be reused (damaged ones, the
    builds of dead processes); with ``older_than_s``, those last used longer ago; with
    ``max_bytes``, the least recently used until the cache holds at most that many bytes.
    Never an entry whose files a run folder hard-links (a run's outputs), one being built, or
    one used within ``keep_recent_s`` (a run may be reading it). The next run that needs a
    removed entry recomputes it. ``dry_run``: say what would go, remove nothing."""
    now = time.time() if now is None else now
    entries = cache_entries(root)
    kept = {"linked": 0, "building": 0, "recent": 0}
    remove, candidates = [], []
    for e in entries:
        if e.linked:
            kept["linked"] += 1
        elif e.state == "building":
            kept["building"] += 1
        elif e.state == "abandoned" or e.state.startswith("damaged"):
            remove.append(e)
        elif now - e.last_used < keep_recent_s:
            kept["recent"] += 1
        elif older_than_s is not None and now - e.last_used > older_than_s:
            remove.append(e)
        else:
            candidates.append(e)
    if max_bytes is not None:
        total = cache_summary(root, entries)["bytes"] - sum(e.free_bytes for e in remove)
        for e in sorted(candidates, key=lambda e: e.last_used):
            if total <= max_bytes:
                break
            remove.append(e)
            total -= e.free_bytes
    if not dry_run:
        for e in remove:
            shutil.rmtree(e.path, ignore_errors=True)
    left = [e for e in entries if e not in remove]
    return {"root": str(root), "dry_run": dry_run, "removed": len(remove),
            "freed_bytes": sum(e.free_bytes for e in remove),
            "removed_paths": [str(e.path) for e in remove], "kept": kept,
            "entries_left": len(left),
            "bytes_left": cache_summary(root, left)["bytes"]}
