"""Flow: denoise one cloud. The core's stage sequence (ingest -> axis -> tile -> voxel and
inference per tile (Dask) -> merge -> outputs) as cached tasks; the same stages and the same
summary as ``tunnelclean denoise`` (tunnelclean.denoise)."""
from __future__ import annotations

import os
import time

from prefect import flow, get_run_logger

from tunnelclean.denoise.outputs import prepare_out_dir, publish, write_summary
from tunnelclean.denoise.runners import build_summary, flow_cache_dir
from tunnelclean.denoise.sequence import RunRequest
from tunnelclean.io.publish import abandon_stage
from tunnelclean_flows.pipeline import denoise_stages
from tunnelclean_flows.runners import StageSink, deployment_runner, run_here
from tunnelclean_schemas.denoise import DenoiseParams
from tunnelclean_tasks.cached_stages import bound_cache, cache_limit_bytes

__all__ = ["denoise_flow", "run_denoise"]


@flow(name="denoise", task_runner=deployment_runner())
def denoise_flow(params: DenoiseParams) -> dict:
    """Clean ``params.input`` into ``params.out``; returns the run summary."""
    log = get_run_logger()
    t0 = time.perf_counter()
    cache_limit_bytes()         # a bad $TUNNELCLEAN_CACHE_MAX_GB: refused before any work
    stage = prepare_out_dir(params.out, params.overwrite)
    try:
        run, timings = denoise_stages(RunRequest.of(params), flow_cache_dir(params.out), [],
                                      progress=STAGES.fn)
        for kind, path in run.outputs.paths.items():
            os.replace(path, stage / run.outputs.names[kind])
        summary = build_summary(params, run, timings)
        summary["total_s"] = time.perf_counter() - t0       # with the flow's own time
        summary.update(engine="prefect", stage_cache=str(flow_cache_dir(params.out)))
        write_summary(stage, summary)
        publish(stage, params.out)
        bound_cache(flow_cache_dir(params.out))
        log.info("denoised %d points: %s", summary["points"], summary["counts_by_class"])
        return summary
    finally:
        abandon_stage(stage)          # a no-op after publishing; else removes it, frees the lock


#: Where this process's denoise flow reports its stages.
STAGES = StageSink()


def run_denoise(params: DenoiseParams, progress=None) -> dict:
    """The flow on a Dask task runner (an existing cluster when ``dask_address`` is set);
    ``progress`` gets each stage's :class:`tunnelclean.denoise.sequence.Progress` events."""
    return run_here(denoise_flow, params, STAGES, progress)
