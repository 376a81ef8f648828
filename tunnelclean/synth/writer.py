"""Writing synthetic samples: one LAZ (classification = LAS class codes, extra ``component``)
plus a JSON sidecar with the recipe, seed and true geometry; per-sample seeds derived from
(run seed, sample index) so sample i is the same whatever the number of workers."""
from __future__ import annotations

import datetime as _dt
import json
import time
from pathlib import Path

import numpy as np

from tunnelclean._version import code_version
from tunnelclean.io.cloud import PointCloud
from tunnelclean.io.common import atomic_path
from tunnelclean.io.las import las_header_for, write_las
from tunnelclean.synth.generator import SyntheticTunnel, generate
from tunnelclean_schemas.synth import SynthParams

__all__ = ["sample_seed", "write_sample", "generate_sample", "sample_name"]

#: LAS creation date of synthetic files: fixed, so a sample's bytes depend only on its recipe.
SYNTH_DATE = _dt.date(2024, 1, 1)


def sample_seed(seed: int, index: int) -> np.random.SeedSequence:
    """The seed of sample ``index`` of a run seeded ``seed`` (independent streams per sample)."""
    return np.random.SeedSequence([int(seed), int(index)])


def sample_name(preset: str, index: int) -> str:
    return f"{preset}_{index:05d}"


def write_sample(stem: Path, tunnel: SyntheticTunnel, params: SynthParams, seed: int,
                 index: int, scale: float = 1e-4) -> tuple[Path, Path]:
    """Write ``stem.laz`` and ``stem.json``; both atomically."""
    stem = Path(stem)
    laz = stem.with_suffix(".laz")
    cloud = PointCloud(xyz=tunnel.xyz, attributes={"component": tunnel.component})
    header = las_header_for(tunnel.xyz, point_format=6, scale=scale)
    import laspy

    header.add_extra_dim(laspy.ExtraBytesParams(name="component", type=np.uint8,
                                                description="synthetic component id"))
    las = laspy.LasData(header=header)
    las.x, las.y, las.z = tunnel.xyz[:, 0], tunnel.xyz[:, 1], tunnel.xyz[:, 2]
    las.component = tunnel.component
    las.classification = tunnel.classification
    cloud.las = las
    write_las(laz, cloud, creation_date=SYNTH_DATE)
    side = {
        "name": stem.name, "index": int(index), "seed": int(seed),
        "params": params.model_dump(mode="json"), "truth": tunnel.truth,
        "n_points": int(len(tunnel)), "code_version": code_version(),
        "class_counts": {int(c): int(n) for c, n in zip(*np.unique(tunnel.classification,
                                                                    return_counts=True))},
    }
    js = stem.with_suffix(".json")
    with atomic_path(js) as tmp:
        tmp.write_text(json.dumps(side, indent=1, sort_keys=True))
    return laz, js


def generate_sample(params: SynthParams, seed: int, index: int, out_dir: Path,
                    name: str | None = None) -> dict:
    """Generate and write sample ``index``; returns a small record (paths, counts, timings)."""
    t0 = time.perf_counter()
    tunnel = generate(params, sample_seed(seed, index))
    t1 = time.perf_counter()
    stem = Path(out_dir) / sample_name(name or params.name, index)
    laz, js = write_sample(stem, tunnel, params, seed, index)
    return {"index": int(index), "laz": str(laz), "json": str(js), "n_points": int(len(tunnel)),
            "generate_s": t1 - t0, "write_s": time.perf_counter() - t1}
