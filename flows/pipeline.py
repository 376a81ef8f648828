"""The denoise stage sequence (:func:`tunnelclean.denoise.sequence.run_sequence`) executed as
Prefect tasks, for the denoise and inspect flows: each stage in its cached task (its files in
``<cache root>/<stage>/<key>``), the tiles' voxel and inference tasks submitted together (in
parallel on the flow's Dask runner)."""
from __future__ import annotations

from pathlib import Path

from tunnelclean.denoise.sequence import DenoiseRun, ProgressFn, RunRequest, run_sequence
from tunnelclean_tasks.cached_stages import STAGE_TASKS, damage, method_info_task, relay_slabs

__all__ = ["denoise_stages", "stage", "PrefectStageRunner"]


def stage(name: str, refresh: list[str], cache_dir: str | None = None):
    """The task of a stage, forced to recompute when asked or when its folder is missing,
    incomplete or damaged (a file changed since it was built)."""
    t = STAGE_TASKS[name]
    why = damage(cache_dir) if cache_dir is not None else None
    if why is not None and why != "not built":
        _log().warning("cache entry %s is damaged (%s): recomputing it", cache_dir, why)
    if name in refresh or why is not None:
        return t.with_options(refresh_cache=True)
    return t


def _log():
    import logging

    from prefect import get_run_logger
    from prefect.exceptions import MissingContextError

    try:
        return get_run_logger()
    except MissingContextError:
        return logging.getLogger(__name__)


class PrefectStageRunner:
    """Executes each stage of the sequence in its task (the core's StageRunner): every stage
    as ``task(key, folder, stage, *upstream)``, the cached ones in their cache folder; each
    stage's wall time (the flow's wait for it) under its name, as the local runners time it."""

    streamed = True          # the file-based stages

    def __init__(self, cache_root: Path, refresh: list[str]):
        from tunnelclean.denoise.runners import Timer

        self.root, self.refresh = Path(cache_root), list(refresh)
        self.timer = Timer()

    def _call(self, st):
        """The stage's task, its key (None: never cached) and its folder."""
        key = getattr(st, "key", None)
        folder = str(self.root / key.split("-")[0] / key) if key else str(self.root)
        return stage(st.name, self.refresh, folder if key else None), key, folder

    def method(self, spec):
        with self.timer.stage("load_method"):
            return method_info_task(spec)

    def run(self, st, *upstream):
        t, key, folder = self._call(st)
        with self.timer.stage(st.name):
            return t(key, folder, st, *upstream)

    def run_tiles(self, jobs):
        """Submit every tile's voxel and inference tasks, then yield each tile's results in
        order; the slabs that tiles on Dask workers report go to this run's progress."""
        from tunnelclean.progress import current_sink

        with relay_slabs(_dask_client(), current_sink()):
            yield from self._run_tiles(jobs)

    def _run_tiles(self, jobs):
        import time

        futures = []
        t0 = time.perf_counter()
        for j in jobs:
            vt, vkey, vdir = self._call(j.voxel)
            it, ikey, idir = self._call(j.inference)
            vf = vt.submit(vkey, vdir, j.voxel, j.tile, j.index)
            futures.append((vf, it.submit(ikey, idir, j.inference, vf, j.index)))
        for vf, inf in futures:      # the tiles run together: the wait for each, in order
            v = vf.result()
            t1 = time.perf_counter()
            self.timer.stages["voxel"] = self.timer.stages.get("voxel", 0.0) + t1 - t0
            p = inf.result()
            t0 = time.perf_counter()
            self.timer.stages["inference"] = self.timer.stages.get("inference", 0.0) + t0 - t1
            yield v, p


def _dask_client():
    """The Dask client of the running flow's task runner (None: not on Dask)."""
    from prefect.context import FlowRunContext

    ctx = FlowRunContext.get()
    runner = getattr(ctx, "task_runner", None)
    try:
        from prefect_dask import DaskTaskRunner
    except ImportError:
        return None
    return runner.client if isinstance(runner, DaskTaskRunner) else None


def denoise_stages(request: RunRequest, cache_root: Path, refresh: list[str],
                   progress: ProgressFn | None = None) -> tuple[DenoiseRun, dict]:
    """Run the denoise stages as tasks; returns the sequence's record and each stage's wall
    time (s)."""
    runner = PrefectStageRunner(cache_root, refresh)
    return run_sequence(request, runner, progress), dict(runner.timer.stages)
