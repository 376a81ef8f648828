"""The ``tunnelclean`` command line. Each command builds the same pydantic parameter model the
Prefect flow takes, then runs the core directly (``--engine local``, no server needed) or the flow
(``--engine prefect``). The commands generate their options from the model's fields
(:func:`tunnelclean_cli.options.from_model`): a default or a help text is declared once, there."""
from __future__ import annotations

import functools
import json
import logging
import sys
import typing
from pathlib import Path
from typing import Optional

import typer

from tunnelclean.errors import TunnelcleanError
from tunnelclean_cli.options import default_of, from_model, help_of
from tunnelclean_schemas.denoise import DemoParams, DenoiseParams
from tunnelclean_schemas.evaluate import EvaluateParams
from tunnelclean_schemas.inspect import InspectParams, RerunParams
from tunnelclean_schemas.methods import SHARED_OPTIONS
from tunnelclean_schemas.model import ModelConfig
from tunnelclean_schemas.sections import CompareParams, SectionsParams
from tunnelclean_schemas.synth import SynthesizeParams
from tunnelclean_schemas.train import EnsembleTrainParams, TrainParams

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Clean tunnel point clouds and measure lining deformation.")


def strict_json(obj) -> str:
    """A command's result on stdout as JSON every reader parses (NaN written as null)."""
    from tunnelclean.io.common import strict_json as dumps

    return dumps(obj)


def _usage_error_line(exc) -> None:
    """A mistyped command line (a missing option, a value of the wrong type, an unknown
    option) as one ``error:`` line, as every other bad input, instead of Typer's usage box."""
    if type(exc).__name__ == "NoArgsIsHelpError":     # the help was shown: nothing to add
        return
    ctx = getattr(exc, "ctx", None)
    where = ctx.command_path if ctx is not None else "tunnelclean"
    text = " ".join(exc.format_message().split())
    typer.echo(f"error: {text} (see {where} --help)", err=True)


def _one_line_usage_errors() -> None:
    # Typer prints a click usage error through rich_utils.rich_format_error (looked up at the
    # time of the error); without that hook, click's own few plain lines stay
    try:
        from typer import rich_utils
    except ImportError:
        return
    if hasattr(rich_utils, "rich_format_error"):
        rich_utils.rich_format_error = _usage_error_line


_one_line_usage_errors()

log = logging.getLogger("tunnelclean")


def _setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("tunnelclean").setLevel(logging.INFO if verbose else logging.WARNING)


#: ``--log-level``: the orchestrator's console lines from this level up (default WARNING: no
#: INFO lines from Prefect's engine, the Dask scheduler and workers; ``--verbose`` means INFO).
LOG_LEVEL = typer.Option(None, "--log-level", help="console lines of Prefect / Dask from this "
                         "level: DEBUG, INFO, WARNING (default), ERROR")


def _orchestrator(verbose: bool, log_level: str | None):
    """The block a flow runs in: Prefect's and Dask's INFO lines hidden unless asked for. Enter
    it before the flows are imported, so the settings reach Prefect and every Dask worker."""
    from tunnelclean_cli.console import console_level, orchestrator_logging

    level = console_level(verbose, log_level)
    if log_level:
        logging.getLogger("tunnelclean").setLevel(level)
    return orchestrator_logging(level)


