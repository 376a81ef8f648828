"""Each denoise stage's work on arrays (the tile plan, a tile's voxels on the global grid, their
class probabilities, the labels decided from them): the stages' ``run`` and ``in_memory`` twins
and the guard call these, so every route agrees point for point."""
from __future__ import annotations

import logging

import numpy as np

from tunnelclean.geometry.axis import near_bulk
from tunnelclean.geometry.tiling import TileSpec, core_tile, plan_tiles, tile_members
from tunnelclean.geometry.voxel import voxel_downsample

__all__ = ["plan", "segment_points", "voxelize_tile", "predict_voxels", "predict_grid",
           "tiles_for", "decide",
           "grid_origin_of"]

log = logging.getLogger(__name__)


def plan(s_min: float, s_max: float, tile_length: float, margin: float) -> list[TileSpec]:
    return plan_tiles(s_min, s_max, tile_length, margin)


def voxelize_tile(world: np.ndarray, voxel: float | None, grid_origin: np.ndarray):
    """The tile's voxels on the global grid (so neighbouring tiles' voxels line up); ``None``
    keeps every point (identity grid). A stray point far from the tile's bulk
    (:func:`tunnelclean.geometry.axis.near_bulk`) is a voxel of its own, after the others: the
    grid does not span the empty space to it (10,000 km of 1 cm cells overflow its keys)."""
    from tunnelclean.geometry.voxel import VoxelGrid

    if voxel is None:
        ident = np.arange(len(world), dtype=np.int64)
        return VoxelGrid(ident, ident, np.ones(len(world), np.int64), 0.0)
    near = near_bulk(world)
    if near.all():
        return voxel_downsample(world, voxel, origin=grid_origin)
    inner, far = np.flatnonzero(near), np.flatnonzero(~near)
    g = voxel_downsample(world[inner], voxel, origin=grid_origin)
    inverse = np.empty(len(world), dtype=np.int64)
    inverse[inner] = g.inverse
    inverse[far] = len(g) + np.arange(len(far))
    return VoxelGrid(np.r_[inner[g.index], far], inverse,
                     np.r_[g.counts, np.ones(len(far), np.int64)], g.size)


def predict_voxels(method, local: np.ndarray, world: np.ndarray, extra: dict, seed: int):
    """Class probabilities of a tile's voxel representatives. Voxels far from the tile's bulk
    (:func:`tunnelclean.geometry.axis.near_bulk`: a stray point hundreds of metres off) are
    noise, with certainty; the method never sees them."""
    near = near_bulk(local)
    if near.all() and len(near):
        return method.predict(local, world, extra, seed=seed)
    sch = method.scheme
    out = np.zeros((len(local), sch.num_classes), dtype=np.float32)
    out[:, sch.index(sch.fold["noise"])] = 1.0
    if near.any():
        p = method.predict(local[near], world[near], {k: v[near] for k, v in extra.items()},
                           seed=seed)
        out = out.astype(p.dtype)
        out[near] = p
    return out


def predict_grid(method, world: np.ndarray, local: np.ndarray, extra: dict, grid,
                 seed: int) -> np.ndarray:
    """Class probabilities of the voxels of ``grid`` (:func:`voxelize_tile` of these points),
    predicted on their representative points."""
    rep = grid.index
    return predict_voxels(method, local[rep], world[rep], {k: v[rep] for k, v in extra.items()},
                          seed)


def segment_points(method, world: np.ndarray, local: np.ndarray, extra: dict, voxel: float,
                   grid_origin: np.ndarray, seed: int, check=None,
                   tile_index: int = 0) -> tuple[np.ndarray, int]:
    """Per-point class probabilities of one tile's points: voxelise on the global grid, predict
    the voxels, map back through the inverse index. ``check`` (a
    :class:`tunnelclean.denoise.qa.SurfaceCheck`) sees the tile's voxels and their predictions."""
    g = voxelize_tile(world, voxel, grid_origin)
    p = predict_grid(method, world, local, extra, g, seed)
    if check is not None:
        check.add(tile_index, local[g.index], p)
    return p[g.inverse], len(g)


def decide(probs: np.ndarray, scheme) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Class codes, keep mask and removal probability (1 - P(kept classes)) per point."""
    idx = probs.argmax(axis=1)
    keep_cls = np.array([c in scheme.keep for c in scheme.classes])
    remove_p = 1.0 - probs[:, keep_cls].sum(axis=1)
    return scheme.index_to_codes(idx), keep_cls[idx], np.clip(remove_p, 0, 1).astype(np.float32)


def tiles_for(s: np.ndarray, tiles: list[TileSpec]):
    """(tile, indices of the points it processes, mask of those it owns) for every tile."""
    core = core_tile(s, tiles)
    for t in tiles:
        mem = np.flatnonzero(tile_members(s, t, t.index == 0, t.index == len(tiles) - 1))
        yield t, mem, core[mem] == t.index


def grid_origin_of(path, xyz_min=None) -> np.ndarray:
    """Voxel-grid origin: the whole-metre corner below the header minimum for LAS/LAZ (known
    before reading any point), else below the coordinates' minimum ``xyz_min`` (m), which other
    formats must give (:func:`tunnelclean.io.common.float32_origin`, the corner the readers'
    float32 offsets use)."""
    from tunnelclean.io import format_of
    from tunnelclean.io.common import float32_origin

    if format_of(path) == "las":
        from tunnelclean.io.las import read_header

        return float32_origin(read_header(path).mins)
    if xyz_min is None:
        raise ValueError(f"{path}: the grid origin of a cloud without a header needs its "
                         "coordinates' minimum")
    return float32_origin(xyz_min)
