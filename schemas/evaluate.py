"""Parameters of the evaluate flow (a Table 4 for any labelled cloud)."""
from __future__ import annotations

from pathlib import Path

from pydantic import Field, field_validator, model_validator

from tunnelclean.errors import ConfigError
from tunnelclean_schemas.classes import SchemeName
from tunnelclean_schemas.common import OutputDir, Strict
from tunnelclean_schemas.methods import parse_token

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
    clouds: list[Path] = Field(description="labelled clouds or folders of them")
    out: OutputDir = Field(description="output folder (evaluation.parquet, table4.md, figures)")
    scheme: SchemeName = Field("wuxi", description="class scheme to score in: wuxi, dpt or full")
    labels: str = Field("codes", description="'codes' (LAS class codes) or a mapping such as "
                        "'0:other,1-6:lining' (moshnet)")
    methods: list[str] | None = Field(
        None, description="comma list (default: the default model, the paper's model of the "
        "scheme, point-transformer, ensemble, geometric, sor:10:1, sor:5:1, sor:5:2); "
        "randla@MODEL, sor:K:sigma, radius:n:r, geometric:threshold")
    models: dict[str, str] = Field(default_factory=dict)   # method -> model (default per scheme)
    max_files: int | None = Field(None, ge=1, description="at most this many files per folder")
    figures: bool = Field(True, description="confusion and accuracy figures")
    isolate: bool = Field(True, description="one process per run (honest peak memory)")
    overwrite: bool = True

    @model_validator(mode="after")
    def _default_methods(self):
        if self.methods is None:
            self.methods = default_methods(self.scheme)
        return self

    @field_validator("methods")
    @classmethod
    def _registered(cls, methods):
        """Every token names a registered method with at most the options it takes, checked
        before any method runs."""
        for token in methods or ():
            try:
                parse_token(token)
            except ConfigError as exc:
                raise ValueError(str(exc)) from None
        return methods