def friendly(fn):
    """Print package errors and invalid parameters as one line, exit code 2; no traceback."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from pydantic import ValidationError

        try:
            if "engine" in kwargs:          # every command's --engine: refused unless it exists
                from tunnelclean_schemas.denoise import check_engine

                check_engine(kwargs["engine"])
            return fn(*args, **kwargs)
        except TunnelcleanError as exc:
            typer.secho(f"error: {_one_line(exc)}", err=True, fg="red")
            raise typer.Exit(2) from None
        except ValidationError as exc:
            typer.secho(f"error: invalid parameters: {_validation_text(exc)}", err=True, fg="red")
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            typer.secho("interrupted (Ctrl-C); run the same command again to go on: the stages "
                        "that finished come from the cache where the command has one", err=True,
                        fg="red")
            raise typer.Exit(130) from None
        except Exception as exc:        # a disk that fills in a writer outside atomic_path
            from tunnelclean.io.common import is_disk_full

            if not is_disk_full(exc):
                raise
            where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
            typer.secho(f"error: no space left on the disk while writing{where}; free some space "
                        "or choose an output folder on another disk", err=True, fg="red")
            raise typer.Exit(2) from None

    return wrapper


def _validation_text(exc) -> str:
    """A pydantic error as ``field: reason; field: reason`` on one line."""
    parts = []
    for e in exc.errors():
        loc = ".".join(str(p) for p in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


def _one_line(exc: TunnelcleanError) -> str:
    """A package error on one line; an invalid parameter set it wraps is summarised, not dumped."""
    from pydantic import ValidationError

    text = str(exc)
    cause = exc.__cause__
    if isinstance(cause, ValidationError):
        head = text.split(str(cause).splitlines()[0])[0].rstrip(": ")
        text = f"{head}: {_validation_text(cause)}" if head else _validation_text(cause)
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


def _parse_sets(sets: list[str] | None) -> dict | None:
    """``--set key=value`` pairs (values parsed as YAML: numbers, lists, booleans)."""
    if not sets:
        return None
    import yaml

    out = {}
    for item in sets:
        if "=" not in item:
            raise TunnelcleanError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


@app.command()
@friendly
@from_model(SynthesizeParams, exclude=["config", "overrides"])
def synthesize(
    params,
    set_: Optional[list[str]] = typer.Option(None, "--set", help="override, e.g. --set length=5"),
    engine: str = typer.Option("local", help="local (process pool) or prefect (flow on Dask)"),
    verbose: bool = typer.Option(False, "-v/-q", "--verbose/--quiet"),
    log_level: Optional[str] = LOG_LEVEL,
):
    """Generate labelled synthetic tunnels (LAZ + JSON sidecar each, and a manifest)."""
    from tunnelclean_flows.runners import local_workers

    from tunnelclean.io import check_output_dir

    _setup_logging(verbose)
    check_output_dir(params.out)
    params = params.model_copy(update={
        "workers": local_workers(params.workers) if engine == "local" else params.workers,
        "overrides": _parse_sets(set_)})
    if engine == "prefect":
        with _quiet_flow(verbose, log_level):
            from tunnelclean_flows.server import api_server
            from tunnelclean_flows.synthesize import run_synthesize

            with api_server():
                summary = run_synthesize(params)
    else:
        from tunnelclean_cli.console import progress
        from tunnelclean.synth.batch import synthesize_local

        with progress("samples", "samples", total=params.n, fallback=lambda i, total, text: typer.echo(
                f"  [{i}/{total}] {text}", err=True)) as step:
            summary = synthesize_local(params, progress=lambda r: step(
                params.n, f"{Path(r['laz']).name}: {r['n_points']:,} points"))
    typer.echo(strict_json({k: summary[k] for k in ("n", "total_points", "dataset_hash", "wall_s")}))


_FIELD_DEFAULT = object()


def _model_option(field: str, default=_FIELD_DEFAULT):
    """An option of train for a network-shape field: ModelConfig's default and help (``default``
    replaces the default, e.g. None where the preset decides)."""
    return typer.Option(default_of(ModelConfig, field) if default is _FIELD_DEFAULT else default,
                        help=help_of(ModelConfig, field), rich_help_panel="Network (randla)")


@app.command()
@friendly
@from_model(TrainParams, exclude=["model", "loader_workers", "name"],
            options={"steps_per_epoch": {"decls": ("--steps",)},
                     "resume": {"decls": ("--resume/--no-resume",)}},
            panels={"Schedule": ("epochs", "steps_per_epoch", "batch_size", "lr", "lr_decay",
                                 "patience", "max_val_tiles", "max_minutes")})
def train(
    params: TrainParams,
    aggregator: str = _model_option("aggregator"),
    features: str = _model_option("features", ",".join(default_of(ModelConfig, "features"))),
    frame: str = _model_option("frame"),
    num_points: Optional[int] = _model_option("num_points", None),
    network_option: Optional[list[str]] = typer.Option(
        None, "--network-option", metavar="FIELD=VALUE", rich_help_panel="Network (either)",
        help="any field of the network's configuration (ModelConfig for randla, "
             "UnrolledConfig for unrolled), e.g. n_theta=256 or widths=16,32,64,128,128; "
             "repeat for several"),
    engine: str = typer.Option("local", help="local or prefect (the train flow)"),
    verbose: bool = typer.Option(True, "-v/-q", "--verbose/--quiet"),
):
    """Train a segmentation model on synthetic data (resumes from its last checkpoint)."""
    _setup_logging(verbose)
    model: dict = {}
    if params.network == "randla":      # the Network panel shapes RandLA-Net
        model = {"aggregator": aggregator, "features": [f.strip() for f in features.split(",")],
                 "frame": frame}
        if num_points:
            model["num_points"] = num_points
    model.update(_network_options(network_option or [], params.network, params.preset))
    params.model = model
    if engine == "prefect":
        with _quiet_flow(False, None):      # the epochs' lines are tunnelclean's own
            from tunnelclean_flows.server import api_server
            from tunnelclean_flows.train import train_flow

            with api_server():
                summary = train_flow(params)
    else:
        from tunnelclean.model.train import train as run

        rec = run(params, progress=lambda r: typer.echo(
            f"epoch {r['epoch']:3d}  loss {r['train_loss']:.4f}  train mIoU {r['train_miou']:.4f}  "
            f"val mIoU {r['val_miou']:.4f}  val OA {r['val_oa']:.4f}  ({r['epoch_s']:.0f} s)", err=True))
        summary = {k: rec[k] for k in ("val_miou", "best_epoch", "stopped", "wall_s")}
    typer.echo(strict_json(summary))


#: Help panels of ``denoise --help`` (the rest: input, output and the run's own options).
DENOISE_PANELS = {
    "Method": ("method", "model", "voxel", "sensor", "device", "stride", "slabs"),
    "Tiles and streaming": ("tile_length", "margin", "curved", "up", "stream", "chunk_size", "workers",
                            "dask_address"),
    "Baselines": SHARED_OPTIONS,
}


@app.command()
@friendly
@from_model(DenoiseParams, arguments=["input"], exclude=["memory_points", "seed"],
            convert={"outputs": lambda text: _comma_list(text, "--outputs")},
            panels=DENOISE_PANELS)
def denoise(
    params: DenoiseParams,
    engine: str = typer.Option("local", help="local (no server) or prefect (the denoise flow)"),
    strict: bool = typer.Option(False, help="exit with status 3 when the guard finds the run "
                                "suspect (outputs are still written)"),
    copc: bool = typer.Option(False, "--copc", help="also write <stem>.labelled.copc.laz (COPC, "
                              "for QGIS and web viewers; needs copclib: "
                              "pip install 'tunnelclean\\[copc]')"),
    verbose: bool = typer.Option(False, "-v", "--verbose", help="INFO log lines (with --engine "
                                 "prefect also Prefect's and Dask's)"),
    log_level: Optional[str] = LOG_LEVEL,
):
    """Segment a tunnel cloud and write labelled, clean and noise clouds plus summary.json."""
    _setup_logging(verbose)
    out = params.out
    if copc and "labelled" not in params.outputs:
        raise TunnelcleanError("--copc is written from the labelled cloud: add labelled to "
                               f"--outputs (given: {','.join(params.outputs)})")
    if copc:                    # copclib and a LAS-giving input, before any output is written
        from tunnelclean.io.copc import check_copc

        check_copc(params.input)
    from tunnelclean_cli.console import stage_progress

    if engine == "prefect":
        _check_cloud(params.input)       # bad input: one line, before any server starts
        with _quiet_flow(verbose, log_level):
            from tunnelclean_flows.denoise import run_denoise
            from tunnelclean_flows.server import api_server

            with api_server(), stage_progress() as on_event:
                summary = run_denoise(params, progress=on_event)
    else:
        from tunnelclean.denoise import denoise as run

        with stage_progress() as on_event:
            summary = run(params, progress=on_event)
    if copc:
        from tunnelclean.denoise.outputs import add_copc

        add_copc(out, summary)
    _print_denoise(summary, out)
    if engine == "prefect":
        _cache_line(out)                 # where the flow's stage cache is, and how to prune it
    _qa_exit(summary, strict)


#: Exit status of a run whose guard says "suspect" under --strict (2 is a bad input).
SUSPECT_EXIT = 3


def _qa_exit(summary: dict, strict: bool) -> None:
    """Warn when the guard finds the run suspect; with --strict, exit non-zero."""
    qa = summary.get("qa") or {}
    if qa.get("status") != "suspect":
        return
    where = qa.get("suspect_stations") or []
    at = (f" at chainage {', '.join(f'{c:g}' for c in where[:12])}{' ...' if len(where) > 12 else ''} m"
          if where else "")
    typer.echo(f"warning: the result is suspect{at}: " + "; ".join(qa.get("reasons", [])) +
               ". The method may not suit this tunnel: check the noise output.", err=True)
    if strict:
        raise typer.Exit(SUSPECT_EXIT)


def _print_denoise(summary: dict, out: Path) -> None:
    typer.echo(f"{summary['points']:,} points -> {out}/")
    for k, name in summary["outputs"].items():
        typer.echo(f"  {k:9s} {out / name}")
    typer.echo("  counts:  " + ", ".join(f"{k} {v:,}" for k, v in summary["counts_by_class"].items()))
    if summary.get("total_s"):
        typer.echo(f"  time:    {summary['total_s']:.1f} s, peak memory {summary['peak_rss_mb']:.0f} MB")
    for w in summary.get("warnings", []):
        typer.echo(f"  note:    {w}")
    qa = summary.get("qa")
    if qa:
        typer.echo(f"  guard:   {qa['status']} (surface removed {100 * qa['surface_removed']:.1f} %, "
                   f"{qa['stations_flagged']} of {qa['stations_judged']} stations flagged)")


def _numbers(text: str | None, option: str, kind=float, example: str = "10,12.5,20") -> list | None:
    """A comma list of numbers given to ``option``, or a one-line error saying what is wrong."""
    if not text:
        return None
    try:
        return [kind(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise TunnelcleanError(f"{option} {text!r}: expected a comma list of "
                               f"{'whole ' if kind is int else ''}numbers, e.g. {example}") from None


def _floats(text: str | None, option: str = "--chainages") -> list[float] | None:
    return _numbers(text, option)


def _json_or_text(text: str):
    """``"256"`` -> 256, ``"false"`` -> False, ``"lfa"`` -> "lfa"."""
    try:
        return json.loads(text)
    except ValueError:
        return text


def _network_options(items: list[str], network: str, preset: str = "cpu") -> dict:
    """``["n_theta=256", "widths=16,32,64"]`` -> {"n_theta": 256, "widths": [16, 32, 64]},
    checked against the network's configuration (unknown fields and bad values refused; for
    RandLA-Net on top of ``preset``, the configuration training will build)."""
    from tunnelclean_schemas.model import MODEL_PRESETS, ModelConfig, UnrolledConfig

    cls = UnrolledConfig if network == "unrolled" else ModelConfig
    fields = {k: f for k, f in cls.model_fields.items() if k not in ("network", "num_classes")}
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise TunnelcleanError(f"--network-option {item!r}: expected FIELD=VALUE, e.g. "
                                   "n_theta=256")
        if key not in fields:
            raise TunnelcleanError(f"--network-option {key}: not a field of the {network} "
                                   f"network's configuration (fields: {', '.join(fields)})")
        listed = typing.get_origin(fields[key].annotation) in (list, tuple)
        out[key] = ([_json_or_text(v.strip()) for v in text.split(",") if v.strip()]
                    if "," in text or listed else _json_or_text(text))
    if out:       # bad values: one line now, not after the training data are loaded
        base = MODEL_PRESETS[preset] if cls is ModelConfig else {}
        try:
            cls.model_validate({**base, **out, "num_classes": 4})
        except ValueError as exc:
            said = exc.errors()[0]["msg"] if hasattr(exc, "errors") else str(exc)
            raise TunnelcleanError(
                f"--network-option {', '.join(items)}: {said.removeprefix('Value error, ')}"
                + (f" (preset {preset}: {', '.join(f'{k} {v}' for k, v in base.items())})"
                   if base else "")) from None
    return out


def _comma_list(text: str, option: str) -> list[str]:
    """``"labelled,clean"`` -> ["labelled", "clean"]; the parameter model checks the names."""
    items = [v.strip() for v in text.split(",") if v.strip()]
    if not items:
        raise TunnelcleanError(f"{option} {text!r}: expected a comma list, e.g. labelled,clean")
    return items


def _windows(text: str | None, option: str = "--exclude-angles") -> list[tuple[float, float]] | None:
    """``"-135:-45,80:100"`` -> [(-135, -45), (80, 100)]"""
    if not text:
        return None
    out = []
    for part in text.split(","):
        try:
            lo, hi = part.split(":")
            out.append((float(lo), float(hi)))
        except ValueError:
            raise TunnelcleanError(f"{option} {text!r}: expected comma-separated angle windows "
                                   "lo:hi in degrees, e.g. -135:-45,80:100") from None
    return out


@app.command()
@friendly
@from_model(SectionsParams, arguments=["input"], exclude=["plots", "run_id"],
            options={"n_arcs": {"decls": ("--arcs",)}, "by_ring": {"decls": ("--by-ring",)},
                     "lining_only": {"decls": ("--lining-only",)},
                     "compare_lining_only": {"decls": ("--compare-lining-only",)},
                     "invert": {"decls": ("--invert",)}},
            convert={"chainages": _floats,
                     "lining_codes": lambda t: _numbers(t, "--lining-codes", int, "64,65"),
                     "exclude_angles": _windows},
            panels={"Stations": ["spacing", "chainages", "by_ring", "ring_field", "centreline",
                                 "levels_from", "curved", "up", "thickness"],
                    "Fit": ["fit", "n_arcs", "invert", "robust", "lining_only", "lining_codes",
                            "exclude_angles", "poor_rmse", "min_points"],
                    "Compare": ["compare_with", "compare_source", "compare_lining_only"],
                    "Design": ["design", "design_radius"]})
def sections(
    params,
    engine: str = typer.Option("local", help="local or prefect (the sections flow)"),
):
    """Slice cross-sections along the axis and fit circles / ellipses / arcs into a Parquet
    table, with the per-degree deviation from the design (or the median section)."""
    if engine == "prefect":
        with _quiet_flow(False, None):      # the result and any error: one JSON, one line
            from tunnelclean_flows.sections import sections_flow
            from tunnelclean_flows.server import api_server

            with api_server():
                res = sections_flow(params)
    else:
        from tunnelclean.section_tables import run_sections

        res = run_sections(params)
    typer.echo(strict_json(res))


@app.command()
@friendly
def salvage(
    src: Path = typer.Argument(..., help="a truncated LAS file (its header counts more points "
                               "than it holds)"),
    out: Path = typer.Option(..., "--out", help="the new .las / .laz file for the points it "
                             "holds"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an earlier salvage"),
):
    """Write the points a truncated LAS file holds into a new, consistent file (header counts and
    bounds of the points present) and OUT.salvage.json beside it (the source's SHA-256, the
    points claimed, held and lost), so that a run can use them knowingly. The damaged file is
    never changed; a whole file gets no copy."""
    from tunnelclean.io.las import salvage_las

    res = salvage_las(src, out, overwrite=overwrite)
    if res["lost"] <= 0:
        typer.echo(f"{src}: whole ({res['held']:,} points, as its header says); nothing salvaged, "
                   "use it as it is")
        return
    typer.echo(f"salvaged {res['held']:,} of {res['claimed']:,} points into {out} "
               f"({res['lost']:,} lost, {100 * res['lost_share']:.1f} %; record: "
               f"{out.name}.salvage.json)")


@app.command()
@friendly
@from_model(CompareParams, arguments=["old", "new"], exclude=["overwrite"])
def compare(params):
    """Per-station change in radius, centre and ovalisation (arcs: span and crown) between two
    inspection epochs, and per degree from each run's deviation.parquet."""
    from tunnelclean.section_tables import compare_epochs

    res = compare_epochs(params)
    typer.echo(strict_json(res))


