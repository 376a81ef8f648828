"""The inspection run as a core function (tunnelclean.inspection): ``inspect --engine local``
runs without Prefect, and gives the files the inspect flow gives on the same scan; every option
of denoise is one of inspect's (one options base)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from conftest import REPO

#: The outputs and tables both routes write, compared byte for byte (LAZ) or by content.
CLOUDS = ("labelled", "clean", "noise")
TABLES = ("sections.parquet", "deviation.parquet", "table3.parquet")


def _params(scan, runs, **kw):
    from tunnelclean_schemas.inspect import InspectParams

    return InspectParams(**{"input": scan, "tunnel": "t", "epoch": "2026-01", "runs": runs,
                            "method": "geometric", "tile_length": 12.0, "section_spacing": 2.0,
                            "workers": 1, "report_points": 5_000, **kw})


@pytest.fixture(scope="module")
def local_run(small_tunnel, tmp_path_factory):
    """One inspection with the local engine, in a process that never imports Prefect."""
    runs = tmp_path_factory.mktemp("local") / "runs"
    code = (
        "import json, sys\n"
        "from tunnelclean.inspection import inspect_local\n"
        "from tunnelclean_schemas.inspect import InspectParams\n"
        f"p = InspectParams(**json.loads({json.dumps(json.dumps(_params(small_tunnel, runs).model_dump(mode='json')))}))\n"
        "r = inspect_local(p)\n"
        "print(json.dumps({'run_dir': r['run_dir'], 'prefect': 'prefect' in sys.modules}))\n")
    env = {**os.environ, "PREFECT_API_URL": "http://127.0.0.1:9/api"}   # nothing answers there
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_local_engine_runs_without_prefect(local_run):
    assert local_run["prefect"] is False
    run = Path(local_run["run_dir"])
    rec = json.loads((run / "run.json").read_text())
    assert rec["status"] == "complete" and rec["engine"] == "local"
    # the record is the denoise summary's, plus the inspection's own fields
    for k in ("input_sha256", "points", "counts_by_class", "scheme", "voxel", "axis", "qa",
              "outputs", "frame", "sections_fit", "stage_keys", "reports", "timings_s"):
        assert k in rec, k
    assert sum(rec["counts_by_class"].values()) == rec["points"] > 100_000
    assert (run.parent.parent / "reference" / "centreline.json").is_file()  # the tunnel's frame
    assert not [p.name for p in run.iterdir() if p.name.endswith("-work")]   # work folders gone
    assert len(pq.read_table(run / "sections.parquet")) > 10


@pytest.mark.server
def test_local_and_prefect_engines_write_the_same_files(local_run, small_tunnel, tmp_path,
                                                        prefect_server):
    from tunnelclean_flows.inspection import run_inspect

    res = run_inspect(_params(small_tunnel, tmp_path / "runs"))
    a, b = Path(local_run["run_dir"]), Path(res["run_dir"])
    ra, rb = (json.loads((d / "run.json").read_text()) for d in (a, b))
    assert ra["engine"] == "local" and rb["engine"] == "prefect"
    for kind in CLOUDS:
        assert (a / ra["outputs"][kind]).read_bytes() == (b / rb["outputs"][kind]).read_bytes()
    for name in TABLES:
        ta, tb = pq.read_table(a / name), pq.read_table(b / name)
        assert ta.num_rows > 0 and ta.equals(tb), name
    assert ra["stage_keys"] == rb["stage_keys"]
    assert ra["frame"]["frame_id"] == rb["frame"]["frame_id"]
    assert set(ra["timings_s"]) == set(rb["timings_s"])
    for k in ("counts_by_class", "qa", "sections_summary", "sections_fit"):
        assert ra[k] == rb[k], k


def test_every_denoise_option_is_an_inspect_option():
    from tunnelclean_schemas.denoise import DenoiseParams, RunOptions
    from tunnelclean_schemas.inspect import InspectParams

    own = {"input", "out", "overwrite"}          # a denoise run's file and folder
    assert set(DenoiseParams.model_fields) - own <= set(InspectParams.model_fields)
    for name, f in RunOptions.model_fields.items():
        assert f.description, f"{name} has no --help text"
        assert InspectParams.model_fields[name].default == DenoiseParams.model_fields[name].default


def test_inspect_help_lists_denoise_options():
    from typer.testing import CliRunner

    from tunnelclean_cli.commands import app

    out = CliRunner().invoke(app, ["inspect", "--help"], env={"COLUMNS": "200"}).output
    for opt in ("--stride", "--slabs", "--sensor", "--outputs", "--margin", "--sor-k",
                "--engine", "--section-thickness"):
        assert opt in out, opt


def test_an_inspection_without_the_clean_cloud_is_refused(small_tunnel, tmp_path):
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="clean"):
        _params(small_tunnel, tmp_path / "runs", outputs=["labelled"])


def test_the_record_keeps_path_parameters_absolute(tmp_path, monkeypatch):
    """A deployment runs in its own folder: run --from (and anyone reading run.json) must find
    the scan and the runs folder from anywhere, so relative paths are recorded absolute."""
    from tunnelclean.inspection import absolute_paths

    monkeypatch.chdir(tmp_path)
    (tmp_path / "my-model").mkdir()
    got = absolute_paths({"input": "inbox/a.laz", "runs": "runs", "design": None,
                          "model": "my-model", "tunnel": "line-2"})
    assert got["input"] == str(tmp_path / "inbox" / "a.laz")
    assert got["runs"] == str(tmp_path / "runs") and got["design"] is None
    assert got["model"] == str(tmp_path / "my-model") and got["tunnel"] == "line-2"
    assert absolute_paths({"model": "tunnel"})["model"] == "tunnel"     # a shipped name stays


def test_later_epochs_measure_span_and_crown_from_the_references_positions(small_tunnel,
                                                                           tmp_path):
    """The tunnel's reference holds its first epoch's sections: a later inspection's sections
    are given them (--levels-from), and their content is part of the stage key (another
    reference's positions are another result)."""
    from types import SimpleNamespace

    from tunnelclean.inspection import sections_request

    params = _params(small_tunnel, tmp_path / "runs")
    res = SimpleNamespace(method=SimpleNamespace(scheme="full"), keys={"outputs": "k"},
                          ingest=SimpleNamespace(sha256="s"))
    levels = tmp_path / "sections.parquet"
    levels.write_bytes(b"first")
    frame = {"centreline": "c.json", "frame_id": "f", "fit": "circle", "levels": str(levels)}
    a = sections_request(params, res, tmp_path / "c.laz", small_tunnel, frame)
    assert a.params["levels_from"] == str(levels)
    levels.write_bytes(b"other")
    assert sections_request(params, res, tmp_path / "c.laz", small_tunnel, frame).key != a.key
    first = sections_request(params, res, tmp_path / "c.laz", small_tunnel,
                             {**frame, "levels": None})
    assert "levels_from" not in first.params and first.key != a.key


def test_epochs_are_ordered_by_their_numbers_and_a_misplaced_epoch_is_said(tmp_path):
    """2026-6 comes before 2026-12 (as text it sorts after it, and the comparison would run
    backwards); an epoch inspected again, or one inserted before epochs already compared, is
    said, with what to re-run."""
    import json

    from tunnelclean.inspection import epoch_notes, find_previous

    def done(epoch, run, finished="2026-12-24T10:00:00"):
        d = tmp_path / "t" / epoch / run
        d.mkdir(parents=True)
        (d / "run.json").write_text(json.dumps({"status": "complete", "epoch": epoch,
                                                "finished": finished}))
        return d

    jan, dec = done("2026-1", "r1"), done("2026-12", "r2")
    assert find_previous(tmp_path, "t", "2026-6") == jan
    assert find_previous(tmp_path, "t", "2027-01") == dec
    assert find_previous(tmp_path, "t", "2026-1") is None
    notes = epoch_notes(tmp_path, "t", "2026-6")
    assert len(notes) == 1 and "before epoch(s) 2026-12" in notes[0] and "run compare" in notes[0]
    again = epoch_notes(tmp_path, "t", "2026-12")
    assert len(again) == 1 and "already has run(s) r2" in again[0]
    assert epoch_notes(tmp_path, "t", "2027-01") == []
