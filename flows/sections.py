"""Flow: cross-sections and circle / ellipse fits of one cloud (raw, labelled or clean)."""
from __future__ import annotations

from prefect import flow

from schemas.sections import SectionsParams
from tasks.sections import sections_task

__all__ = ["sections_flow"]


@flow(name="sections")
def sections_flow(params: SectionsParams) -> dict:
    return sections_task(params)