@app.command()
@friendly
@from_model(EvaluateParams, arguments=["clouds"], exclude=["models", "overwrite"],
            convert={"methods": lambda t: [m.strip() for m in t.split(",") if m.strip()] or None})
def evaluate(
    params,
    engine: str = typer.Option("local", help="local or prefect (the evaluate flow)"),
    verbose: bool = typer.Option(False, "-v", "--verbose", help="Prefect / Dask INFO lines"),
    log_level: Optional[str] = LOG_LEVEL,
):
    """Run each method on labelled clouds and score it: the method's Table 4 and more."""
    if engine == "prefect":
        with _quiet_flow(verbose, log_level):
            from tunnelclean_flows.evaluate import evaluate_flow
            from tunnelclean_flows.server import api_server

            with api_server():
                evaluate_flow(params)
    else:
        from tunnelclean.evaluation import evaluate as run

        run(params, progress=lambda r: typer.echo(
            f"  {r['cloud']}: {r['method']:32s} OA {100 * r['oa']:6.2f}  mIoU {100 * r['miou']:6.2f}"
            f"  ({r['wall_s']:.1f} s)", err=True))
    typer.echo((params.out / "table4.md").read_text())


@app.command("train-ensemble")
@friendly
@from_model(EnsembleTrainParams)
def train_ensemble_cmd(params):
    """Train the stacked-ensemble baseline on the same synthetic data as the network."""
    from tunnelclean.baselines.ensemble import train_ensemble

    _setup_logging(True)
    rec = train_ensemble(params.data, params.val, params.out, scheme=params.scheme,
                         voxel=params.voxel, n_train=params.n_train, n_search=params.n_search,
                         seed=params.seed)
    typer.echo(strict_json({k: rec[k] for k in ("val_oa", "val_miou", "wall_s")}))


