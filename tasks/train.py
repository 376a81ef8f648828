"""Task: train a segmentation model (long-running; writes weights, record, log and plot)."""
from __future__ import annotations

from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE

from tunnelclean.model.train import train
from tunnelclean_schemas.train import TrainParams

__all__ = ["train_task"]


@task(name="train-model", cache_policy=NO_CACHE)
def train_task(params: TrainParams) -> dict:
    """Train and return a small summary; per-epoch progress goes to the run log."""
    log = get_run_logger()

    def progress(row: dict) -> None:
        log.info("epoch %d: train mIoU %.4f, val mIoU %.4f, val OA %.4f (%.0f s)", row["epoch"],
                 row["train_miou"], row["val_miou"], row["val_oa"], row["epoch_s"])

    rec = train(params, progress=progress)
    return {"out": str(params.out), "val_miou": rec["val_miou"], "best_epoch": rec["best_epoch"],
            "stopped": rec["stopped"], "wall_s": rec["wall_s"], "scheme": rec["scheme"]}
