"""Flow: cross-sections and circle / ellipse / arcs fits of one cloud (raw, labelled or clean),
with the per-degree deviation from the design or the median section."""
from __future__ import annotations

from prefect import flow

from tunnelclean_schemas.sections import SectionsParams
from tunnelclean_tasks.sections import sections_task

__all__ = ["sections_flow"]


@flow(name="sections")
def sections_flow(params: SectionsParams) -> dict:
    return sections_task(params)