#: Help panels of ``inspect --help``: the denoise run's (every option of denoise is one of
#: inspect's), then the sections'.
INSPECT_PANELS = {**DENOISE_PANELS,
                  "Sections and comparison": ("section_spacing", "section_thickness", "by_ring",
                                              "fit", "n_arcs", "alignment", "design",
                                              "design_radius", "alert_threshold", "report_points")}


@app.command()
@friendly
@from_model(InspectParams, arguments=["input"], exclude=["memory_points", "seed"],
            convert={"outputs": lambda text: _comma_list(text, "--outputs")},
            options={"by_ring": {"decls": ("--by-ring",)}}, panels=INSPECT_PANELS)
def inspect(
    params: InspectParams,
    engine: str = typer.Option("prefect", help="prefect (the inspect flow: cached stages on "
                               "Dask, a local Prefect server) or local (this process: no "
                               "server, no stage cache)"),
    strict: bool = typer.Option(False, help="exit with status 3 when the guard finds the run "
                                "suspect (the run folder is still complete)"),
    json_: bool = typer.Option(False, "--json", help="print the run record as JSON instead of "
                               "the summary"),
    verbose: bool = typer.Option(False, "-v", "--verbose", help="Prefect / Dask INFO lines"),
    log_level: Optional[str] = LOG_LEVEL,
):
    """One inspection campaign end to end: denoise, sections in the tunnel's reference frame,
    comparison with the previous epoch, report. With the prefect engine (default) cached stages
    are reused on re-runs. Ends with a summary (outputs, points per class, guard, sections,
    time); --json prints the record instead."""
    import time

    from tunnelclean_cli.console import inspect_summary, stage_progress

    _setup_logging(verbose)
    t0 = time.perf_counter()
    _check_inspection(params)            # bad input: one line, before any server starts
    if engine == "prefect":
        with _quiet_flow(verbose, log_level):
            from tunnelclean_flows.inspection import run_inspect
            from tunnelclean_flows.server import api_server

            with api_server(), stage_progress() as on_event:
                res = run_inspect(params, progress=on_event)
    else:
        from tunnelclean.inspection import inspect_local

        with stage_progress() as on_event:
            res = inspect_local(params, progress=on_event)
    if json_:
        typer.echo(strict_json({k: v for k, v in res.items() if k != "qa"} |
                               {"qa": {k: v for k, v in res["qa"].items() if k != "stations"}}))
    else:
        typer.echo("\n".join(inspect_summary(res, t0)))
        if engine == "prefect":
            _cache_line(Path(params.runs))
    _qa_exit(res, strict)


