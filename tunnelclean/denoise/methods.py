"""Segmentation methods behind one contract, so the denoise pipeline runs any of them.

A method (:class:`SegmentationMethod`) scores the voxels of one tile: ``predict(local, world,
extra)`` returns class probabilities (n, C) under its class scheme; ``local`` are tunnel-frame
coordinates (s, x, z), ``world`` the same points' coordinates in the file's frame, ``extra`` the
input features it asked for. The network (:mod:`tunnelclean.model.method`), the stacked ensemble
and the filters (:mod:`tunnelclean.baselines`) implement it; which methods exist, and what builds
each, is the table :mod:`tunnelclean_schemas.methods`. Methods are built once per process
and cached (:func:`get_method`): a Dask worker loads the model once, not once per tile; a method
that does not keep the contract is refused there, before any tile is read.
"""
from __future__ import annotations

import functools
import importlib
import inspect
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from tunnelclean.defaults import DEFAULT_MODEL
from tunnelclean.errors import ConfigError, MethodContractError
from tunnelclean.labels import ClassScheme
from tunnelclean_schemas.methods import MethodEntry, method_entry
from tunnelclean_schemas.model import FEATURES

__all__ = ["MethodSpec", "SegmentationMethod", "check_method", "constructor", "build_method",
           "get_method"]


@dataclass(frozen=True)
class MethodSpec:
    """A small, hashable description of a method (what tasks pass around, never a model)."""

    method: str = "randla"
    model: str = DEFAULT_MODEL
    device: str = "auto"
    stride: float = 0.5
    slabs: str = "vote"          # vote or centre (tunnelclean.model.predict.predict_tile)
    options: str = "{}"          # JSON of method-specific parameters

    @property
    def opts(self) -> dict:
        return json.loads(self.options)


@runtime_checkable
class SegmentationMethod(Protocol):
    """What the denoise pipeline needs of a method."""

    #: The classes ``predict`` scores (its columns, in order) and the LAS code of each.
    scheme: ClassScheme
    #: Voxel size (m) the method works at (a network: the size it was trained at); None: it
    #: sees every point.
    voxel: float | None
    #: Input features ``predict`` reads (names of :data:`tunnelclean_schemas.model.FEATURES`,
    #: ``xyz`` first); ``extra`` holds those beyond ``xyz``.
    features: tuple[str, ...]
    #: The training record of a trained method (the guard compares the run's class shares with
    #: its training data's); None for a filter.
    record: dict | None

    def describe(self) -> dict:
        """What ran, as summary.json records it (method, parameters, model and weights hash)."""
        ...

    def predict(self, local: np.ndarray, world: np.ndarray, extra: dict,
                seed: int = 0) -> np.ndarray:
        """Class probabilities (n, C) of ``n`` points, C = ``scheme.num_classes``."""
        ...


def check_method(method, name: str):
    """``method`` if it keeps the :class:`SegmentationMethod` contract, else
    :class:`MethodContractError` naming the method and every member that is missing or wrong."""
    problems = []
    if not isinstance(method, SegmentationMethod):
        missing = [m for m in ("scheme", "voxel", "features", "record", "describe", "predict")
                   if not hasattr(method, m)]
        problems.append(f"it has no {', '.join(missing)}")
    else:
        if not isinstance(method.scheme, ClassScheme):
            problems.append(f"scheme is a {type(method.scheme).__name__}, not a ClassScheme")
        v = method.voxel
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            problems.append(f"voxel is {v!r}, not a size in metres or None")
        f = method.features
        if not (isinstance(f, tuple) and f and f[0] == "xyz" and set(f) <= set(FEATURES)):
            problems.append(f"features is {f!r}, not a tuple of {', '.join(FEATURES)} "
                            "starting with 'xyz'")
        if method.record is not None and not isinstance(method.record, dict):
            problems.append(f"record is a {type(method.record).__name__}, not a dict or None")
        if not callable(method.describe):
            problems.append("describe is not a method")
        else:
            try:
                rec = method.describe()
                if not isinstance(rec, dict):
                    raise TypeError(f"it returned a {type(rec).__name__}")
                json.dumps(rec)
            except Exception as exc:    # reported with the other problems, named
                problems.append(f"describe() gives no JSON record ({type(exc).__name__}: {exc})")
        try:
            inspect.signature(method.predict).bind(None, None, {}, seed=0)
        except TypeError as exc:
            problems.append(f"predict does not take (local, world, extra, seed=...) ({exc})")
        except ValueError:      # a builtin without a signature: trust it
            pass
    if problems:
        raise MethodContractError(
            f"method {name!r} ({type(method).__name__}) does not keep the segmentation-method "
            f"contract (scheme, voxel, features, record, describe(), predict()): "
            f"{'; '.join(problems)}")
    return method


def constructor(entry: MethodEntry) -> Callable[[MethodSpec], object]:
    """The constructor of a method's entry in the table, imported now (torch, open3d and
    sklearn load only for the methods that need them)."""
    if callable(entry.factory):
        return entry.factory
    module, _, attr = entry.factory.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except ModuleNotFoundError as exc:
        if not (exc.name == module or module.startswith(f"{exc.name}.")):
            raise                         # an optional dependency of the method: say which
        problem = f"there is no module {module}"
    except AttributeError:
        problem = f"{module} has no {attr}"
    raise ConfigError(f"method {entry.name!r}: its constructor {entry.factory!r} does not "
                      f"import ({problem}); correct its entry in tunnelclean_schemas.methods")


def build_method(spec: MethodSpec):
    """The method ``spec`` names, built by its entry's constructor (unchecked, uncached: see
    :func:`get_method`); a name not in the table is ConfigError listing those that are."""
    return constructor(method_entry(spec.method))(spec)


@functools.lru_cache(maxsize=4)
def get_method(spec: MethodSpec) -> SegmentationMethod:
    """The method for ``spec``, built once per process and checked against the contract."""
    return check_method(build_method(spec), spec.method)
