"""Flow: denoise one cloud. ingest -> axis -> tile -> voxel and inference per tile (Dask) ->
merge -> outputs; the same stage functions as ``tunnelclean denoise`` (tunnelclean.denoise)."""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from prefect import flow, get_run_logger

from flows.runners import dask_runner
from schemas.denoise import SENSOR_VOXEL, DenoiseParams
from tasks.denoise import (axis_task, inference_task, ingest_task, merge_task, method_info_task,
                           outputs_task, tile_task, voxel_task)

__all__ = ["denoise_flow", "run_denoise"]


@flow(name="denoise")
def denoise_flow(params: DenoiseParams) -> dict:
    """Clean ``params.input`` into ``params.out``; returns the run summary."""
    from tunnelclean.denoise.outputs import prepare_out_dir, publish
    from tunnelclean.denoise.run import method_spec
    from tunnelclean.denoise.stages import Timer, grid_origin_of, peak_rss_mb
    from tunnelclean._version import code_version

    log = get_run_logger()
    t0 = time.perf_counter()
    stage = prepare_out_dir(params.out, params.overwrite)
    work = Path(tempfile.mkdtemp(prefix=".tiles-", dir=stage))
    try:
        spec = method_spec(params)
        ing = ingest_task(str(params.input))
        info = method_info_task(spec)
        voxel = params.voxel or info["voxel"] or SENSOR_VOXEL[params.sensor]
        cl = axis_task(str(params.input), params.curved, params.chunk_size, str(work))
        binned = tile_task(str(params.input), cl, params.tile_length, params.margin,
                           params.chunk_size, str(work), info["features"])
        origin = [float(v) for v in grid_origin_of(params.input, None)] \
            if ing["format"] == "las" else _min_origin(params.input)
        tiles = binned["tiles"]
        vox = [voxel_task.submit(t["path"], voxel, origin, t["index"]) for t in tiles]
        probs = [inference_task.submit(v, spec, params.seed + t["index"], t["index"])
                 for v, t in zip(vox, tiles)]
        vox_r = [v.result() for v in vox]
        probs_r = [p.result() for p in probs]
        merged = merge_task(tiles, vox_r, probs_r, binned["n"], info["scheme"], str(work))
        outs = outputs_task(str(params.input), merged, str(stage), params.chunk_size)
        summary = _flow_summary(params, ing, info, voxel, binned, vox_r, outs, t0, code_version(),
                                peak_rss_mb())
        import json

        (stage / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
        shutil.rmtree(work, ignore_errors=True)
        publish(stage, params.out)
        log.info("denoised %d points: %s", binned["n"], summary["counts_by_class"])
        return summary
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _min_origin(path) -> list[float]:
    import numpy as np

    from tunnelclean.io import read

    return [float(v) for v in np.floor(read(path).world.min(axis=0))]


def _flow_summary(p, ing, info, voxel, binned, vox, outs, t0, version, rss) -> dict:
    from schemas.classes import get_scheme

    scheme = get_scheme(info["scheme"])
    by_code = {str(c): int(outs["counts"].get(str(c), 0)) for c in scheme.codes}
    return {"input": str(p.input), "input_sha256": ing["sha256"], "points": binned["n"],
            "counts_by_class": {n: by_code[str(c)] for n, c in zip(scheme.classes, scheme.codes)},
            "counts_by_code": by_code, "method": info["describe"], "scheme": scheme.name,
            "kept_classes": list(scheme.keep), "voxel": voxel,
            "voxels": int(sum(v["voxels"] for v in vox)), "params": p.model_dump(mode="json"),
            "tiles": binned["plan"], "streamed": True, "outputs": outs["names"],
            "total_s": time.perf_counter() - t0, "peak_rss_mb": rss, "code_version": version,
            "engine": "prefect"}


def run_denoise(params: DenoiseParams) -> dict:
    """The flow on a Dask task runner (an existing cluster when ``dask_address`` is set)."""
    return denoise_flow.with_options(task_runner=dask_runner(params.workers, params.dask_address))(params)
