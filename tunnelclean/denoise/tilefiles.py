"""The file-based denoise stages: each reads its inputs from paths and writes its outputs to
paths, with memory bounded by one tile plus one chunk. The stage records of
:mod:`tunnelclean.denoise.sequence` call them, in the streamed run and in the Prefect tasks."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tunnelclean.denoise.outputs import OUTPUTS, OutputSet
from tunnelclean.denoise.arrays import decide, plan, predict_voxels, tiles_for, voxelize_tile
from tunnelclean.geometry.axis import Centreline, axis_sample_step, fit_centreline, sample_range
from tunnelclean.io import iter_chunks
from tunnelclean.model.labelled_tiles import extra_features

__all__ = ["axis_file", "bin_tiles", "voxel_file", "infer_file", "merge_files", "write_outputs"]


def _count(path, chunk_size) -> int:
    from tunnelclean.io import format_of

    if format_of(path) == "las":
        from tunnelclean.io.las import read_header

        return int(read_header(path).point_count)
    return sum(len(c) for c in iter_chunks(path, chunk_size))


def axis_file(input_path: Path, curved: str, chunk_size: int, work: Path, up: str = "z") -> Path:
    """Fit the centreline on every k-th point (streamed) and save it as JSON; for input
    without a LAS header, with the coordinates' minimum (``world_min``, m: the voxel grid's
    origin, :func:`tunnelclean.denoise.arrays.grid_origin_of`)."""
    from tunnelclean.io import format_of

    n = _count(input_path, chunk_size)
    k = axis_sample_step(n)
    parts, start, lo = [], 0, None
    headerless = format_of(input_path) != "las"
    for ch in iter_chunks(input_path, chunk_size):
        parts.append(ch.world[(-start) % k::k])
        if headerless and len(ch):
            m = ch.world.min(axis=0)
            lo = m if lo is None else np.minimum(lo, m)
        start += len(ch)
    sample = np.concatenate(parts)
    cl = fit_centreline(sample, curved, up)
    s_min, s_max = sample_range(cl, sample)
    out = Path(work) / "centreline.json"
    world_min = [float(v) for v in lo] if lo is not None else None
    out.write_text(json.dumps({**cl.to_dict(), "n": n, "s_min": s_min, "s_max": s_max,
                               "world_min": world_min}))
    return out


def load_centreline(path: Path) -> Centreline:
    return Centreline.from_dict(json.loads(Path(path).read_text()))


def bin_tiles(input_path: Path, centreline: Path, tile_length: float, margin: float,
              chunk_size: int, work: Path, features: list[str]) -> dict:
    """Write one ``tile_NNNNN.npz`` per tile (input indices, world and tunnel coordinates,
    ownership, extra features); returns the tile plan."""
    work = Path(work)
    cl = load_centreline(centreline)
    meta = json.loads(Path(centreline).read_text())
    tiles = plan(meta["s_min"], meta["s_max"], tile_length, margin)
    start = 0
    for c, ch in enumerate(iter_chunks(input_path, chunk_size)):
        xyz = ch.world
        loc = cl.to_local(xyz)
        ex = extra_features(ch, features)
        gidx = np.arange(start, start + len(xyz))
        for t, mem, owned in tiles_for(loc[:, 0], tiles):
            if len(mem):
                np.savez(work / f"part_t{t.index:05d}_c{c:06d}.npz", idx=gidx[mem], xyz=xyz[mem],
                         loc=loc[mem], own=owned, **{f"x_{kk}": v[mem] for kk, v in ex.items()})
        start += len(xyz)
    out = []
    for t in tiles:
        files = sorted(work.glob(f"part_t{t.index:05d}_c*.npz"))
        if not files:
            continue
        arrs = [dict(np.load(f)) for f in files]
        cat = {key: np.concatenate([a[key] for a in arrs]) for key in arrs[0]}
        path = work / f"tile_{t.index:05d}.npz"
        np.savez(path, **cat)
        for f in files:
            f.unlink()
        out.append({"index": t.index, "path": str(path), "points": int(len(cat["idx"])),
                    "tile": t.to_dict()})
    return {"tiles": out, "n": start, "plan": [t.to_dict() for t in tiles]}


def _renamed(path, old: str, new: str, suffix: str) -> Path:
    """A stage's output beside its input, ``tile_00003.npz`` -> ``voxels_00003.npz``: only the
    file name changes, never the folders above it (which may hold ``tile_`` too)."""
    path = Path(path)
    stem = path.stem[len(old):] if path.stem.startswith(old) else path.stem
    return path.with_name(f"{new}{stem}{suffix}")


def voxel_file(tile_path: Path, voxel: float | None, grid_origin, out: Path | None = None) -> dict:
    """Voxelise one tile: representatives' coordinates and features plus the inverse index."""
    d = dict(np.load(tile_path))
    g = voxelize_tile(d["xyz"], voxel, np.asarray(grid_origin))
    path = Path(out) if out else _renamed(tile_path, "tile_", "voxels_", ".npz")
    np.savez(path, inverse=g.inverse, loc=d["loc"][g.index], xyz=d["xyz"][g.index],
             **{k: v[g.index] for k, v in d.items() if k.startswith("x_")})
    return {"path": str(path), "voxels": int(len(g))}