def _check_cloud(path: Path) -> None:
    """A point-cloud input checked before a flow's server starts: an existing file, and where it
    is a LAS / LAZ file, a header that matches the file; and the stage cache's size limit."""
    from tunnelclean.io import check_input_file, format_of
    from tunnelclean.denoise.runners import cache_limit_bytes

    cache_limit_bytes()                 # a bad $TUNNELCLEAN_CACHE_MAX_GB (no Prefect import)
    check_input_file(path)
    if format_of(path) == "las":
        from tunnelclean.io.las import check_header, read_header

        check_header(path, read_header(path))


def _check_inspection(params: InspectParams) -> None:
    """What an inspection's inputs can be checked for before a server starts: the scan (a file
    a reader takes, or a folder holding one), the LAS header, the design and the alignment."""
    from tunnelclean.io import resolve_scan

    _check_cloud(resolve_scan(params.input))
    if params.design is not None:
        from tunnelclean_schemas.design import load_design

        load_design(params.design)
    if params.alignment is not None:
        from tunnelclean.geometry.frame import load_alignment

        load_alignment(params.alignment)


@app.command("run")
@friendly
@from_model(RerunParams, arguments=["stage"],
            options={"from_run": {"decls": ("--from",)}, "sets": {"decls": ("--set",)}})
