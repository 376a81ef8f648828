"""Parameters of the evaluate flow (a Table 4 for any labelled cloud)."""
from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator

from tunnelclean_schemas.classes import SchemeName
from tunnelclean_schemas.common import OutputDir, Strict

__all__ = ["EvaluateParams", "DEFAULT_METHODS", "default_methods"]

#: ``randla`` is the default model; ``randla@wuxi`` / ``randla@dpt`` the paper's reproduction.
DEFAULT_METHODS = ["randla", "point-transformer", "ensemble", "geometric", "sor:10:1", "sor:5:1",
                   "sor:5:2"]


def default_methods(scheme: str) -> list[str]:
    """The evaluation's default methods for a scoring scheme: the default model, then the paper's
    model of that scheme where one is shipped (wuxi, dpt), then the baselines."""
    paper = [f"randla@{scheme}"] if scheme in ("wuxi", "dpt") else []
    return DEFAULT_METHODS[:1] + paper + DEFAULT_METHODS[1:]


class EvaluateParams(Strict):
    clouds: list[Path]                        # labelled clouds, or folders of them
    out: OutputDir
    scheme: SchemeName = "wuxi"
    labels: str = "codes"                     # "codes" (LAS class codes) or e.g. "0:other,1-6:lining"
    methods: list[str] | None = None          # default: default_methods(scheme)
    models: dict[str, str] = Field(default_factory=dict)   # method -> model (default per scheme)
    max_files: int | None = Field(None, ge=1)  # per folder
    figures: bool = True
    isolate: bool = True                      # one process per run (honest peak memory)
    overwrite: bool = True

    @model_validator(mode="after")
    def _default_methods(self):
        if self.methods is None:
            self.methods = default_methods(self.scheme)
        return self

