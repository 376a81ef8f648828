"""Flow: generate N labelled synthetic tunnels in parallel on Dask, one task per sample."""
from __future__ import annotations

import time
from pathlib import Path

from prefect import flow, get_run_logger

from tunnelclean.synth.batch import prepare_output, resolve_config, write_manifest
from tunnelclean_flows.runners import dask_runner, deployment_runner
from tunnelclean_schemas.synth import SynthesizeParams
from tunnelclean_tasks.synthesize import generate_sample_task

__all__ = ["synthesize", "run_synthesize"]


@flow(name="synthesize", log_prints=False, task_runner=deployment_runner())
def synthesize(params: SynthesizeParams) -> dict:
    """Generate ``params.n`` samples; returns the manifest (paths, hashes, counts)."""
    log = get_run_logger()
    t0 = time.perf_counter()
    cfg = resolve_config(params)
    indices = prepare_output(params, cfg)
    config = cfg.model_dump(mode="json")
    futures = [generate_sample_task.submit(config, params.seed, i, str(params.out)) for i in indices]
    records = [f.result() for f in futures]
    manifest = write_manifest(Path(params.out), cfg, params, records, time.perf_counter() - t0)
    log.info("wrote %d samples (%d points) to %s", len(records), manifest["total_points"], params.out)
    return {k: manifest[k] for k in ("n", "dataset_hash", "total_points", "wall_s")} | {
        "out": str(params.out), "samples": [r["laz"] for r in manifest["samples"]]}


def run_synthesize(params: SynthesizeParams) -> dict:
    """Run the flow on a Dask task runner chosen from the parameters."""
    runner = dask_runner(params.workers, params.dask_address)
    return synthesize.with_options(task_runner=runner)(params)
