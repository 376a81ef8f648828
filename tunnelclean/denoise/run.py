"""The denoise pipeline without an orchestrator: in memory, or streamed for LAS/LAZ larger than
memory (bounded by one tile plus one chunk). ``flows/denoise.py`` wires the same stages as tasks.

Stages: ingest -> axis (from every k-th point) -> chainage -> tiles (40 m cores + margins) ->
per tile: voxelise, segment, map back -> merge (each point from the tile whose core holds it) ->
outputs (labelled, clean, noise, summary.json).
"""
from __future__ import annotations

import logging
import shutil
import tempfile
from pathlib import Path

import numpy as np

from tunnelclean_schemas.denoise import SENSOR_VOXEL, DenoiseParams
from tunnelclean._version import code_version
from tunnelclean.denoise.methods import MethodSpec, get_method
from tunnelclean.denoise.outputs import OutputSet, prepare_out_dir, publish
from tunnelclean.denoise.qa import check_file, surface_check
from tunnelclean.denoise.stages import (Timer, axis_sample_step, decide, fit_centreline,
                                        grid_origin_of, peak_rss_mb, plan, sample_range,
                                        segment_points, tiles_for)
from tunnelclean.errors import MissingFileError, naming
from tunnelclean.io.staging import abandon_stage
from tunnelclean.io import file_hash, format_of, read
from tunnelclean.model.dataset import extra_features

__all__ = ["denoise", "method_spec", "resolve_voxel", "should_stream", "build_summary", "class_counts",
           "flow_cache_dir", "tile_warning"]

log = logging.getLogger(__name__)


def method_spec(p: DenoiseParams) -> MethodSpec:
    import json

    opts = {"sor_k": p.sor_k, "sor_sigma": p.sor_sigma, "radius_nb": p.radius_nb,
            "radius_r": p.radius_r, "geometric_threshold": p.geometric_threshold,
            "ensemble_model": p.ensemble_model}
    # a shipped name with --method point-transformer resolves to its -pt sibling (NetworkMethod)
    return MethodSpec(method=p.method, model=p.model, device=p.device, stride=p.stride,
                      slabs=p.slabs, options=json.dumps(opts, sort_keys=True))


def resolve_voxel(p: DenoiseParams, method) -> float | None:
    """The voxel size: as asked, else the model's (it was trained at it); filters without a
    model work on the raw points (None), as their users run them."""
    if p.voxel:
        return p.voxel
    if p.method in ("sor", "radius", "geometric"):
        return None
    return method.voxel or SENSOR_VOXEL[p.sensor]


def should_stream(p: DenoiseParams) -> bool:
    if p.stream != "auto":
        return p.stream == "yes"
    if format_of(p.input) != "las":
        return False
    from tunnelclean.io.las import read_header

    return read_header(p.input).point_count > p.memory_points


def class_counts(scheme, counts: dict) -> dict:
    """Points per class name and per LAS code, from a {code: count} mapping."""
    by_code = {str(c): int(counts.get(c, counts.get(str(c), 0))) for c in scheme.codes}
    return {"counts_by_class": {n: by_code[str(c)] for n, c in zip(scheme.classes, scheme.codes)},
            "counts_by_code": by_code}


def build_summary(p: DenoiseParams, describe: dict, scheme, voxel, axis: dict, tiles: list[dict],
                  counts: dict, n: int, timings: dict, n_voxels: int, streamed: bool,
                  warnings: list[str], input_sha256: str | None = None) -> dict:
    """The run's summary.json (the same fields from the CLI run and the flow)."""
    return {
        "input": str(p.input), "input_sha256": input_sha256 or file_hash(p.input), "points": int(n),
        **class_counts(scheme, counts), "method": describe, "scheme": scheme.name,
        "kept_classes": list(scheme.keep), "voxel": voxel, "voxels": int(n_voxels),
        "params": p.model_dump(mode="json"), "axis": axis, "tiles": tiles, "streamed": streamed,
        "timings_s": timings, "total_s": float(sum(timings.values())),
        "peak_rss_mb": peak_rss_mb(), "code_version": code_version(), "warnings": warnings,
    }


def _summary(p, method, voxel, cl, tiles, counts, n, timer, n_voxels, streamed, warnings) -> dict:
    return build_summary(p, method.describe(), method.scheme, voxel,
                         {"curved": cl.curved, "length": cl.length}, [t.to_dict() for t in tiles],
                         counts, n, timer.stages, n_voxels, streamed, warnings)


def denoise(p: DenoiseParams, progress=None) -> dict:
    """Run the pipeline; returns the summary (also written to ``out/summary.json``)."""
    if not Path(p.input).is_file():
        raise MissingFileError(p.input, "no such file", "check the path")
    format_of(p.input)
    stage_dir = prepare_out_dir(p.out, p.overwrite)
    try:
        with naming(p.input):
            summary = (_denoise_streamed if should_stream(p) else _denoise_memory)(p, stage_dir,
                                                                                 progress)
        publish(stage_dir, p.out)
        return summary
    finally:
        abandon_stage(stage_dir)      # a no-op after publishing; else removes it, frees the lock


