"""The console: the orchestrator's INFO lines are off by default and back with --verbose, the
inspect summary, --json, and progress that is a bar only on a terminal."""
from __future__ import annotations

import io
import json
import logging
import os
import subprocess
import sys

import pytest

from conftest import REPO


def _info_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if "INFO" in ln]


@pytest.mark.slow      # 80 s / 22 s: in make test-all, out of the default run
@pytest.mark.server
def test_inspect_is_quiet_by_default_verbose_on_request_and_json_parses(
        small_tunnel, tiny_model, tmp_path, prefect_server):
    runs = tmp_path / "runs"
    cmd = [sys.executable, "-m", "tunnelclean_cli", "inspect", str(small_tunnel), "--tunnel", "t1",
           "--epoch", "2026-01", "--runs", str(runs), "--model", str(tiny_model),
           "--tile-length", "8", "--workers", "1"]
    env = dict(os.environ, PREFECT_API_URL=prefect_server)
    quiet = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert quiet.returncode == 0, quiet.stderr[-3000:]
    assert _info_lines(quiet.stdout + quiet.stderr) == [], quiet.stderr[-3000:]
    out = quiet.stdout
    assert out.startswith("inspection t1 / 2026-01:")
    for needle in ("labelled", "clean", "noise", "counts:", "guard:", "sections:", "time:"):
        assert needle in out, out
    assert not out.lstrip().startswith("{")
    loud = subprocess.run(cmd + ["--epoch", "2026-02", "--verbose", "--json"], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)
    assert loud.returncode == 0, loud.stderr[-3000:]
    info = _info_lines(loud.stderr)
    assert any("prefect" in ln for ln in info), loud.stderr[-3000:]
    rec = json.loads(loud.stdout)                  # stdout is the JSON record alone
    assert rec["epoch"] == "2026-02" and rec["comparison"]["previous_epoch"] == "2026-01"
    assert "stations" not in rec["qa"]


