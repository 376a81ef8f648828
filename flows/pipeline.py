"""The denoise stage sequence (:func:`tunnelclean.denoise.sequence.run_sequence`) executed as
Prefect tasks, for the denoise and inspect flows: each stage in its cached task (its files in
``<cache root>/<stage>/<key>``), the tiles' voxel and inference tasks submitted together (in
parallel on the flow's Dask runner)."""
from __future__ import annotations

from pathlib import Path

from tunnelclean.denoise.sequence import DenoiseRun, ProgressFn, RunRequest, run_sequence
from tunnelclean_tasks.qa import qa_task
from tunnelclean_tasks.cached_stages import STAGE_TASKS, damage, ingest_task, method_info_task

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
    """Executes each stage of the sequence in its task (the core's StageRunner)."""

    streamed = True          # the file-based stages

    def __init__(self, cache_root: Path, refresh: list[str]):
        self.root, self.refresh = Path(cache_root), list(refresh)

    def _dir(self, key: str) -> str:
        return str(self.root / key.split("-")[0] / key)

    def _task(self, st):
        return stage(st.name, self.refresh, self._dir(st.key))

    def method(self, spec):
        return method_info_task(spec)

    def run(self, st, *upstream):
        if st.name == "ingest":
            return ingest_task(st, str(self.root))
        if st.name == "qa":
            return qa_task(st, *upstream)
        return self._task(st)(st.key, self._dir(st.key), st, *upstream)

    def run_tiles(self, jobs):
        futures = []
        for j in jobs:
            vf = self._task(j.voxel).submit(j.voxel.key, self._dir(j.voxel.key), j.voxel, j.tile,
                                            j.index)
            futures.append((vf, self._task(j.inference).submit(
                j.inference.key, self._dir(j.inference.key), j.inference, vf, j.index)))
        for vf, inf in futures:
            yield vf.result(), inf.result()


def denoise_stages(request: RunRequest, cache_root: Path, refresh: list[str],
                   progress: ProgressFn | None = None) -> DenoiseRun:
    """Run the denoise stages as tasks; returns the sequence's record."""
    return run_sequence(request, PrefectStageRunner(cache_root, refresh), progress)
