"""Tasks of the denoise flow: each reads paths and writes paths (tile files, memory maps)."""
from __future__ import annotations

from pathlib import Path

from prefect import task
from prefect.cache_policies import NO_CACHE

from tunnelclean.denoise import tilefiles as tf
from tunnelclean.denoise.methods import MethodSpec, get_method
from tunnelclean.io import file_hash

__all__ = ["ingest_task", "axis_task", "tile_task", "voxel_task", "inference_task", "merge_task",
           "outputs_task", "method_info_task"]


@task(name="ingest", cache_policy=NO_CACHE)
def ingest_task(input_path: str) -> dict:
    from tunnelclean.io import format_of, read

    fmt = format_of(input_path)
    if fmt != "las":
        read(input_path)          # validates the file (clear errors) before any work starts
    return {"input": input_path, "sha256": file_hash(Path(input_path)), "format": fmt}


@task(name="method", cache_policy=NO_CACHE)
def method_info_task(spec: MethodSpec) -> dict:
    m = get_method(spec)
    return {"voxel": getattr(m, "voxel", None), "scheme": m.scheme.name,
            "features": list(getattr(getattr(m, "cfg", None), "features", ["xyz"])),
            "describe": m.describe}


@task(name="axis", cache_policy=NO_CACHE)
def axis_task(input_path: str, curved: str, chunk_size: int, work: str) -> str:
    return str(tf.axis_file(Path(input_path), curved, chunk_size, Path(work)))


@task(name="tile", cache_policy=NO_CACHE)
def tile_task(input_path: str, centreline: str, tile_length: float, margin: float,
              chunk_size: int, work: str, features: list[str]) -> dict:
    return tf.bin_tiles(Path(input_path), Path(centreline), tile_length, margin, chunk_size,
                        Path(work), features)


@task(name="voxel", cache_policy=NO_CACHE, task_run_name="voxel-tile-{index}")
def voxel_task(tile_path: str, voxel: float, grid_origin: list[float], index: int) -> dict:
    return tf.voxel_file(Path(tile_path), voxel, grid_origin)


@task(name="inference", cache_policy=NO_CACHE, task_run_name="inference-tile-{index}")
def inference_task(voxel: dict, spec: MethodSpec, seed: int, index: int) -> dict:
    # get_method caches per worker process: the model is loaded once per worker
    return tf.infer_file(Path(voxel["path"]), get_method(spec), seed)


@task(name="merge", cache_policy=NO_CACHE)
def merge_task(tiles: list[dict], voxels: list[dict], probs: list[dict], n: int, scheme: str,
               work: str) -> dict:
    from schemas.classes import get_scheme

    return tf.merge_files(tiles, voxels, probs, n, get_scheme(scheme), Path(work))


@task(name="outputs", cache_policy=NO_CACHE)
def outputs_task(input_path: str, merged: dict, stage: str, chunk_size: int) -> dict:
    outs, counts = tf.write_outputs(Path(input_path), merged, Path(stage), chunk_size)
    return {"names": outs.names, "counts": {str(k): v for k, v in counts.items()},
            "written": outs.counts}