def test_the_input_checks_before_a_flow_do_not_import_prefect(tmp_path):
    """Prefect reads its logging settings when first imported: the checks that run before the
    CLI sets them (for --verbose) must not import it."""
    scan = tmp_path / "s.xyz"
    scan.write_text("0 0 0\n1 1 1\n")
    code = ("import sys; from pathlib import Path; from tunnelclean_cli.commands import "
            f"_check_cloud; _check_cloud(Path({str(scan)!r})); print('prefect' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and out.stdout.split()[-1] == "False", out.stderr[-2000:]


def test_orchestrator_logging_filters_and_restores():
    from tunnelclean_cli.console import console_level, orchestrator_logging

    buf = io.StringIO()
    handler = logging.StreamHandler(buf)
    root = logging.getLogger()
    root.addHandler(handler)
    engine = logging.getLogger("prefect")
    old_level = engine.level
    engine.setLevel(logging.INFO)                  # as Prefect's own logging set-up does
    try:
        pre = os.environ.get("PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL")
        with orchestrator_logging(console_level(False, None)):
            assert os.environ["PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL"] == "WARNING"
            assert os.environ["DASK_LOGGING__DISTRIBUTED"] == "warning"
            logging.getLogger("prefect.flow_runs").info("hidden engine line")
            logging.getLogger("prefect.flow_runs").warning("shown engine warning")
            logging.getLogger("tunnelclean.x").warning("shown own warning")
        with orchestrator_logging(console_level(True, None)):
            logging.getLogger("prefect.flow_runs").info("verbose engine line")
        assert os.environ.get("PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL") == pre
        assert not handler.filters
    finally:
        root.removeHandler(handler)
        engine.setLevel(old_level)
    text = buf.getvalue()
    assert "hidden" not in text and "shown engine warning" in text and "shown own" in text
    assert "verbose engine line" in text
    from tunnelclean.errors import TunnelcleanError

    with pytest.raises(TunnelcleanError, match="--log-level"):
        console_level(False, "LOUD")
    assert console_level(False, "debug") == "DEBUG"


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_is_a_bar_on_a_terminal_and_lines_elsewhere():
    from tunnelclean_cli.console import progress

    seen = []
    with progress("tiles", "tiles", fallback=lambda i, n, t: seen.append((i, n, t))) as step:
        for _ in range(3):
            step(3, "x")
    assert seen == [(1, 3, "x"), (2, 3, "x"), (3, 3, "x")]
    tty = _Tty()
    with progress("tiles", "tiles", fallback=lambda *a: seen.append(a), stream=tty) as step:
        for _ in range(4):
            step(4)
    assert len(seen) == 3                          # the terminal got a bar, not lines
    text = tty.getvalue()
    assert "tiles" in text and "4/4" in text and "tiles/s" in text and "ETA" in text


def test_local_denoise_cli_keeps_deterministic_tile_lines(tube_cloud, tmp_path):
    from typer.testing import CliRunner

    from tunnelclean_cli import app
    from tunnelclean.io import write

    inp = write(tmp_path / "tube.laz", tube_cloud)
    r = CliRunner().invoke(app, ["denoise", str(inp), "--out", str(tmp_path / "o"),
                                 "--method", "sor", "--tile-length", "4"])
    assert r.exit_code == 0, r.output
    assert "tile 1/" in r.output and "INFO" not in r.output


@pytest.mark.slow      # 80 s / 22 s: in make test-all, out of the default run
@pytest.mark.server
def test_denoise_prefect_engine_is_quiet_and_flushes_its_logs_before_the_server_stops(
        tube_cloud, tmp_path):
    """The CLI's own server (no PREFECT_API_URL): no INFO lines, and the runs' log records reach
    the server before it stops (else Prefect retries at exit for about a minute, then prints
    "Error logging to API")."""
    import time

    from tunnelclean.io import write

    inp = write(tmp_path / "tube.laz", tube_cloud)
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    cmd = [sys.executable, "-m", "tunnelclean_cli", "denoise", str(inp), "--out",
           str(tmp_path / "o"), "--method", "sor", "--engine", "prefect", "--workers", "1"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    wall = time.perf_counter() - t0
    assert r.returncode == 0, r.stderr[-3000:]
    assert _info_lines(r.stdout + r.stderr) == [], r.stderr[-3000:]
    assert "Error logging to API" not in r.stderr
    assert "tube.labelled.laz" in r.stdout
    print(f"\ndenoise --engine prefect (own server): {wall:.1f} s")


def test_inspect_summary_lists_the_run_folder(tmp_path):
    from tunnelclean_cli.console import inspect_summary

    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"outputs": {"labelled": "s.labelled.laz"}}))
    for name in ("report.html", "report.md"):
        (run / name).write_text("x")
    res = {"run_dir": str(run), "tunnel": "t", "epoch": "e", "points": 1000,
           "counts_by_class": {"lining": 750, "noise": 250}, "total_s": 2.0,
           "qa": {"status": "suspect", "surface_removed": 0.4, "stations_flagged": 3,
                  "stations_judged": 9},
           "comparison": {"previous_epoch": "d", "alerts": 2}}
    text = "\n".join(inspect_summary(res))
    assert text.splitlines()[0] == f"inspection t / e: 1,000 points -> {run}/"
    for needle in ("s.labelled.laz", "report.html", "report.md", "lining 750 (75.0 %)",
                   "guard:     suspect (surface removed 40.0 %, 3 of 9 stations flagged)",
                   "with epoch d: 2 alert(s)", "time:      2.0 s"):
        assert needle in text, text
    # the command's own time counts the server's start too; the line says which is run.json's
    import time

    text = "\n".join(inspect_summary(res, started=time.perf_counter() - 12.0))
    assert "time:      12.0 s (the run 2.0 s, as run.json says; the rest: starting up)" in text
    # span and crown can each be missing (NaN: no local fit there): the other is still said
    both = {**res, "comparison": {"previous_epoch": "d", "alerts": 0, "median_d_crown_mm": -5.04,
                                  "median_d_span_mm": -1.26}}
    assert "; median crown change -5.0 mm, span change -1.3 mm" in "\n".join(inspect_summary(both))
    crown = {**res, "comparison": {"previous_epoch": "d", "alerts": 0, "median_d_crown_mm": -5.04,
                                   "median_d_span_mm": float("nan")}}
    text = "\n".join(inspect_summary(crown))
    assert "; median crown change -5.0 mm" in text and "nan" not in text.lower()
    # the largest changes, the change an alert needs here, and the per-degree alerts are said
    full = {**res, "comparison": {**both["comparison"], "max_abs_d_span_mm": 10.1,
                                  "max_abs_d_crown_mm": 2.7, "detectable_d_span_mm": 15.2,
                                  "detectable_d_crown_mm": 7.4, "sigma_factor": 3.0,
                                  "angle_alerts": 39}}
    text = "\n".join(inspect_summary(full))
    for needle in ("max |d_span| 10.1 mm, |d_crown| 2.7 mm",
                   "an alert needs a change of about span 15.2 mm, crown 7.4 mm (the threshold "
                   "or 3 SE at the median station)", "39 per-degree alert(s)"):
        assert needle in text, text


