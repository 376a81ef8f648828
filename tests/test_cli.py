"""Bad option values and paths: one line naming the problem, exit code 2, no traceback, and
nothing computed; values that would make the work explode are refused before it starts."""
from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from tunnelclean.errors import ConfigError
from tunnelclean.io import write
from tunnelclean_cli import app
from tunnelclean_schemas.denoise import DenoiseParams
from tunnelclean_schemas.inspect import InspectParams
from tunnelclean_schemas.train import TrainParams


@pytest.fixture
def scene(tube_cloud, tmp_path):
    inp = write(tmp_path / "t.laz", tube_cloud)
    (tmp_path / "afile").write_text("not a folder")
    (tmp_path / "scan.laz").mkdir()
    return tmp_path, inp


def _fails_in_one_line(args: list[str], *expected: str):
    r = CliRunner().invoke(app, [str(a) for a in args])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and not (
        r.exception and not isinstance(r.exception, SystemExit)), r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    for text in expected:
        assert text in lines[0], (text, lines[0])
    return lines[0]


CASES = {
    "denoise --out under a file": (
        lambda d, i: ["denoise", i, "--out", d / "afile" / "o", "--method", "sor"],
        ["afile is a file", "choose another output folder"]),
    "sections --out under a file": (
        lambda d, i: ["sections", i, "--out", d / "afile" / "s"], ["afile is a file"]),
    "synthesize --out under a file": (
        lambda d, i: ["synthesize", "--preset", "wuxi", "--n", "1", "--out", d / "afile" / "x"],
        ["afile is a file"]),
    "--voxel 1e-9": (
        lambda d, i: ["denoise", i, "--out", d / "o", "--voxel", "1e-9"],
        ["voxel", "outside 0.001 to 0.5 m"]),
    "--voxel inf": (
        lambda d, i: ["denoise", i, "--out", d / "o", "--voxel", "inf"],
        ["voxel size inf m", "outside 0.001 to 0.5 m"]),
    "malformed --chainages": (
        lambda d, i: ["sections", i, "--out", d / "s", "--chainages", "10,twelve"],
        ["--chainages '10,twelve'", "comma list of numbers"]),
    "malformed --exclude-angles": (
        lambda d, i: ["sections", i, "--out", d / "s", "--exclude-angles", "-135"],
        ["--exclude-angles '-135'", "lo:hi"]),
    "malformed --lining-codes": (
        lambda d, i: ["sections", i, "--out", d / "s", "--lining-codes", "64,lining"],
        ["--lining-codes '64,lining'", "whole numbers"]),
    "synthesize --set length=0": (
        lambda d, i: ["synthesize", "--preset", "wuxi", "--n", "1", "--out", d / "syn",
                      "--set", "length=0"], ["length"]),
    "denoise a directory": (
        lambda d, i: ["denoise", d / "scan.laz", "--out", d / "o", "--method", "sor"],
        ["scan.laz: is a directory"]),
    "sections a directory": (
        lambda d, i: ["sections", d / "scan.laz", "--out", d / "s"], ["scan.laz: is a directory"]),
    "--stride 1e-6": (
        lambda d, i: ["denoise", i, "--out", d / "o", "--stride", "1e-6"],
        ["stride", "every voxel about 1/stride times"]),
    "--tile-length 0.001": (
        lambda d, i: ["denoise", i, "--out", d / "o", "--tile-length", "0.001", "--method", "sor"],
        ["tile length 0.001 m", "network pass"]),
    "--tile-length 2 with 5 m margins": (
        lambda d, i: ["denoise", i, "--out", d / "o", "--tile-length", "2", "--margin", "5",
                      "--method", "sor"], ["segments every point in 6 tiles"]),
    "sections --spacing 1e-7": (
        lambda d, i: ["sections", i, "--out", d / "s", "--spacing", "1e-7"],
        ["spacing 1e-07 m plans 80,0", "more than its points can fill"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_option_values_fail_in_one_line_with_exit_2(scene, case):
    d, inp = scene
    args, expected = CASES[case]
    line = _fails_in_one_line(args(d, inp), *expected)
    assert "no such file" not in line
    for name in ("o", "s", "syn"):
        assert not (d / name).exists() or not any((d / name).iterdir()), name


@pytest.mark.parametrize("voxel", [float("inf"), float("nan"), 1e-9, 0.0009, 0.51, -0.01])
def test_voxel_sizes_outside_1mm_to_half_a_metre_are_refused(tmp_path, voxel):
    for make in (lambda: DenoiseParams(input=tmp_path / "a.laz", out=tmp_path / "o", voxel=voxel),
                 lambda: InspectParams(input=tmp_path / "a.laz", voxel=voxel),
                 lambda: TrainParams(data=[tmp_path], val=[tmp_path], out=tmp_path / "m",
                                     voxel=voxel)):
        with pytest.raises(ValidationError, match="0.001 to 0.5 m"):
            make()
    for ok in (0.001, 0.04, 0.5):
        assert DenoiseParams(input=tmp_path / "a.laz", out=tmp_path / "o", voxel=ok).voxel == ok


def test_station_count_is_bounded_by_the_cloud():
    from tunnelclean.geometry.sections import stations_regular

    assert len(stations_regular(None, 1.0, 0.0, 30.0, max_count=100)) == 31
    with pytest.raises(ConfigError, match="at least 0.3 m"):
        stations_regular(None, 1e-7, 0.0, 30.0, max_count=100)
    assert np.allclose(stations_regular(None, 0.3, 0.0, 30.0, max_count=101), np.arange(101) * 0.3)


COMMAND_MODELS = {
    "denoise": "tunnelclean_schemas.denoise:DenoiseParams",
    "inspect": "tunnelclean_schemas.inspect:InspectParams",
    "train": "tunnelclean_schemas.train:TrainParams",
    "train-ensemble": "tunnelclean_schemas.train:EnsembleTrainParams",
    "sections": "tunnelclean_schemas.sections:SectionsParams",
    "compare": "tunnelclean_schemas.sections:CompareParams",
    "evaluate": "tunnelclean_schemas.evaluate:EvaluateParams",
    "synthesize": "tunnelclean_schemas.synth:SynthesizeParams",
    "demo": "tunnelclean_schemas.denoise:DemoParams",
}


@pytest.mark.parametrize("name", list(COMMAND_MODELS))
def test_each_option_has_the_default_and_help_of_its_model_field(name):
    """A parameter is declared once: every option a command shares with its parameter model
    shows that field's default and help text, and a model field the command offers is not
    declared a second time by hand."""
    import importlib

    import typer.main

    mod, cls = COMMAND_MODELS[name].split(":")
    model = getattr(importlib.import_module(mod), cls)
    cmd = typer.main.get_command(app).commands[name]
    shared = [p for p in cmd.params if p.name in model.model_fields]
    assert len(shared) >= 2, name
    for p in shared:
        info = model.model_fields[p.name]
        if info.description is not None:
            assert getattr(p, "help", None) in (None, info.description), (name, p.name)
        if info.is_required() or not hasattr(p, "default"):
            continue
        want = info.get_default(call_default_factory=True)
        got = p.default
        if isinstance(want, (list, tuple)) and isinstance(got, str):   # a comma-list option
            want = ",".join(map(str, want))
        if hasattr(want, "__fspath__"):
            want, got = str(want), str(got)
        assert got == want, (name, p.name, got, want)


def test_sections_by_ring_needs_no_spacing(tube_cloud, tmp_path):
    """--by-ring stations are the rings, whatever --spacing says."""
    from tunnelclean_schemas.sections import SectionsParams

    p = SectionsParams(input=write(tmp_path / "t.laz", tube_cloud), out=tmp_path / "s", by_ring=True)
    assert p.spacing == 1.0 and p.station_spacing is None


@pytest.mark.parametrize("args, says", [
    (["denoise", "x.laz"], "Missing option '--out'"),
    (["denoise", "x.laz", "--out", "o", "--voxel", "abc"], "'--voxel'"),
    (["denoise", "x.laz", "--out", "o", "--bogus", "1"], "No such option: --bogus"),
    (["sections"], "Missing argument"),
    (["nosuch"], "No such command 'nosuch'"),
])
def test_a_mistyped_command_line_is_one_line_too(args, says):
    """Typer's usage box (six lines in a frame) becomes one error line naming the command's help,
    with click's exit code 2."""
    line = _fails_in_one_line(args, says)
    assert line.endswith("--help)")


@pytest.mark.parametrize("spec, says", [
    ("0:other,1-6:lynning", "no class 'lynning'"),
    ("garbage", "'garbage' is not VALUES:CLASS"),
    ("0:other,9-2:lining", "not a range"),
])
def test_a_bad_label_mapping_is_a_clear_error(spec, says):
    from tunnelclean.labels import get_scheme, parse_labels

    with pytest.raises(ConfigError, match=says) as err:
        parse_labels(spec, get_scheme("wuxi"))
    assert "lining" in str(err.value) and "other" in str(err.value)       # the scheme's classes


def test_training_setup_checks(tmp_path):
    """A fine-tune from a model takes that model's scheme; resuming a folder that trained
    another setup is refused with what differs (it resumed silently, or crashed on the weights'
    shapes)."""
    import json

    from tunnelclean.model.train import _check_same_setup, _scheme_of_model
    from tunnelclean_schemas.model import model_preset

    assert _scheme_of_model("wuxi") == "wuxi" and _scheme_of_model(None) is None
    cfg = model_preset("cpu", num_classes=2)
    files = [tmp_path / "a.laz", tmp_path / "b.laz"]
    (tmp_path / "record.json").write_text(json.dumps({
        "network": "randla", "model": cfg.model_dump(mode="json"), "voxel": 0.04,
        "train_files": ["a.laz", "b.laz"], "val_files": ["v.laz"]}))
    _check_same_setup(tmp_path, "randla", cfg, 0.04, files, [tmp_path / "v.laz"])   # the same
    with pytest.raises(ConfigError, match="train_files differ.*--no-resume"):
        _check_same_setup(tmp_path, "randla", cfg, 0.04, files[:1], [tmp_path / "v.laz"])
    other = model_preset("cpu", num_classes=2, num_points=2048)
    with pytest.raises(ConfigError, match="model, voxel differ"):
        _check_same_setup(tmp_path, "randla", other, 0.02, files, [tmp_path / "v.laz"])


def test_refused_runs_leave_no_output_folder_and_name_the_scan(scene):
    """evaluate with a bad --labels and train without its data leave no empty output folder;
    inspect of a cloud in millimetres names the scan in its one line, as denoise does."""
    d, inp = scene
    _fails_in_one_line(["evaluate", inp, "--labels", "0:nope", "--scheme", "wuxi",
                        "--methods", "sor", "--out", d / "ev"], "no class 'nope'")
    _fails_in_one_line(["train", "--data", d / "nothere", "--val", d / "nothere2",
                        "--out", d / "m"], "nothere")
    assert not (d / "ev").exists() and not (d / "m").exists()
    from tunnelclean.io import PointCloud, read, write

    c = read(inp)
    mm = write(d / "mm.laz", PointCloud(xyz=(c.world - c.world.min(0)) * 1000.0))
    r = CliRunner().invoke(app, ["inspect", str(mm), "--tunnel", "t", "--epoch", "e1",
                                 "--runs", str(d / "runs"), "--engine", "local"])
    errors = [ln for ln in r.output.splitlines() if ln.startswith("error: ")]   # beside progress
    assert r.exit_code == 2 and len(errors) == 1 and "Traceback" not in r.output, r.output
    assert "mm.laz:" in errors[0] and "millimetres" in errors[0]
