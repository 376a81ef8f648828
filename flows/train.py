"""Flow: train RandLA-Net on synthetic tiles (and, optionally, generate them first)."""
from __future__ import annotations

from prefect import flow

from tunnelclean_schemas.train import TrainParams
from tunnelclean_tasks.train import train_task

__all__ = ["train_flow"]


@flow(name="train")
def train_flow(params: TrainParams) -> dict:
    """Train a model; the summary names the output folder and the best validation mIoU."""
    return train_task(params)
