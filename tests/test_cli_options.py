"""Each parameter is declared once: the command line's options of denoise, train and inspect are
generated from the parameter models (name, default, help), and the baselines' defaults come
from DenoiseParams on every route."""
from __future__ import annotations

from pathlib import Path

import pytest
import typer
from pydantic import Field
from typer.main import get_command
from typer.testing import CliRunner

from tunnelclean.baselines import build_baseline
from tunnelclean.denoise.methods import MethodSpec
from tunnelclean.evaluation import label, method_params
from tunnelclean_cli import app
from tunnelclean_cli.options import from_model
from tunnelclean_schemas.common import Strict
from tunnelclean_schemas.denoise import BASELINE_DEFAULTS, DenoiseParams
from tunnelclean_schemas.inspect import InspectParams, RerunParams
from tunnelclean_schemas.train import TrainParams

#: command -> (its model, fields it does not offer, option names other than --field-name)
GENERATED = {
    "denoise": (DenoiseParams, {"memory_points", "seed"}, {}),
    "train": (TrainParams, {"model", "loader_workers", "name"},
              {"steps_per_epoch": "--steps", "resume": "--no-resume"}),
    "inspect": (InspectParams, {"memory_points", "seed"}, {}),
    "run": (RerunParams, set(), {"from_run": "--from", "sets": "--set"}),
}


def _params(command: str) -> dict:
    return {p.name: p for p in get_command(app).commands[command].params}


@pytest.mark.parametrize("command", sorted(GENERATED))
def test_options_are_the_model_fields_with_their_defaults_and_help(command):
    model, excluded, names = GENERATED[command]
    params = _params(command)
    for name, field in model.model_fields.items():
        if name in excluded:
            assert name not in params
            continue
        p = params[name]
        assert field.description and p.help == field.description, name
        if field.is_required():
            assert p.required, name
            continue
        default = field.get_default(call_default_factory=True)
        if name == "outputs":                       # one comma list on the command line
            default = ",".join(default)
        if isinstance(default, Path):
            default = str(default) if isinstance(p.default, str) else default
        assert p.default == default or (p.default in ((), None) and default == []), name
        flag = names.get(name, "--" + name.replace("_", "-"))
        assert flag in p.opts + p.secondary_opts or flag == f"--{name}", (name, p.opts)


def test_a_default_changed_in_the_model_is_the_command_lines_default():
    class Params(Strict):
        out: Path = Field(description="output folder")
        tile_length: float = Field(25.0, gt=0, description="tile length (m)")
        names: list[str] = Field(default_factory=lambda: ["a", "b"], description="names")

    toy = typer.Typer()
    seen = {}

    @toy.command()
    @from_model(Params, convert={"names": lambda t: t.split(",")})
    def run(params: Params, loud: bool = typer.Option(False)):
        seen.update(params=params, loud=loud)

    @toy.command()
    def other():
        pass

    r = CliRunner().invoke(toy, ["run", "--out", "o", "--loud"])
    assert r.exit_code == 0, r.output
    assert seen["params"] == Params(out=Path("o"), tile_length=25.0, names=["a", "b"])
    assert seen["loud"] is True
    r = CliRunner().invoke(toy, ["run", "--out", "o", "--tile-length", "3", "--names", "x"])
    assert seen["params"].tile_length == 3.0 and seen["params"].names == ["x"]
    r = CliRunner().invoke(toy, ["run", "--help"], terminal_width=200)
    assert "tile length (m)" in r.output and "25.0" in r.output
    # the model validates: a value its field refuses never reaches the command
    seen.clear()
    r = CliRunner().invoke(toy, ["run", "--out", "o", "--tile-length", "-1"])
    assert r.exit_code != 0 and not seen