def run_stage(
    params: RerunParams,
    verbose: bool = typer.Option(False, "-v", "--verbose", help="Prefect / Dask INFO lines "
                                 "and the tracebacks of failed tasks"),
    log_level: Optional[str] = LOG_LEVEL,
):
    """Re-run one stage on the outputs of an earlier run: the earlier run's parameters (with any
    --set changes) go through the inspect flow again; every other stage comes from the cache."""
    from tunnelclean.errors import InputFileError

    _setup_logging(verbose)
    rj = Path(params.from_run) / "run.json"
    if not rj.exists():
        raise InputFileError(rj, "no run record here", "point --from at a run folder")
    rec = json.loads(rj.read_text())
    inspect_params = dict(rec["params"])
    inspect_params.update(_parse_sets(params.sets) or {})
    inspect_params["refresh"] = sorted(set(inspect_params.get("refresh", [])) | {params.stage})
    inspect_params["epoch"] = params.epoch or rec["epoch"]
    params = InspectParams.model_validate(inspect_params)
    with _quiet_flow(verbose, log_level):
        from tunnelclean_flows.inspection import run_inspect
        from tunnelclean_flows.server import api_server

        with api_server():
            res = run_inspect(params)
    _qa_exit(res, strict=False)          # Prefect's warning lines are hidden: say it here
    _cache_line(Path(params.runs))       # stderr, before the record (stdout is the JSON alone)
    typer.echo(strict_json(res))


