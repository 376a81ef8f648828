"""Many samples at once, without an orchestrator: serially or on a local process pool.

The synthesize flow runs the same per-sample function as Prefect tasks on Dask; both write the
same files because each sample's seed depends only on (run seed, index).
"""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path


from tunnelclean._version import code_version
from tunnelclean.errors import ConfigError, OutputExistsError
from tunnelclean.io.common import atomic_path, file_hash
from tunnelclean.synth.writer import generate_sample, sample_name
from tunnelclean_schemas.synth import SynthesizeParams, SynthParams, apply_overrides, load_preset

__all__ = ["resolve_config", "prepare_output", "synthesize_local", "write_manifest",
           "check_plan", "MAX_SAMPLE_POINTS"]

log = logging.getLogger(__name__)

#: Most surface points one sample may plan: a sample is generated in memory, about 150 bytes a
#: point at its peak (40 million: about 6 GB). The presets plan 1 to 13 million.
MAX_SAMPLE_POINTS = 40_000_000
#: Samples whose plan is drawn before a run (spread over its indices; each takes ~20 ms).
PLANNED_SAMPLES = 16


def resolve_config(params: SynthesizeParams) -> SynthParams:
    """The generator recipe of a run: explicit config, else the preset, then overrides."""
    if params.config is not None:
        cfg = params.config
    elif params.preset:
        cfg = load_preset(params.preset)
    else:
        raise ConfigError("give a preset or a config")
    try:
        return apply_overrides(cfg, params.overrides)
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"invalid override {params.overrides}: {exc}") from exc


def check_plan(params: SynthesizeParams, cfg: SynthParams, indices: list[int]) -> int:
    """Refuse a run whose samples would plan more than MAX_SAMPLE_POINTS surface points (their
    grids at the drawn resolution and length, and at the ends of the recipe's ranges), before
    anything is written; returns the largest plan."""
    from tunnelclean.synth.generator import planned_points
    from tunnelclean.synth.writer import sample_seed

    step = max(1, len(indices) // PLANNED_SAMPLES)
    worst = (0, None, None)
    for i in indices[::step][:PLANNED_SAMPLES]:
        cells, drawn = planned_points(cfg, sample_seed(params.seed, i))
        if cells > worst[0]:
            worst = (cells, i, drawn)
    cells, i, drawn = worst
    if drawn is None:
        return 0
    res, length = drawn["resolution"], drawn["length"]
    if not cfg.variants and not cfg.sensors:
        # a draw at the recipe's finest resolution and longest length (its ranges' ends)
        res = min(cfg.resolution) if isinstance(cfg.resolution, tuple) else cfg.resolution
        length = max(max(cfg.length) if isinstance(cfg.length, tuple) else cfg.length, length)
        cells = int(cells * (drawn["resolution"] / res) ** 2 * (length / drawn["length"]))
    if cells > MAX_SAMPLE_POINTS:
        raise ConfigError(
            f"sample {i} would hold up to about {cells:,} points (resolution {res:g} m over "
            f"{length:g} m; at most "
            f"{MAX_SAMPLE_POINTS:,} per sample, about {MAX_SAMPLE_POINTS * 150 / 1e9:.0f} GB "
            f"of memory to generate); use a coarser resolution or a shorter length, e.g. "
            f"--set resolution=0.01 --set length=40 (about 9 million points)")
    return cells


def prepare_output(params: SynthesizeParams, cfg: SynthParams) -> list[int]:
    """Check the plan (:func:`check_plan`), create the output folder; refuse to overwrite
    samples unless asked. Returns the indices."""
    out = Path(params.out)
    indices = list(range(params.start_index, params.start_index + params.n))
    check_plan(params, cfg, indices)
    out.mkdir(parents=True, exist_ok=True)
    if not params.overwrite:
        clash = [i for i in indices if (out / f"{sample_name(cfg.name, i)}.laz").exists()]
        if clash:
            raise OutputExistsError(
                f"{out}: {len(clash)} sample(s) already exist (first: "
                f"{sample_name(cfg.name, clash[0])}.laz); pass --overwrite or choose another --out")
    return indices


def write_manifest(out: Path, cfg: SynthParams, params: SynthesizeParams, records: list[dict],
                   wall_s: float) -> dict:
    """``manifest.json``: every sample with its content hash, and the data set's hash."""
    records = sorted(records, key=lambda r: r["index"])
    for r in records:
        r["sha256"] = file_hash(Path(r["laz"]))
        r["laz"] = Path(r["laz"]).name
        r["json"] = Path(r["json"]).name
    digest = file_hash_of_strings([r["sha256"] for r in records])
    summary = {
        "preset": params.preset, "config": cfg.model_dump(mode="json"), "seed": params.seed,
        "n": len(records), "samples": records, "dataset_hash": digest,
        "total_points": int(sum(r["n_points"] for r in records)),
        "wall_s": wall_s, "code_version": code_version(),
    }
    path = Path(out) / "manifest.json"
    existing = {}
    if path.exists():
        try:
            existing = {r["index"]: r for r in json.loads(path.read_text()).get("samples", [])}
        except (ValueError, KeyError):
            existing = {}
    if existing:
        existing.update({r["index"]: r for r in records})
        merged = sorted(existing.values(), key=lambda r: r["index"])
        summary["samples"] = merged
        summary["n"] = len(merged)
        summary["dataset_hash"] = file_hash_of_strings([r["sha256"] for r in merged])
        summary["total_points"] = int(sum(r["n_points"] for r in merged))
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(summary, indent=1))
    return summary


def file_hash_of_strings(items: list[str]) -> str:
    import hashlib

    h = hashlib.sha256()
    for it in items:
        h.update(it.encode())
        h.update(b"\n")
    return f"sha256:{h.hexdigest()}"


def _one(args):
    cfg_json, seed, index, out = args
    return generate_sample(SynthParams.model_validate(cfg_json), seed, index, Path(out))


def synthesize_local(params: SynthesizeParams, progress=None) -> dict:
    """Generate ``params.n`` samples with ``params.workers`` local processes (1: serial)."""
    t0 = time.perf_counter()
    cfg = resolve_config(params)
    indices = prepare_output(params, cfg)
    jobs = [(cfg.model_dump(mode="json"), params.seed, i, str(params.out)) for i in indices]
    workers = params.workers or 1
    records = []
    if workers == 1:
        for job in jobs:
            records.append(_one(job))
            if progress:
                progress(records[-1])
    else:
        from tunnelclean.processes import spawn_pool, stopped_on_error

        with stopped_on_error(spawn_pool(workers)) as ex:
            for rec in ex.map(_one, jobs):
                records.append(rec)
                if progress:
                    progress(rec)
    return write_manifest(Path(params.out), cfg, params, records, time.perf_counter() - t0)