def infer_file(voxel_path, method, seed: int, out: Path | None = None) -> dict:
    """Class probabilities of one tile's voxels (``probs_NNNNN.npy``); ``voxel_path`` may be
    the voxel stage's record."""
    if isinstance(voxel_path, dict):
        voxel_path = voxel_path["path"]
    d = dict(np.load(voxel_path))
    ex = {k[2:]: v for k, v in d.items() if k.startswith("x_")}
    p = predict_voxels(method, d["loc"], d["xyz"], ex, seed)
    path = Path(out) if out else _renamed(voxel_path, "voxels_", "probs_", ".npy")
    np.save(path, p.astype(np.float32))
    return {"path": str(path)}


def merge_files(tiles: list[dict], voxels: list[dict], probs: list[dict], n: int, scheme,
                work: Path) -> dict:
    """Every point's class code, keep flag and removal probability, from the tile whose core
    holds it, into memory maps in input order."""
    work = Path(work)
    codes = np.lib.format.open_memmap(work / "codes.npy", mode="w+", dtype=np.uint8, shape=(n,))
    keep = np.lib.format.open_memmap(work / "keep.npy", mode="w+", dtype=bool, shape=(n,))
    prob = np.lib.format.open_memmap(work / "prob.npy", mode="w+", dtype=np.float32, shape=(n,))
    filled = np.lib.format.open_memmap(work / "filled.npy", mode="w+", dtype=bool, shape=(n,))
    for t, v, pr in zip(tiles, voxels, probs):
        d = np.load(t["path"])
        inv = np.load(v["path"])["inverse"]
        p = np.load(pr["path"])[inv]
        own = d["own"]
        c, k, r = decide(p[own], scheme)
        gi = d["idx"][own]
        codes[gi], keep[gi], prob[gi] = c, k, r
        filled[gi] = True
    missing = int((~np.asarray(filled)).sum())
    if missing:
        raise RuntimeError(f"{missing} points were not covered by any tile core")
    for m in (codes, keep, prob):
        m.flush()
    return {"codes": str(work / "codes.npy"), "keep": str(work / "keep.npy"),
            "prob": str(work / "prob.npy")}


def write_outputs(input_path: Path, merged: dict, stage: Path, chunk_size: int,
                  which=OUTPUTS) -> tuple[OutputSet, dict]:
    """Stream the input again and write the outputs in ``which`` (labelled, clean, noise)."""
    from tunnelclean.io import format_of
    from tunnelclean.io.las import read_header

    header = read_header(input_path) if format_of(input_path) == "las" else None
    codes = np.load(merged["codes"], mmap_mode="r")
    keep = np.load(merged["keep"], mmap_mode="r")
    prob = np.load(merged["prob"], mmap_mode="r")
    outs = OutputSet(stage, input_path, header, which)
    counts: dict = {}
    start = 0
    for ch in iter_chunks(input_path, chunk_size):
        sl = slice(start, start + len(ch))
        c = np.asarray(codes[sl])
        outs.write_chunk(ch, c, np.asarray(keep[sl]), np.asarray(prob[sl]))
        for code, cnt in zip(*np.unique(c, return_counts=True)):
            counts[int(code)] = counts.get(int(code), 0) + int(cnt)
        start += len(ch)
    outs.close()
    return outs, counts