@app.command()
@friendly
@from_model(DemoParams)
def demo(params):
    """The main job on its embedded default: a synthetic curved metro tunnel with known truth,
    generated on the fly, cleaned with the shipped default model, scored against the truth."""
    import numpy as np

    from tunnelclean.labels import get_scheme
    from tunnelclean.denoise import denoise as run
    from tunnelclean.io import read
    from tunnelclean.metrics import confusion, scores
    from tunnelclean.synth.batch import synthesize_local

    out = params.out
    src = out / "input"
    man = synthesize_local(SynthesizeParams(preset="demo", n=1, out=src, seed=params.seed,
                                            workers=1, overwrite=True))
    laz = src / man["samples"][0]["laz"]
    typer.echo(f"generated {laz} ({man['total_points']:,} points, curved, known truth)")
    from tunnelclean_cli.console import stage_progress

    with stage_progress() as on_event:
        summary = run(DenoiseParams(input=laz, out=out / "cleaned", model=params.model,
                                    overwrite=True), progress=on_event)
    _print_denoise(summary, out / "cleaned")
    scheme = get_scheme(summary["scheme"])
    truth = scheme.codes_to_index(read(laz).attributes["classification"])
    pred = scheme.codes_to_index(read(out / "cleaned" / summary["outputs"]["labelled"])
                                 .attributes["classification"])
    sc = scores(confusion(truth, pred, scheme.num_classes), list(scheme.classes))
    iou = ", ".join(f"{k} {v:.2%}" for k, v in sc["iou"].items())
    typer.echo(f"  accuracy against the known truth ({scheme.name} scheme): OA {sc['oa']:.2%}, "
               f"mIoU {sc['miou']:.2%} (IoU {iou})")
    kept = np.isin(pred, [scheme.index(c) for c in scheme.keep])
    typer.echo(f"  kept {kept.sum():,} of {len(pred):,} points in the clean cloud")


# --- quiet flow runs, and the stage cache (tunnelclean cache info / prune) ---------------------


def _quiet_flow(verbose: bool, log_level: str | None):
    """The block a flow runs in for a command that reports its own result and errors (``run``):
    none of Prefect's or Dask's console lines, not even a failed task's ERROR line and
    traceback (the command's one-line error says it), unless -v or --log-level asks for them."""
    from tunnelclean_cli.console import orchestrator_logging

    if verbose or log_level:
        return _orchestrator(verbose, log_level)
    return orchestrator_logging("CRITICAL")


