"""Tasks: cross-section fits and the comparison of two inspection epochs."""
from __future__ import annotations

from prefect import task
from prefect.cache_policies import NO_CACHE

from tunnelclean.section_tables import compare_epochs, run_sections
from tunnelclean_schemas.sections import CompareParams, SectionsParams

__all__ = ["sections_task", "compare_task"]


@task(name="sections", cache_policy=NO_CACHE)
def sections_task(params: SectionsParams) -> dict:
    return run_sections(params)


@task(name="compare-epochs", cache_policy=NO_CACHE)
def compare_task(params: CompareParams) -> dict:
    return compare_epochs(params)
