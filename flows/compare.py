"""Flow: change between two inspection epochs of the same tunnel (sections.parquet each)."""
from __future__ import annotations

from prefect import flow

from tunnelclean_schemas.sections import CompareParams
from tunnelclean_tasks.sections import compare_task

__all__ = ["compare_flow"]


@flow(name="compare")
def compare_flow(params: CompareParams) -> dict:
    return compare_task(params)
