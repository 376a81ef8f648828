"""The guard of a denoise run as a Prefect task: reads the run's voxel and probability files."""
from __future__ import annotations

from prefect import task

from tunnelclean.denoise.methods import MethodSpec, get_method
from tunnelclean.denoise.qa import qa_from_files

__all__ = ["qa_task"]


@task(name="qa")
def qa_task(spec: MethodSpec, plan: list[dict], tiles: list[dict], voxels: list[dict],
            probs: list[dict]) -> dict:
    """The label-free surface check (:mod:`tunnelclean.denoise.qa`); small inputs, no caching:
    it runs in seconds from files the cached stages already hold."""
    return qa_from_files(get_method(spec), plan, tiles, voxels, probs)
