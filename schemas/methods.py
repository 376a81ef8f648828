"""The table of segmentation methods: each method's name, kind, the denoise parameters its spec
carries and its constructor, written once. The parameter models' ``method`` choices, the
runners (:func:`tunnelclean.denoise.methods.get_method`), the voxel decision, the evaluation's
method tokens and the command line's help read it.

Data only, like the class-code table: a constructor is named by its import path
(``"package.module:attr"``) and imported by the core when a run needs that method, so this
module loads neither torch nor open3d. The table is filled here, explicitly; nothing registers
itself on import. Adding a method: its module (a class keeping
:class:`tunnelclean.denoise.methods.SegmentationMethod`, or a function of the run's
:class:`tunnelclean.denoise.methods.MethodSpec` returning one) and one entry in :data:`BUILTIN`.
:func:`register` adds one at run time (a plug-in, a test); it reaches the routes that run in
this process (local, streamed), not Prefect's worker processes.
"""
from __future__ import annotations

import re
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Literal

from pydantic import AfterValidator

from tunnelclean.errors import ConfigError

__all__ = ["MethodKind", "KINDS", "MethodEntry", "FILTER_OPTIONS", "SHARED_OPTIONS", "BUILTIN", "REGISTRY",
           "register", "unregister", "method_names", "method_entry", "check_method_name",
           "parse_token", "MethodName"]

#: What a method is: ``network`` (a trained network on the voxel grid it was trained at),
#: ``voxel-classifier`` (another trained classifier of voxels), ``point-filter`` (a filter
#: that sees every point, as its users run it: no voxel grid).
MethodKind = Literal["network", "voxel-classifier", "point-filter"]
KINDS: tuple[str, ...] = typing.get_args(MethodKind)

#: The baselines' parameters every built-in method's spec carries, as it did before this table,
#: so the built-ins' stage-cache keys stay as they were.
#: The filters' own parameters (their defaults: ``BASELINE_DEFAULTS``, from DenoiseParams).
FILTER_OPTIONS = ("sor_k", "sor_sigma", "radius_nb", "radius_r", "geometric_threshold")
SHARED_OPTIONS = FILTER_OPTIONS + ("ensemble_model", "trust_pickle")


@dataclass(frozen=True)
class MethodEntry:
    """One segmentation method."""

    name: str
    kind: MethodKind
    #: ``"package.module:attr"`` (imported on use) or the callable itself: called with the run's
    #: MethodSpec, it returns the method.
    factory: str | Callable
    #: The denoise parameters (DenoiseParams fields) its spec carries in ``MethodSpec.options``:
    #: what its constructor may read, and part of its stage-cache keys. A flag left false is not
    #: carried, so runs that do not ask keep their keys.
    options: tuple[str, ...] = ()
    #: Its name in the evaluation's tables (default: ``name``).
    label: str | None = None
    #: The options an evaluation token gives in order: ``sor:10:1`` = sor_k 10, sor_sigma 1.
    token: tuple[str, ...] = ()
    #: Its label when it shows its token options (format fields: those options).
    label_template: str | None = None
    #: The model the evaluation runs it with, unless told: the scoring scheme's (wuxi, dpt)
    #: when true, else the default model.
    scheme_model: bool = True
    #: Options the evaluation sets from the scoring scheme (format field ``scheme``); a model
    #: the evaluation is given for the method replaces them.
    scheme_options: dict[str, str] = field(default_factory=dict)
    #: What its constructor needs beyond the spec (a network: the aggregator it must have).
    settings: dict[str, str] = field(default_factory=dict)

    @property
    def every_point(self) -> bool:
        """Whether it sees every point (no voxel grid)."""
        return self.kind == "point-filter"

    @property
    def title(self) -> str:
        return self.label or self.name