@pytest.mark.server
def test_inspect_errors_are_one_line_and_a_failed_run_says_failed(tmp_path, prefect_server):
    """A missing scan: one line, exit 2, before any server starts (no run folder). A cloud that
    is no tunnel fails inside the flow: still one line, and its run.json says failed with the
    error, which the tunnel's index shows."""
    runs = tmp_path / "runs"
    base = [sys.executable, "-m", "tunnelclean_cli", "inspect", "--tunnel", "t1", "--epoch",
            "2026-01", "--runs", str(runs)]
    env = dict(os.environ, PREFECT_API_URL=prefect_server)
    missing = subprocess.run(base + [str(tmp_path / "nope.laz")], cwd=REPO, env=env,
                             capture_output=True, text=True, timeout=300)
    assert missing.returncode == 2 and "nope.laz" in missing.stderr
    assert len((missing.stdout + missing.stderr).strip().splitlines()) == 1, missing.stderr
    assert not runs.exists()
    import numpy as np

    from tunnelclean.io import PointCloud, write

    rng = np.random.default_rng(0)
    blob = write(tmp_path / "blob.laz", PointCloud(xyz=rng.normal(0, 3, (20_000, 3))
                                                  + [512000.0, 5402000.0, 80.0]))
    bad = subprocess.run(base + [str(blob)], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=600)
    lines = [ln for ln in (bad.stdout + bad.stderr).splitlines() if ln.strip()]
    assert bad.returncode == 2 and "blob.laz" in bad.stderr and "Traceback" not in bad.stderr
    # the stages' progress lines up to the one that failed, then the error's one line
    assert lines[-1].startswith("error: ") and "blob.laz" in lines[-1], bad.stderr[-3000:]
    assert all(ln.startswith("  ") for ln in lines[:-1]), bad.stderr[-3000:]
    assert lines[:2] == ["  ingest ...", lines[1]] and "axis ..." in lines[-2]
    rec = json.loads(next(runs.glob("t1/2026-01/*/run.json")).read_text())
    assert rec["status"] == "failed" and "tunnel" in rec["error"]
    assert "failed" in (runs / "t1" / "index.html").read_text()


