"""Task: score methods on labelled clouds."""
from __future__ import annotations

from prefect import task
from prefect.cache_policies import NO_CACHE

from tunnelclean.evaluation import evaluate
from tunnelclean_schemas.evaluate import EvaluateParams

__all__ = ["evaluate_task"]


@task(name="evaluate", cache_policy=NO_CACHE)
def evaluate_task(params: EvaluateParams) -> dict:
    res = evaluate(params)
    return {"out": res["out"], "methods": [r["method"] for r in res["rows"]],
            "miou": [r["miou"] for r in res["rows"]]}