def flow_cache_dir(out) -> Path:
    """Where the denoise flow keeps its stage cache: beside the output folder, so a later run
    into the same folder (another model, another voxel) reuses every stage that did not change."""
    out = Path(out)
    return out.parent / f".{out.name}.cache"


def tile_warning(length: float, p) -> list[str]:
    """The summary's note for a tunnel shorter than one tile (every route)."""
    if length < p.tile_length:
        return [f"tunnel is {length:.1f} m long, shorter than one {p.tile_length:g} m tile: "
                "processed as a single tile"]
    return []


def _denoise_memory(p: DenoiseParams, stage: Path, progress) -> dict:
    timer = Timer()
    with timer.stage("load_method"):
        method = get_method(method_spec(p))
    voxel = resolve_voxel(p, method)
    with timer.stage("ingest"):
        cloud = read(p.input)
        xyz = cloud.world
        extra = extra_features(cloud, method.features)
    n = len(xyz)
    with timer.stage("axis"):
        sample = xyz[:: axis_sample_step(n)]
        cl = fit_centreline(sample, p.curved)
        local = cl.to_local(xyz)
        tiles = plan(*sample_range(cl, sample), p.tile_length, p.margin)
    grid_origin = grid_origin_of(p.input, xyz.min(axis=0))
    probs = None
    n_vox = 0
    check = surface_check(method, tiles)
    with timer.stage("segment"):
        for t, mem, owned in tiles_for(local[:, 0], tiles):
            pr, nv = segment_points(method, xyz[mem], local[mem],
                                    {k: v[mem] for k, v in extra.items()}, voxel, grid_origin,
                                    seed=p.seed + t.index, check=check, tile_index=t.index)
            if probs is None:
                probs = np.zeros((n, pr.shape[1]), dtype=np.float32)
            probs[mem[owned]] = pr[owned]
            n_vox += nv
            if progress:
                progress(t, len(tiles))
    codes, keep, remove_p = decide(probs, method.scheme)
    with timer.stage("write"):
        outs = OutputSet(stage, p.input, cloud.las.header if cloud.las is not None else None,
                         p.outputs)
        outs.write_chunk(cloud, codes, keep, remove_p)
        outs.close()
    counts = dict(zip(*np.unique(codes, return_counts=True)))
    summary = _summary(p, method, voxel, cl, tiles, counts, n, timer, n_vox, False,
                       tile_warning(cl.length, p))
    summary["qa"] = check.result()
    summary["outputs"] = outs.names
    outs.write_summary(summary)
    return summary


def _denoise_streamed(p: DenoiseParams, stage: Path, progress) -> dict:
    """Bounded memory: stream to find the axis, bin points into per-tile files, voxelise and
    segment each tile, merge labels into memory maps, stream the input again to write."""
    from tunnelclean.denoise import tilefiles as tf

    timer = Timer()
    with timer.stage("load_method"):
        method = get_method(method_spec(p))
    voxel = resolve_voxel(p, method)
    feats = method.features
    work = Path(tempfile.mkdtemp(prefix=".tiles-", dir=stage))
    try:
        with timer.stage("axis"):
            cl_path = tf.axis_file(p.input, p.curved, p.chunk_size, work)
        with timer.stage("tile"):
            binned = tf.bin_tiles(p.input, cl_path, p.tile_length, p.margin, p.chunk_size, work, feats)
        origin = grid_origin_of(p.input)
        vox, probs = [], []
        check = surface_check(method, tf.tile_specs(binned["plan"]))
        for t in binned["tiles"]:
            with timer.stage("voxel"):
                vox.append(tf.voxel_file(Path(t["path"]), voxel, origin))
            with timer.stage("segment"):
                probs.append(tf.infer_file(Path(vox[-1]["path"]), method, p.seed + t["index"]))
                check_file(check, t["index"], vox[-1], probs[-1])
            if progress:
                progress(t, len(binned["tiles"]))
        with timer.stage("merge"):
            merged = tf.merge_files(binned["tiles"], vox, probs, binned["n"], method.scheme, work)
        with timer.stage("write"):
            outs, counts = tf.write_outputs(p.input, merged, stage, p.chunk_size, p.outputs)
        cl = tf.load_centreline(cl_path)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    n_vox = sum(v["voxels"] for v in vox)
    summary = _summary(p, method, voxel, cl, tf.tile_specs(binned["plan"]), counts, binned["n"],
                       timer, n_vox, True, tile_warning(cl.length, p))
    summary["qa"] = check.result()
    summary["outputs"] = outs.names
    outs.write_summary(summary)
    return summary
