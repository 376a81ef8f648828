"""Flow: denoise one cloud. ingest -> axis -> tile -> voxel and inference per tile (Dask) ->
merge -> outputs; the same stage functions as ``tunnelclean denoise`` (tunnelclean.denoise)."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from prefect import flow, get_run_logger

from tunnelclean_flows.pipeline import denoise_stages
from tunnelclean_flows.runners import dask_runner, deployment_runner
from tunnelclean.labels import get_scheme
from tunnelclean_schemas.denoise import SENSOR_VOXEL, DenoiseParams

__all__ = ["denoise_flow", "run_denoise"]


@flow(name="denoise", task_runner=deployment_runner())
def denoise_flow(params: DenoiseParams) -> dict:
    """Clean ``params.input`` into ``params.out``; returns the run summary."""
    from tunnelclean.denoise.outputs import prepare_out_dir, publish
    from tunnelclean.denoise.run import build_summary, flow_cache_dir, method_spec, tile_warning
    from tunnelclean.io.staging import abandon_stage

    log = get_run_logger()
    t0 = time.perf_counter()
    stage = prepare_out_dir(params.out, params.overwrite)
    try:
        res = denoise_stages(str(params.input), method_spec(params), params.voxel,
                             SENSOR_VOXEL[params.sensor], params.tile_length, params.margin,
                             params.curved, params.chunk_size, params.seed,
                             flow_cache_dir(params.out), [], outputs=tuple(params.outputs))
        outs = res["outputs"]
        for kind, path in outs["paths"].items():
            os.replace(path, stage / outs["names"][kind])
        cl = json.loads(Path(res["axis"]["centreline"]).read_text())
        length = float(cl["s"][-1])
        # the flow always runs the file-based (streamed) stages, as the streamed CLI route does
        summary = build_summary(
            params, res["method"]["describe"], get_scheme(res["method"]["scheme"]), res["voxel"],
            {"curved": cl["curved"], "length": length}, res["tile"]["plan"],
            outs["counts"], res["tile"]["n"], {"flow": time.perf_counter() - t0},
            sum(v["voxels"] for v in res["voxels"]), True, tile_warning(length, params),
            res["ingest"]["sha256"])
        summary.update(outputs=outs["names"], engine="prefect", qa=res["qa"],
                       stage_cache=str(flow_cache_dir(params.out)))
        (stage / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
        publish(stage, params.out)
        log.info("denoised %d points: %s", summary["points"], summary["counts_by_class"])
        return summary
    finally:
        abandon_stage(stage)          # a no-op after publishing; else removes it, frees the lock


def run_denoise(params: DenoiseParams) -> dict:
    """The flow on a Dask task runner (an existing cluster when ``dask_address`` is set)."""
    return denoise_flow.with_options(task_runner=dask_runner(params.workers, params.dask_address))(params)
