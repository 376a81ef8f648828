"""Task: generate and write one synthetic sample."""
from __future__ import annotations

from pathlib import Path

from prefect import task
from prefect.cache_policies import NO_CACHE

from tunnelclean.synth.writer import generate_sample
from tunnelclean_schemas.synth import SynthParams

__all__ = ["generate_sample_task"]


@task(name="generate-sample", cache_policy=NO_CACHE, task_run_name="sample-{index}")
def generate_sample_task(config: dict, seed: int, index: int, out_dir: str) -> dict:
    """Sample ``index`` of the run seeded ``seed``; returns paths and counts, never arrays."""
    return generate_sample(SynthParams.model_validate(config), seed, index, Path(out_dir))
