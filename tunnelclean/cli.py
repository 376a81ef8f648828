"""The ``tunnelclean`` command line. Each command builds the same pydantic parameter model the
Prefect flow takes, then runs the core directly (``--engine local``, no server needed) or the flow
(``--engine prefect``)."""
from __future__ import annotations

import functools
import json
import logging
import sys
from pathlib import Path
from typing import Optional

import typer

from tunnelclean.errors import TunnelcleanError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Clean tunnel point clouds and measure lining deformation.")

log = logging.getLogger("tunnelclean")


def _setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")


def friendly(fn):
    """Print package errors and invalid parameters as one line, exit code 2; no traceback."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from pydantic import ValidationError

        try:
            return fn(*args, **kwargs)
        except TunnelcleanError as exc:
            typer.secho(f"error: {exc}", err=True, fg="red")
            raise typer.Exit(2) from None
        except ValidationError as exc:
            lines = [f"  {'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()]
            typer.secho("error: invalid parameters\n" + "\n".join(lines), err=True, fg="red")
            raise typer.Exit(2) from None

    return wrapper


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
def synthesize(
    preset: str = typer.Option("dpt", help="generator preset (data/configs/NAME.yaml) or a YAML path"),
    n: int = typer.Option(20, "--n", help="number of samples"),
    out: Path = typer.Option(Path("data/synthetic"), help="output folder"),
    seed: int = typer.Option(0, help="run seed; sample i uses (seed, i)"),
    workers: Optional[int] = typer.Option(None, help="parallel workers (default: CPU cores)"),
    start_index: int = typer.Option(0, help="index of the first sample"),
    set_: Optional[list[str]] = typer.Option(None, "--set", help="override, e.g. --set length=5"),
    engine: str = typer.Option("local", help="local (process pool) or prefect (flow on Dask)"),
    dask_address: Optional[str] = typer.Option(None, help="existing Dask scheduler (prefect engine)"),
    overwrite: bool = typer.Option(False, help="replace existing samples"),
    verbose: bool = typer.Option(False, "-v", "--verbose"),
):
    """Generate labelled synthetic tunnels (LAZ + JSON sidecar each, and a manifest)."""
    from flows.runners import local_workers
    from schemas.synth import SynthesizeParams

    _setup_logging(verbose)
    params = SynthesizeParams(preset=preset, n=n, out=out, seed=seed,
                              workers=local_workers(workers) if engine == "local" else workers,
                              start_index=start_index, overrides=_parse_sets(set_),
                              dask_address=dask_address, overwrite=overwrite)
    if engine == "prefect":
        from flows.synthesize import run_synthesize

        summary = run_synthesize(params)
    else:
        from tunnelclean.synth.batch import synthesize_local

        done = []
        summary = synthesize_local(
            params, progress=lambda r: (done.append(r), typer.echo(
                f"  [{len(done)}/{n}] {Path(r['laz']).name}: {r['n_points']:,} points", err=True)))
    typer.echo(json.dumps({k: summary[k] for k in ("n", "total_points", "dataset_hash", "wall_s")},
                          indent=1))


@app.command()
@friendly
def train(
    data: list[Path] = typer.Option(..., help="synthetic training folder(s)"),
    val: list[Path] = typer.Option(..., help="separate synthetic validation folder(s)"),
    out: Path = typer.Option(..., help="model folder, e.g. data/models/NAME"),
    preset: str = typer.Option("cpu", help="cpu (fast, shipped default) or paper (the method's)"),
    aggregator: str = typer.Option("lfa", help="lfa (RandLA-Net) or point_transformer"),
    features: str = typer.Option("xyz", help="comma list: xyz[,normals,rgb,intensity,height]"),
    epochs: int = typer.Option(40),
    steps: int = typer.Option(100, help="training steps per epoch"),
    batch_size: int = typer.Option(4),
    lr: float = typer.Option(0.01),
    lr_decay: float = typer.Option(0.95, help="exponential decay per epoch"),
    patience: int = typer.Option(8, help="early stopping: epochs without val mIoU gain"),
    voxel: Optional[float] = typer.Option(None, help="voxel size (m); default per scheme"),
    max_val_tiles: Optional[int] = typer.Option(None),
    max_minutes: Optional[float] = typer.Option(None, help="stop at an epoch end after this"),
    seed: int = typer.Option(0),
    device: str = typer.Option("auto", help="auto, cpu or cuda"),
    threads: Optional[int] = typer.Option(None, help="torch threads"),
    num_points: Optional[int] = typer.Option(None, help="points per patch"),
    no_resume: bool = typer.Option(False, help="start over even if a checkpoint exists"),
    engine: str = typer.Option("local", help="local or prefect (the train flow)"),
    verbose: bool = typer.Option(True, "-v/-q", "--verbose/--quiet"),
):
    """Train a segmentation model on synthetic data (resumes from its last checkpoint)."""
    from schemas.train import TrainParams

    _setup_logging(verbose)
    model = {"aggregator": aggregator, "features": [f.strip() for f in features.split(",")]}
    if num_points:
        model["num_points"] = num_points
    params = TrainParams(data=data, val=val, out=out, preset=preset, model=model, epochs=epochs,
                         steps_per_epoch=steps, batch_size=batch_size, lr=lr, lr_decay=lr_decay,
                         patience=patience, voxel=voxel, max_val_tiles=max_val_tiles,
                         max_minutes=max_minutes, seed=seed, device=device, threads=threads,
                         resume=not no_resume)
    if engine == "prefect":
        from flows.train import train_flow

        summary = train_flow(params)
    else:
        from tunnelclean.model.train import train as run

        rec = run(params, progress=lambda r: typer.echo(
            f"epoch {r['epoch']:3d}  loss {r['train_loss']:.4f}  train mIoU {r['train_miou']:.4f}  "
            f"val mIoU {r['val_miou']:.4f}  val OA {r['val_oa']:.4f}  ({r['epoch_s']:.0f} s)", err=True))
        summary = {k: rec[k] for k in ("val_miou", "best_epoch", "stopped", "wall_s")}
    typer.echo(json.dumps(summary, indent=1, default=str))


@app.command()
@friendly
def demo(
    out: Path = typer.Option(Path("out/demo"), help="output folder"),
    seed: int = typer.Option(7, help="seed of the embedded synthetic tunnel"),
    overwrite: bool = typer.Option(True, help="replace an earlier demo"),
):
    """The main job on its embedded default: a synthetic curved tunnel, generated and written."""
    from schemas.synth import SynthesizeParams
    from tunnelclean.synth.batch import synthesize_local

    params = SynthesizeParams(preset="demo", n=1, out=out, seed=seed, workers=1, overwrite=overwrite)
    summary = synthesize_local(params)
    s = summary["samples"][0]
    typer.echo(f"synthetic tunnel: {out / s['laz']} ({s['n_points']:,} points); truth in {out / s['json']}")


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
