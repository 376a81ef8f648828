"""Flow: the Table 4 comparison of every method on labelled clouds."""
from __future__ import annotations

from prefect import flow

from tunnelclean_schemas.evaluate import EvaluateParams
from tunnelclean_tasks.evaluate import evaluate_task

__all__ = ["evaluate_flow"]


@flow(name="evaluate")
def evaluate_flow(params: EvaluateParams) -> dict:
    return evaluate_task(params)