def test_the_training_command_line_builds_the_same_parameters(monkeypatch, tmp_path):
    """The flags of the run that trained the default model still mean what they meant."""
    import tunnelclean.model.train as train_mod

    got = {}

    def fake(params, progress=None):
        got["params"] = params
        return {"val_miou": 0.9, "best_epoch": 1, "stopped": "epochs", "wall_s": 1.0}

    monkeypatch.setattr(train_mod, "train", fake)
    args = ["train", "--data", str(tmp_path / "a"), "--val", str(tmp_path / "b"), "--out",
            str(tmp_path / "m"), "--preset", "cpu", "--features", "xyz,envelope,scale", "--frame",
            "section", "--scheme", "full", "--epochs", "80", "--steps", "100", "--patience", "15",
            "--max-val-tiles", "10", "--max-minutes", "178", "--no-resume"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert got["params"] == TrainParams(
        data=[tmp_path / "a"], val=[tmp_path / "b"], out=tmp_path / "m", preset="cpu",
        model={"aggregator": "lfa", "features": ["xyz", "envelope", "scale"], "frame": "section"},
        scheme="full", epochs=80, steps_per_epoch=100, patience=15, max_val_tiles=10,
        max_minutes=178, resume=False)


def test_train_takes_each_networks_own_options_from_its_configuration(monkeypatch, tmp_path):
    """--network-option FIELD=VALUE reaches any field of the network's configuration (the
    unrolled network's too), typed by it; an unknown field or a bad value is one line, before
    any training starts."""
    import tunnelclean.model.train as train_mod

    got = {}
    monkeypatch.setattr(train_mod, "train", lambda params, progress=None: got.setdefault(
        "params", params) and {"val_miou": 0.9, "best_epoch": 1, "stopped": "epochs",
                               "wall_s": 1.0})
    base = ["train", "--data", str(tmp_path / "a"), "--val", str(tmp_path / "b"), "--out",
            str(tmp_path / "m"), "--network", "unrolled"]
    r = CliRunner().invoke(app, base + ["--network-option", "n_theta=256", "--network-option",
                                        "widths=16,32,64", "--network-option", "head=32",
                                        "--network-option", "env_sharp=false"])
    assert r.exit_code == 0, r.output
    assert got["params"].model == {"n_theta": 256, "widths": [16, 32, 64], "head": [32],
                                   "env_sharp": False}
    got.clear()
    r = CliRunner().invoke(app, base[:-2] + ["--network-option", "dims=8,16,32,64"])
    assert r.exit_code == 0, r.output
    assert got["params"].model["dims"] == [8, 16, 32, 64]
    assert got["params"].model["aggregator"] == "lfa"          # RandLA-Net's panel still counts
    # checked against the preset training builds on: the default cpu preset has 4 ratios
    got.clear()
    five = ["--network-option", "dims=8,16,32,64,128"]
    r = CliRunner().invoke(app, base[:-2] + five)
    assert r.exit_code == 2 and not got and "ratios [4, 4, 4, 4]" in r.output, r.output
    assert "preset cpu" in r.output and len(r.output.strip().splitlines()) == 1
    r = CliRunner().invoke(app, base[:-2] + five + ["--preset", "paper"])
    assert r.exit_code == 0 and got["params"].model["dims"] == [8, 16, 32, 64, 128], r.output
    for bad, says in (("n_theta", "FIELD=VALUE"), ("dims=8", "not a field of the unrolled"),
                      ("n_theta=abc", "n_theta")):
        got.clear()
        r = CliRunner().invoke(app, base + ["--network-option", bad])
        assert r.exit_code == 2 and says in r.output and not got, r.output
        assert len(r.output.strip().splitlines()) == 1


def test_the_baselines_defaults_are_the_denoise_parameters():
    d = DenoiseParams.model_fields
    assert BASELINE_DEFAULTS == {k: d[k].default for k in BASELINE_DEFAULTS}
    assert build_baseline(MethodSpec(method="sor")).describe()["k"] == d["sor_k"].default
    assert build_baseline(MethodSpec(method="radius")).describe()["radius"] == d["radius_r"].default
    assert build_baseline(MethodSpec(method="geometric")).threshold == \
        d["geometric_threshold"].default
    assert method_params("sor", "wuxi", {}) | {"model": None} == {
        "method": "sor", "sor_k": d["sor_k"].default, "sor_sigma": d["sor_sigma"].default,
        "model": None}
    assert label("sor") == f"SOR (K={d['sor_k'].default}, sigma={d['sor_sigma'].default:g})"