#: The shipped methods, in the order ``--help`` lists them.
BUILTIN: tuple[MethodEntry, ...] = (
    MethodEntry("randla", "network", "tunnelclean.model.method:NetworkMethod", SHARED_OPTIONS,
                label="RandLA-Net", scheme_model=False, settings={"aggregator": "lfa"}),
    # a shipped name (--model wuxi) resolves to its -pt sibling
    MethodEntry("point-transformer", "network", "tunnelclean.model.method:NetworkMethod",
                SHARED_OPTIONS, label="Point Transformer variant",
                settings={"aggregator": "point_transformer", "sibling": "-pt"}),
    # a shipped name (--model tunnel) resolves to its -unrolled sibling where one is shipped
    MethodEntry("unrolled", "network", "tunnelclean.model.unrolled:UnrolledMethod",
                SHARED_OPTIONS, label="unrolled network", scheme_model=False,
                settings={"sibling": "-unrolled"}),
    MethodEntry("ensemble", "voxel-classifier", "tunnelclean.baselines:ensemble_method",
                SHARED_OPTIONS, label="stacked ensemble",
                scheme_options={"ensemble_model": "ensemble-{scheme}"}),
    MethodEntry("geometric", "point-filter", "tunnelclean.baselines:geometric_filter",
                SHARED_OPTIONS, label="geometric (robust profile)",
                token=("geometric_threshold",)),
    MethodEntry("sor", "point-filter", "tunnelclean.baselines:sor_filter", SHARED_OPTIONS,
                label="SOR", token=("sor_k", "sor_sigma"),
                label_template="SOR (K={sor_k}, sigma={sor_sigma})"),
    MethodEntry("radius", "point-filter", "tunnelclean.baselines:radius_filter", SHARED_OPTIONS,
                label="radius outlier removal", token=("radius_nb", "radius_r")),
)

#: Every registered method, by name, in registration order (the built-ins, then any
#: :func:`register` adds).
REGISTRY: dict[str, MethodEntry] = {}


def register(entry: MethodEntry, replace: bool = False) -> MethodEntry:
    """Add ``entry`` to :data:`REGISTRY` (``replace``: over one of the same name)."""
    name = entry.name
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", name):
        raise ConfigError(f"method name {name!r}: use letters, digits, '-' and '_' (':' and '@' "
                          "separate an evaluation token's options and model)")
    if entry.kind not in KINDS:
        raise ConfigError(f"method {name!r}: kind {entry.kind!r} is none of {', '.join(KINDS)}")
    if not (callable(entry.factory) or (isinstance(entry.factory, str)
                                        and entry.factory.count(":") == 1)):
        raise ConfigError(f"method {name!r}: factory {entry.factory!r} is neither a callable "
                          "nor 'package.module:attr'")
    if set(entry.token) - set(entry.options):
        raise ConfigError(f"method {name!r}: its token gives "
                          f"{sorted(set(entry.token) - set(entry.options))}, not among its options")
    if name in REGISTRY and not replace:
        raise ConfigError(f"method {name!r} is registered already; pass replace=True to "
                          "replace it")
    REGISTRY[name] = entry
    return entry


for _entry in BUILTIN:
    register(_entry)
del _entry


def unregister(name: str) -> MethodEntry:
    """Remove the method ``name`` from :data:`REGISTRY`; returns its entry."""
    method_entry(name)
    return REGISTRY.pop(name)


def method_names() -> tuple[str, ...]:
    """The registered methods' names."""
    return tuple(REGISTRY)


def _unknown(name: str) -> str:
    return f"no such method {name!r}; registered: {', '.join(REGISTRY)}"


def method_entry(name: str) -> MethodEntry:
    """The entry of method ``name``, else ConfigError listing the registered ones."""
    try:
        return REGISTRY[name]
    except (KeyError, TypeError):
        raise ConfigError(_unknown(name)) from None


def check_method_name(name: str) -> str:
    """``name`` when a method of that name is registered (a parameter model's validator)."""
    if name not in REGISTRY:
        raise ValueError(_unknown(name))
    return name


def parse_token(token: str) -> tuple[MethodEntry, list[str], str]:
    """An evaluation token (``sor:10:1``, ``randla@wuxi``): the method's entry, its option
    texts (in the order of its ``token``) and the model ('' when none is given)."""
    method, _, model = token.partition("@")
    name, *args = method.split(":")
    entry = method_entry(name)
    if len(args) > len(entry.token):
        takes = (f"at most {len(entry.token)} (write {':'.join([name, *entry.token])})"
                 if entry.token else f"none (write {name})")
        raise ConfigError(f"method token {token!r}: {len(args)} options given, {name} takes "
                          f"{takes}")
    return entry, args, model


class _Registered:
    """A method name's JSON schema (Prefect's parameter forms): the registered names."""

    @staticmethod
    def __get_pydantic_json_schema__(core_schema, handler):
        schema = handler(core_schema)
        schema["enum"] = list(REGISTRY)
        return schema


#: A parameter model's method field: the name of a registered method.
MethodName = Annotated[str, AfterValidator(check_method_name), _Registered()]
