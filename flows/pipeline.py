"""The stage graph shared by the denoise and inspect flows: ingest -> axis -> tile -> voxel and
inference per tile (in parallel on the flow's Dask runner) -> merge -> outputs. Keys chain, so a
change upstream invalidates everything downstream and nothing else."""
from __future__ import annotations

from pathlib import Path

from tunnelclean_tasks.qa import qa_task
from tunnelclean_tasks.stages import STAGE_TASKS, damage, ingest_task, key_of, method_info_task

__all__ = ["denoise_stages", "stage"]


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


def _dir(root: Path, key: str) -> str:
    return str(Path(root) / key.split("-")[0] / key)


def denoise_stages(input_path: str, spec, voxel_override, sensor_voxel: float, tile_length: float,
                   margin: float, curved: str, chunk_size: int, seed: int, cache_root: Path,
                   refresh: list[str], progress=None,
                   outputs: tuple = ("labelled", "clean", "noise")) -> dict:
    """Run the denoise stages; returns every stage's small result record."""
    from tunnelclean.denoise.stages import grid_origin_of

    ing = ingest_task(input_path, str(cache_root))
    info = method_info_task(spec)
    if voxel_override:
        voxel = voxel_override
    elif spec.method in ("sor", "radius", "geometric"):
        voxel = None
    else:
        voxel = info["voxel"] or sensor_voxel
    k_axis = key_of("axis", ing["sha256"], curved)
    ax = stage("axis", refresh, _dir(cache_root, k_axis))(k_axis, _dir(cache_root, k_axis), input_path, curved, chunk_size)
    k_tile = key_of("tile", k_axis, tile_length, margin, info["features"])
    binned = stage("tile", refresh, _dir(cache_root, k_tile))(k_tile, _dir(cache_root, k_tile), input_path, ax["centreline"],
                                    tile_length, margin, chunk_size, info["features"])
    if ing["format"] == "las":
        origin = [float(v) for v in grid_origin_of(input_path)]
    else:
        import numpy as np

        from tunnelclean.io import read

        origin = [float(v) for v in np.floor(read(input_path).world.min(axis=0))]
    weights = info["describe"].get("weights_sha256") or info["describe"]
    vox_f, inf_f, inf_keys = [], [], []
    tiles = binned["tiles"]
    for t in tiles:
        kv = key_of("voxel", k_tile, t["index"], voxel, origin)
        vf = stage("voxel", refresh, _dir(cache_root, kv)).submit(kv, _dir(cache_root, kv), t["path"], voxel, origin,
                                            t["index"])
        ki = key_of("inference", kv, weights, spec.method, spec.stride, spec.slabs, spec.options,
                    seed + t["index"])
        inf_f.append(stage("inference", refresh, _dir(cache_root, ki)).submit(ki, _dir(cache_root, ki), vf, spec,
                                                        seed + t["index"], t["index"]))
        vox_f.append(vf)
        inf_keys.append(ki)
    vox = [f.result() for f in vox_f]
    probs = []
    for i, f in enumerate(inf_f):
        probs.append(f.result())
        if progress:
            progress(i + 1, len(inf_f))
    # the inference futures carry the voxel record (a future input); keep the plain paths
    probs = [{"path": p["path"]} for p in probs]
    check = qa_task(spec, binned["plan"], tiles, vox, probs)
    k_merge = key_of("merge", inf_keys, info["scheme"])
    merged = stage("merge", refresh, _dir(cache_root, k_merge))(k_merge, _dir(cache_root, k_merge), tiles, vox, probs,
                                     binned["n"], info["scheme"])
    k_out = key_of("outputs", k_merge, chunk_size, list(outputs))
    outs = stage("outputs", refresh, _dir(cache_root, k_out))(k_out, _dir(cache_root, k_out), input_path, merged,
                                                              chunk_size, tuple(outputs))
    return {"ingest": ing, "method": info, "voxel": voxel, "axis": ax, "tile": binned,
            "voxels": vox, "merge": merged, "outputs": outs, "qa": check, "keys": {
                "axis": k_axis, "tile": k_tile, "merge": k_merge, "outputs": k_out}}