def _cache_line(runs: Path) -> None:
    """Say where the stage cache of a run is, its size and how to prune it (stderr)."""
    try:
        from tunnelclean_tasks.cached_stages import cache_note, find_cache

        typer.echo(cache_note(find_cache(runs), runs), err=True)
    except TunnelcleanError:         # no cache there (nothing was cached): nothing to say
        pass


cache_app = typer.Typer(no_args_is_help=True, help="The stage cache of the Prefect flows "
                        "(inspect, run, denoise --engine prefect): what it holds, and pruning it.")
app.add_typer(cache_app, name="cache")

CACHE_RUNS = typer.Option(Path("runs"), "--runs", help="the runs folder of `tunnelclean inspect` "
                          "(its .cache), a cache folder, or a `denoise --engine prefect` output "
                          "folder (the cache beside it)")


def _gb(n: float) -> str:
    return f"{n / 1e9:.2f} GB"


def _when(t: float | None) -> str:
    import datetime as dt

    return "-" if t is None else dt.datetime.fromtimestamp(t).strftime("%Y-%m-%d %H:%M")


def _non_negative(value: float | None, option: str) -> float | None:
    import math

    if value is not None and not (math.isfinite(value) and value >= 0):
        raise TunnelcleanError(f"{option} {value:g}: give a number of at least 0")
    return value


@cache_app.command("info")
@friendly
def cache_info(runs: Path = CACHE_RUNS,
               json_: bool = typer.Option(False, "--json", help="print the summary as JSON")):
    """The stage cache's size, its entries by stage, what run folders share with it, and when
    its entries were last used."""
    from tunnelclean_tasks.cached_stages import cache_summary, find_cache

    info = cache_summary(find_cache(runs))
    if json_:
        typer.echo(strict_json(info))
        return
    stages = ", ".join(f"{k} {v}" for k, v in info["by_stage"].items()) or "none"
    typer.echo(f"stage cache: {info['root']}")
    typer.echo(f"  size:      {_gb(info['bytes'])} in {info['entries']} entries ({stages})")
    typer.echo(f"  shared:    {_gb(info['linked_bytes'])} hard-linked from run folders (kept by "
               "prune)")
    typer.echo(f"  state:     {info['damaged']} damaged, {info['abandoned']} abandoned builds, "
               f"{info['building']} being built")
    typer.echo(f"  last used: oldest {_when(info['oldest_use'])}, newest "
               f"{_when(info['newest_use'])}")
    typer.echo(f"  prune:     tunnelclean cache prune --runs {runs} --max-gb N | --older-than DAYS")


@cache_app.command("prune")
@friendly
def cache_prune(
    runs: Path = CACHE_RUNS,
    max_gb: Optional[float] = typer.Option(None, "--max-gb", help="remove the least recently "
                                           "used entries until the cache holds at most this"),
    older_than: Optional[float] = typer.Option(None, "--older-than", help="remove the entries "
                                               "not used for this many days"),
    keep_recent: float = typer.Option(60.0, "--keep-recent", help="minutes: entries used this "
                                      "recently are kept (a run may be reading them)"),
    dry_run: bool = typer.Option(False, "--dry-run", help="list what would be removed"),
):
    """Free the stage cache: always what can never be reused (damaged entries, builds of dead
    processes); with --older-than or --max-gb, the entries least recently used. Never the files
    of a run folder (an entry they hard-link is kept). A removed entry is recomputed when a run
    needs it."""
    from tunnelclean_tasks.cached_stages import find_cache, prune_cache

    _non_negative(max_gb, "--max-gb")
    _non_negative(older_than, "--older-than")
    _non_negative(keep_recent, "--keep-recent")
    res = prune_cache(find_cache(runs), max_bytes=None if max_gb is None else max_gb * 1e9,
                      older_than_s=None if older_than is None else older_than * 86400,
                      keep_recent_s=keep_recent * 60, dry_run=dry_run)
    for path in res["removed_paths"] if dry_run else []:
        typer.echo(f"  would remove {path}")
    kept = res["kept"]
    typer.echo(f"{'would remove' if dry_run else 'removed'} {res['removed']} entries "
               f"({_gb(res['freed_bytes'])}) from {res['root']}; {res['entries_left']} entries "
               f"({_gb(res['bytes_left'])}) left: {kept['linked']} linked from run folders, "
               f"{kept['recent']} used in the last {keep_recent:g} min, {kept['building']} being "
               "built")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
