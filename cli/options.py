"""Command-line options generated from the parameter models, so each parameter is declared once:
its name, type, default and help text come from the pydantic field (``description`` is the
help); the command receives the validated model."""
from __future__ import annotations

import functools
import inspect
import types
import typing
from collections.abc import Callable, Iterable
from typing import Annotated, Any, Literal, Optional, Union

import typer
from pydantic import BaseModel
from typer.models import ArgumentInfo

__all__ = ["from_model", "default_of", "help_of"]


def default_of(model: type[BaseModel], field: str) -> Any:
    """The default of ``model.field`` (a default factory is called)."""
    return model.model_fields[field].get_default(call_default_factory=True)


def help_of(model: type[BaseModel], field: str) -> str | None:
    """The help text of ``model.field``: its description."""
    return model.model_fields[field].description


def cli_type(annotation) -> Any:
    """The type the command line parses for a field: constraints (``Annotated``) and choices
    (``Literal``) are left to the model, so a bad value gets the model's one-line message."""
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return cli_type(typing.get_args(annotation)[0])
    if origin is Literal:
        return type(typing.get_args(annotation)[0])
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        inner = {cli_type(a) for a in args}
        if len(inner) != 1:
            raise TypeError(f"no single command-line type for {annotation!r}")
        (t,) = inner
        return Optional[t] if len(args) < len(typing.get_args(annotation)) else t
    if origin is list:
        return list[cli_type(typing.get_args(annotation)[0])]
    return annotation


def from_model(model: type[BaseModel], *, exclude: Iterable[str] = (),
               arguments: Iterable[str] = (), options: dict[str, dict] | None = None,
               convert: dict[str, Callable[[str], Any]] | None = None,
               panels: dict[str, Iterable[str]] | None = None) -> Callable:
    """Give a command one option per field of ``model`` and call it with ``params``, the model
    built from them (validation errors reach the command's error handler).

    ``exclude``: fields the command line does not offer (they keep the model's default);
    ``arguments``: fields taken as positional arguments; ``options``: per-field extras for
    ``typer.Option`` (``decls`` for other option names, ``help`` to override the field's);
    ``convert``: fields given as one text (e.g. a comma list) -> the function that parses it
    (its default shown as that text); ``panels``: help-panel title -> fields, to group the options in ``--help``. The command's
    own parameters (other than ``params``) stay as it declares them, after the model's."""
    exclude, arguments = set(exclude), list(arguments)
    options, convert = options or {}, convert or {}
    panel_of = {f: title for title, fields in (panels or {}).items() for f in fields}
    fields = [n for n in model.model_fields if n not in exclude]
    unknown = (set(arguments) | set(options) | set(convert) | set(panel_of)) - set(fields)
    if unknown:
        raise ValueError(f"{model.__name__} has no field(s) {sorted(unknown)} to offer")

    def decorate(fn: Callable) -> Callable:
        sig = inspect.signature(fn)
        if "params" not in sig.parameters:
            raise TypeError(f"{fn.__name__} takes no 'params' for its {model.__name__}")
        own = [p for n, p in sig.parameters.items() if n != "params"]
        clash = {p.name for p in own} & set(fields)
        if clash:
            raise TypeError(f"{fn.__name__} declares {sorted(clash)}, fields of {model.__name__}")
        generated, hints = [], {}
        for name in fields:
            info = model.model_fields[name]
            extra = dict(options.get(name, {}))
            decls = extra.pop("decls", ())
            default = ... if info.is_required() else info.get_default(call_default_factory=True)
            help_ = extra.pop("help", info.description)
            if name in panel_of:
                extra["rich_help_panel"] = panel_of[name]
            hints[name] = cli_type(info.annotation)
            if name in convert:
                hints[name] = str if default is not None else Optional[str]
                if isinstance(default, (list, tuple)):
                    default = ",".join(map(str, default))
            if name in arguments:
                param = typer.Argument(default, help=help_, **extra)
            else:
                param = typer.Option(default, *decls, help=help_, **extra)
            generated.append(inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY,
                                               default=param, annotation=hints[name]))
        args = [p for p in generated if p.name in arguments]
        opts = [p for p in generated if p.name not in arguments]
        own_pos = [p for p in own if isinstance(p.default, ArgumentInfo)]
        own_opt = [p for p in own if p not in own_pos]
        params_ = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY)
                   for p in (*own_pos, *args, *opts, *own_opt)]

        @functools.wraps(fn)
        def command(**kw):
            data = {n: kw.pop(n) for n in fields}
            for n, parse in convert.items():
                if data[n] is not None:
                    data[n] = parse(data[n])
            return fn(params=model(**data), **kw)

        command.__signature__ = sig.replace(parameters=params_)
        # Typer resolves the command's own (string) annotations in its module's namespace
        command.__annotations__ = {**{k: v for k, v in fn.__annotations__.items()
                                      if k != "params"}, **hints}
        return command

    return decorate
