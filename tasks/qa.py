"""The guard of a denoise run as a Prefect task: reads the run's voxel and probability files."""
from __future__ import annotations

from prefect import task

from tunnelclean.denoise.methods import get_method
from tunnelclean.denoise.sequence import InferenceResult, QAStage, TilesResult, VoxelResult

__all__ = ["qa_task"]


@task(name="qa")
def qa_task(stage: QAStage, tiles: TilesResult, voxels: list[VoxelResult],
            probs: list[InferenceResult]) -> dict:
    """The label-free surface check (:mod:`tunnelclean.denoise.qa`); small inputs, no caching:
    it runs in seconds from files the cached stages already hold."""
    return stage.run(get_method(stage.spec), tiles, voxels, probs)