@pytest.mark.server
def test_denoise_on_prefect_shows_its_stages_and_fails_in_one_line(tmp_path, prefect_server):
    """``denoise --engine prefect`` as ``inspect``: each stage's line as it starts, and a cloud
    that is no tunnel (it fails inside the flow, in a task) ends in one ``error:`` line, exit 2,
    with no Prefect traceback or ERROR line before it."""
    import numpy as np

    from tunnelclean.io import PointCloud, write

    rng = np.random.default_rng(0)
    blob = write(tmp_path / "blob.laz", PointCloud(xyz=rng.normal(0, 3, (20_000, 3))
                                                  + [512000.0, 5402000.0, 80.0]))
    env = dict(os.environ, PREFECT_API_URL=prefect_server)
    bad = subprocess.run([sys.executable, "-m", "tunnelclean_cli", "denoise", str(blob), "--out",
                          str(tmp_path / "out"), "--engine", "prefect", "--workers", "1"],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    lines = [ln for ln in (bad.stdout + bad.stderr).splitlines() if ln.strip()]
    assert bad.returncode == 2 and "Traceback" not in bad.stderr, bad.stderr[-3000:]
    assert lines[-1].startswith("error: ") and "blob.laz" in lines[-1], bad.stderr[-3000:]
    assert all(ln.startswith("  ") for ln in lines[:-1]), bad.stderr[-3000:]
    assert lines[0] == "  ingest ..." and "axis ..." in lines[-2], bad.stderr[-3000:]
    assert not (tmp_path / "out" / "summary.json").exists()
    # a missing scan: one line, exit 2, before any server starts
    missing = subprocess.run([sys.executable, "-m", "tunnelclean_cli", "denoise",
                              str(tmp_path / "nope.laz"), "--out", str(tmp_path / "o2"),
                              "--engine", "prefect"], cwd=REPO, env=env, capture_output=True,
                             text=True, timeout=300)
    assert missing.returncode == 2 and "nope.laz" in missing.stderr
    assert len((missing.stdout + missing.stderr).strip().splitlines()) == 1, missing.stderr
    assert not (tmp_path / "o2").exists()


def test_the_command_line_turns_telemetry_off_wherever_it_is_run_from():
    env = {k: v for k, v in os.environ.items()
           if k not in ("DO_NOT_TRACK", "PREFECT_SERVER_ANALYTICS_ENABLED")}
    code = ("import os, tunnelclean_cli; print(os.environ['DO_NOT_TRACK'], "
            "os.environ['PREFECT_SERVER_ANALYTICS_ENABLED'])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.stdout.split() == ["1", "false"], out.stderr


def test_stage_progress_shows_each_stage_from_its_start():
    from tunnelclean_cli.console import stage_progress
    from tunnelclean.denoise.sequence import Progress

    buf = io.StringIO()
    with stage_progress(stream=buf) as on:
        on(Progress("ingest", 0))
        assert buf.getvalue() == "  ingest ...\n"          # said when it starts, not at the end
        on(Progress("ingest", 1))
        on(Progress("inference", 0, 2))
        on(Progress("inference", 1, 2))
    text = buf.getvalue()
    assert "ingest: done in" in text and "inference of 2 tiles ..." in text
    assert "inference: tile 1/2" in text
    tty = io.StringIO()
    tty.isatty = lambda: True
    with stage_progress(stream=tty) as on:
        for ev in (Progress("axis", 0), Progress("axis", 1), Progress("inference", 0, 3),
                   Progress("inference", 3, 3)):
            on(ev)
    out = tty.getvalue()
    assert "axis" in out and "inference" in out and "3/3" in out and "ETA" in out
    assert "tiles/s" in out                                   # the inference bar's rate


def test_the_local_dask_cluster_takes_no_dashboard_port():
    """A busy machine's other cluster holds 8787: ours must not warn about it on the console."""
    import socket
    import warnings

    import distributed

    from tunnelclean_flows.runners import local_cluster_kwargs

    holder = socket.socket()
    try:
        holder.bind(("127.0.0.1", 8787))
        holder.listen(1)
    except OSError:
        pass                                   # already held by someone: the same situation
    try:
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            kw = {**local_cluster_kwargs(1), "processes": False}
            with distributed.LocalCluster(**kw):
                pass
        assert not [w for w in seen if "8787" in str(w.message)]
    finally:
        holder.close()


def test_a_tiles_slabs_are_reported_while_the_network_runs(small_tunnel, tiny_model, tmp_path,
                                                           monkeypatch):
    """A one-tile run is not silent until its end: the network's slabs come as events, in
    order, up to the tile's count, and off a terminal as a line now and then."""
    from tunnelclean_cli import console
    from tunnelclean.denoise import denoise
    from tunnelclean_schemas.denoise import DenoiseParams

    events = []
    denoise(DenoiseParams(input=small_tunnel, out=tmp_path / "o", model=str(tiny_model),
                          tile_length=100.0), progress=events.append)
    slabs = [(e.done, e.total) for e in events if e.stage == "slabs"]
    assert len(slabs) >= 3 and len({t for _, t in slabs}) == 1       # one tile, several batches
    done = [d for d, _ in slabs]
    assert done == sorted(done) and done[-1] == slabs[0][1]
    inference = [i for i, e in enumerate(events) if e.stage == "inference"]
    first_slab = next(i for i, e in enumerate(events) if e.stage == "slabs")
    assert inference[0] < first_slab < inference[-1]               # during the tile, not after
    monkeypatch.setattr(console, "SLAB_LINE_S", 0.0)
    buf = io.StringIO()
    with console.stage_progress(stream=buf) as on:
        for e in events:
            on(e)
    lines = [ln for ln in buf.getvalue().splitlines() if "slabs of the tile" in ln]
    assert len(lines) == len(slabs) - 1                            # the last is the tile's line


@pytest.mark.server
def test_a_tiles_slabs_on_dask_workers_reach_the_flows_progress(small_tunnel, tiny_model,
                                                                tmp_path, prefect_server):
    """On the Prefect engine the tiles run on Dask workers: their slabs still come to the
    run's progress (as events the flow relays) while the tile runs, in order."""
    from tunnelclean_flows.denoise import run_denoise
    from tunnelclean_schemas.denoise import DenoiseParams

    events = []
    run_denoise(DenoiseParams(input=small_tunnel, out=tmp_path / "o", model=str(tiny_model),
                              tile_length=100.0, workers=1), progress=events.append)
    slabs = [(e.done, e.total) for e in events if e.stage == "slabs"]
    assert len(slabs) >= 2 and len({t for _, t in slabs}) == 1, slabs     # one tile's slabs
    done = [d for d, _ in slabs]
    assert done == sorted(done) and 0 < done[-1] <= slabs[0][1]


def test_a_long_sections_stage_reports_its_stations(monkeypatch):
    from tunnelclean_cli import console
    from tunnelclean.denoise.sequence import Progress

    monkeypatch.setattr(console, "SLAB_LINE_S", 0.0)
    buf = io.StringIO()
    with console.stage_progress(stream=buf) as on:
        for ev in (Progress("sections", 0), Progress("stations", 3, 10), Progress("stations", 10, 10),
                   Progress("sections", 1)):
            on(ev)
    lines = buf.getvalue().splitlines()
    assert lines == ["  sections ...", "  sections: 3/10 stations fitted (0 s)",
                     lines[2]] and lines[2].startswith("  sections: done in")


def test_a_dask_dashboard_is_there_only_when_asked_for(monkeypatch):
    """No dashboard port by default; $TUNNELCLEAN_DASK_DASHBOARD asks for one at its address,
    and without bokeh (not a dependency) that is one clear error, not Dask's console notice."""
    import importlib.util

    from tunnelclean.errors import ConfigError
    from tunnelclean_flows.runners import DASHBOARD_ENV, local_cluster_kwargs

    monkeypatch.delenv(DASHBOARD_ENV, raising=False)
    kw = local_cluster_kwargs(1)
    assert kw["dashboard_address"] is None and kw["scheduler_kwargs"]["dashboard_address"] == ":0"
    monkeypatch.setenv(DASHBOARD_ENV, ":8799")
    if importlib.util.find_spec("bokeh") is None:
        with pytest.raises(ConfigError, match="bokeh"):
            local_cluster_kwargs(1)
    else:
        kw = local_cluster_kwargs(1)
        assert kw["dashboard_address"] == ":8799"
        assert kw["scheduler_kwargs"]["dashboard_address"] == ":8799"


def test_ctrl_c_is_one_line_exit_130_and_the_record_says_interrupted(tmp_path, monkeypatch,
                                                                     tube_cloud):
    from typer.testing import CliRunner

    import tunnelclean.section_tables as st
    from tunnelclean.inspection import record_failure
    from tunnelclean.io import write
    from tunnelclean_cli import app

    def stopped(params):
        raise KeyboardInterrupt

    monkeypatch.setattr(st, "run_sections", stopped)
    scan = write(tmp_path / "t.laz", tube_cloud)
    r = CliRunner().invoke(app, ["sections", str(scan), "--out", str(tmp_path / "o")])
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 130 and len(lines) == 1 and lines[0].startswith("interrupted"), r.output
    run = tmp_path / "runs" / "t" / "e" / "r"
    run.mkdir(parents=True)
    record_failure(run, {"status": "running", "epoch": "e", "run_id": "r"}, KeyboardInterrupt(),
                   0.0)
    rec = json.loads((run / "run.json").read_text())
    assert rec["status"] == "failed" and rec["error"].startswith("interrupted")
