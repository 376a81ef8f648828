"""Hardening of the inputs and the orchestration around them (issue 23): design files bounded
and validated (NaN, infinities, absurd sizes, billion laughs, huge profiles, a point is not a
range, errors that never quote a file's content), the synthetic generator's resolution and point
plan checked before anything is written, unknown engines refused, the local Prefect server's
start waiting as long as the server makes progress, ``tunnelclean run`` quiet, and the stage
cache's ``cache info`` / ``cache prune``."""
from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import REPO, free_port
from tunnelclean.errors import ConfigError, TunnelcleanError
from tunnelclean_cli import app
from tunnelclean_schemas.design import DesignProfile, load_design

CIRCLE = "name: metro\ncircle: 2.75\n"


def _design(tmp_path: Path, text: str, name: str = "design.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# --- design files -------------------------------------------------------------------------


def test_a_design_centre_must_be_a_finite_point_and_may_have_x_above_y(tmp_path):
    """Item 5: a NaN centre was accepted (exit 0, empty deviation.parquet); item 16: a centre
    (1.0, 0.5) was refused as a range with lo > hi."""
    from tunnelclean.geometry.design import design_curve

    for bad in (".nan", ".inf", "1e300"):
        with pytest.raises(ConfigError, match=r"nan\.yaml: invalid design profile: centre\.0"):
            load_design(_design(tmp_path, f"centre: [{bad}, 0.0]\n{CIRCLE}", "nan.yaml"))
    d = load_design(_design(tmp_path, f"centre: [1.0, 0.5]\n{CIRCLE}"))
    assert d.centre == (1.0, 0.5)
    curve = design_curve(d)
    assert np.allclose(curve.pole, [1.0, 0.5])
    assert curve.radius_at(np.array([0.0]))[0] == pytest.approx(2.75, abs=1e-4)


@pytest.mark.parametrize("text, where", [
    ("circle: 1.0e6\n", "circle: Input should be less than or equal to 50"),
    ("circle: .inf\n", "circle: Input should be a finite number"),
    ("circle: 1e300\n", "circle: Input should be less than or equal to 50"),
    ("profile:\n  - arc: {cx: 0, cy: 0, radius: 2, start_deg: 0, end_deg: 1.0e7}\n",
     "profile.0.arc.end_deg: Input should be less than or equal to 720"),
    ("profile:\n  - arc: {cx: 0, cy: 0, radius: 2, start_deg: -400, end_deg: 400}\n",
     "an arc turns at most 360 degrees"),
    ("profile:\n  - arc: {cx: 0, cy: 0, radius: 1e300, start_deg: 0, end_deg: 90}\n",
     "profile.0.arc.radius: Input should be less than or equal to 100"),
    ("profile:\n  - line: {x0: 0, y0: 0, x1: 1.0e9, y1: 0}\n",
     "profile.0.line.x1: Input should be less than or equal to 200"),
    ("profile:\n  - line: {x0: -150, y0: 0, x1: 150, y1: 0}\n", "a line is at most 200 m long"),
    ("profile:\n  - line: {x0: 0, y0: 0, x1: .nan, y1: 0}\n", "profile.0.line.x1: Input should be a finite"),
    ("circle: 2.75\njoin_tolerance: .inf\n", "join_tolerance: Input should be a finite number"),
])
def test_design_numbers_are_bounded_before_any_vertex_is_made(tmp_path, text, where):
    """Item 9: circle 1e6, an arc to 1e7 degrees, a 1e9 m line allocated billions of vertices;
    inf / 1e300 gave a traceback."""
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as err:
        load_design(_design(tmp_path, text))
    assert where in str(err.value) and "design.yaml" in str(err.value)
    assert time.perf_counter() - t0 < 2


def test_the_curve_builder_refuses_a_design_built_around_the_schema(tmp_path):
    from tunnelclean.geometry.design import MAX_VERTICES, design_curve

    huge = DesignProfile.model_construct(name="huge", centre=(0.0, 0.0), circle=1e7,
                                         profile=None, envelope=None, join_tolerance=0.001,
                                         align=False)
    with pytest.raises(ConfigError, match=f"at most {MAX_VERTICES:,}"):
        design_curve(huge)
    with pytest.raises(ValueError, match="profile: 6,283 m of curve"):    # 10 full turns
        DesignProfile.model_validate({"profile": [
            {"arc": {"cx": 0, "cy": 0, "radius": 100, "start_deg": 0, "end_deg": 360}}] * 10})


def _laughs(levels: int = 9) -> str:
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    lines.append(f"profile: *a{levels - 1}")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("kind, text, why", [
    ("laughs", _laughs(), "more than 50,000 values"),
    ("many aliases", "e: &e {line: {x0: 0, y0: 0, x1: 0, y1: 0}}\nprofile: ["
     + ",".join(["*e"] * 20_000) + "]\n", "more than 100 YAML aliases"),
    ("large", "profile:\n" + "".join("  - line: {x0: 0, y0: 0, x1: 0.001, y1: 0}\n"
                                     for _ in range(100_000)), "larger than 256 KiB"),
    ("too many elements", "profile:\n" + "".join("  - line: {x0: 0, y0: 0, x1: 0, y1: 0}\n"
                                                 for _ in range(1500)),
     "profile: List should have at most 1000 items"),
    ("deep", "profile: " + "[" * 200 + "]" * 200 + "\n", "nested more than 20 deep"),
])
def test_a_design_document_is_bounded_before_it_is_built(tmp_path, kind, text, why):
    """Item 8: a billion-laughs YAML and a 100,000-element profile hung for over 180 s."""
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=why):
        load_design(_design(tmp_path, text))
    assert time.perf_counter() - t0 < 5, kind


SECRET = "hunter2-SECRET-token"


@pytest.mark.parametrize("name, content", [
    ("credentials.yaml", f"user: bob\npassword: {SECRET}\nhost: db.example\nport: 5432\n"),
    ("notes.txt", f"{SECRET} is the key to everything: do not share\n"),
    ("list.yaml", f"- {SECRET}\n- two\n"),
    ("broken.yaml", f"circle: [{SECRET}\n"),
    ("tabbed.yaml", f"circle:\t'{SECRET}'\n\t{SECRET}: 1\n"),
    ("tagged.yaml", f"circle: !!python/object:{SECRET} 1\n"),
    ("alias.yaml", f"circle: *{SECRET}\n"),
    ("typed.yaml", f"circle: {SECRET}\n"),
    ("nested.yaml", f"profile:\n  - arc: {{cx: {SECRET}, cy: 0, radius: 1, start_deg: 0, "
                    "end_deg: 90}\n"),
    ("cloud.laz", None),
])
def test_a_bad_design_file_is_named_without_quoting_its_content(tmp_path, name, content):
    """Item 11: a non-design file given to --design had part of its content quoted."""
    p = tmp_path / name
    if content is None:
        p.write_bytes(b"LASF\x00\x01" + SECRET.encode() + bytes(range(256)) * 4)
    else:
        p.write_text(content)
    with pytest.raises(ConfigError) as err:
        load_design(p)
    msg = str(err.value)
    assert msg.startswith(f"{p}: invalid design profile: "), msg
    assert SECRET not in msg and "hunter2" not in msg, msg


def test_a_typo_in_a_real_design_is_still_named(tmp_path):
    with pytest.raises(ConfigError, match="raduis: Extra inputs are not permitted"):
        load_design(_design(tmp_path, "circle: 2.75\nraduis: 3\n"))


# --- the synthetic generator's plan ----------------------------------------------------------


@pytest.mark.parametrize("override, message", [
    ("resolution=1e-6", "resolution 1e-06 m is outside 0.001 to 0.5 m"),
    ("noise.resolution=1e-7", "resolution 1e-07 m is outside 0.001 to 0.5 m"),
    ("resolution=[0.000001, 0.01]", "resolution 1e-06 m is outside"),
    ("resolution=0.001", "would hold up to about 677,280,000 points"),
    ("length=1e6", "would hold up to about"),
])
def test_synthesize_refuses_an_impossible_plan_before_creating_anything(tmp_path, override,
                                                                         message):
    """Item 13: ``--set resolution=1e-6`` gave a MemoryError and left an empty output folder."""
    out = tmp_path / "synthetic"
    t0 = time.perf_counter()
    r = CliRunner().invoke(app, ["synthesize", "--preset", "demo", "--n", "3", "--out",
                                 str(out), "--set", override])
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output, r.output
    assert not out.exists()
    assert time.perf_counter() - t0 < 10


def test_the_presets_plan_within_the_limit():
    from tunnelclean.synth.batch import MAX_SAMPLE_POINTS, check_plan
    from tunnelclean_schemas.synth import SynthesizeParams, load_preset

    for preset in ("demo", "dpt", "any"):
        params = SynthesizeParams(preset=preset, n=40, out=Path("unused"))
        n = check_plan(params, load_preset(preset), list(range(40)))
        assert 500_000 < n < MAX_SAMPLE_POINTS / 2, preset


# --- engines ---------------------------------------------------------------------------------


@pytest.mark.parametrize("argv", [
    ["denoise", "cloud.laz", "--out", "o"], ["synthesize", "--n", "1", "--out", "o"],
    ["sections", "cloud.laz", "--out", "o"], ["evaluate", "cloud.laz", "--out", "o"],
    ["train", "--data", "d", "--val", "v", "--out", "o"],
])
def test_an_unknown_engine_is_refused(tmp_path, argv):
    """Item 17: ``--engine nosuch`` silently ran the local engine."""
    r = CliRunner().invoke(app, [*argv, "--engine", "nosuch"])
    assert r.exit_code == 2, r.output
    assert "--engine 'nosuch': no such engine; choose local" in r.output, r.output
    assert not (tmp_path / "o").exists()


# --- the local Prefect server's start --------------------------------------------------------

_CHILD = r"""
import http.server, sys, time
work, serve, port = float(sys.argv[1]), sys.argv[2] == "serve", int(sys.argv[3])
t0 = time.process_time()
while time.process_time() - t0 < work:     # CPU work, as migrations are
    pass
if not serve:
    time.sleep(3600)                       # alive, doing nothing: stuck
class H(http.server.BaseHTTPRequestHandler):
    def do_GET(self):
        self.send_response(200); self.end_headers(); self.wfile.write(b"true")
    def log_message(self, *a):
        pass
http.server.HTTPServer(("127.0.0.1", port), H).serve_forever()
"""


def _child(work_s: float, serve: bool):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(work_s),
                             "serve" if serve else "stuck", str(port)])
    return proc, f"http://127.0.0.1:{port}/api"


def _stop(proc):
    proc.kill()
    proc.wait()


def test_the_server_start_waits_while_the_server_makes_progress(tmp_path, monkeypatch):
    """A server busy for longer than the stall window answers in the end: the wait follows its
    progress, not a fixed timeout (a busy machine: "did not answer within 90 s")."""
    from tunnelclean_flows import server

    monkeypatch.setattr(server, "_REPORT_EVERY_S", 0.5)
    proc, url = _child(2.0, serve=True)
    lines = []
    try:
        server._wait(url, proc, 120, tmp_path / "log", stall_s=3.0, notify=lines.append)
    finally:
        _stop(proc)
    assert any(ln.startswith("still starting the Prefect server") for ln in lines), lines


def test_a_stuck_or_slow_server_start_says_what_to_do(tmp_path):
    from tunnelclean_flows.server import ServerStartError, _wait

    proc, url = _child(0.0, serve=False)          # alive, no progress
    t0 = time.perf_counter()
    try:
        with pytest.raises(ServerStartError) as err:
            _wait(url, proc, 120, tmp_path / "log", stall_s=1.0)
    finally:
        _stop(proc)
    assert time.perf_counter() - t0 < 30
    msg = str(err.value)
    for needle in ("made no progress for 1 s", "prefect server start", "PREFECT_API_URL",
                   "TUNNELCLEAN_SERVER_START_TIMEOUT", str(tmp_path / "log")):
        assert needle in msg, msg
    proc, url = _child(3600.0, serve=True)       # busy past the ceiling
    try:
        with pytest.raises(ServerStartError, match="did not answer within 2 s"):
            _wait(url, proc, 2, tmp_path / "log", stall_s=60)
    finally:
        _stop(proc)


def test_the_start_ceiling_comes_from_the_environment(monkeypatch):
    from tunnelclean_flows.server import (DEFAULT_START_TIMEOUT_S, START_TIMEOUT_ENV,
                                          ServerStartError, start_timeout_s)

    monkeypatch.delenv(START_TIMEOUT_ENV, raising=False)
    assert start_timeout_s() == DEFAULT_START_TIMEOUT_S >= 600
    monkeypatch.setenv(START_TIMEOUT_ENV, "1800")
    assert start_timeout_s() == 1800
    monkeypatch.setenv(START_TIMEOUT_ENV, "soon")
    with pytest.raises(ServerStartError, match=START_TIMEOUT_ENV):
        start_timeout_s()


@pytest.mark.slow       # a fresh database under load: one to several minutes on 2 cores
@pytest.mark.server
def test_the_local_server_starts_on_a_loaded_machine(tmp_path, monkeypatch, capsys):
    """Four busy loops beside the test (a load of about 5 on 2 cores, as in the report): the
    server started here on a fresh database still answers, and the start is announced."""
    from prefect.settings import PREFECT_API_URL, PREFECT_HOME, temporary_settings

    from tunnelclean_flows.server import api_server

    home = tmp_path / "prefect-home"
    monkeypatch.setenv("PREFECT_HOME", str(home))
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(4)]
    try:
        t0 = time.perf_counter()
        # no configured server, whichever tests ran before (the session's shared server sets
        # PREFECT_API_URL in the settings, not only in the environment)
        with temporary_settings(updates={PREFECT_HOME: home}, restore_defaults={PREFECT_API_URL}):
            with api_server() as url:
                import urllib.request

                with urllib.request.urlopen(f"{url}/health", timeout=30) as r:
                    assert r.status == 200
        wall = time.perf_counter() - t0
    finally:
        for b in burners:
            _stop(b)
    err = capsys.readouterr().err
    assert "starting the local Prefect server" in err
    assert (home / "prefect.db").exists()
    print(f"\nlocal server start with 4 busy loops: {wall:.0f} s (load {os.getloadavg()[0]:.1f})")


# --- tunnelclean run: quiet ------------------------------------------------------------------


def test_run_hides_prefects_lines_and_failed_task_tracebacks(capfd):
    """Item 18: ``tunnelclean run`` printed Prefect INFO lines and task tracebacks; its
    one-line error says what failed."""
    from tunnelclean_cli.commands import _quiet_flow

    def emit():
        logging.getLogger("prefect.task_runs").info("Finished in state Completed()")
        try:
            raise RuntimeError("deep inside")
        except RuntimeError:
            logging.getLogger("prefect.task_runs").error("Task run failed", exc_info=True)

    logging.getLogger("prefect").setLevel(logging.INFO)
    handler = logging.StreamHandler(sys.stderr)
    logging.getLogger().addHandler(handler)
    try:
        with _quiet_flow(False, None):
            assert os.environ["PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL"] == "CRITICAL"  # workers
            emit()
        quiet = capfd.readouterr().err
        with _quiet_flow(True, None):
            emit()
        loud = capfd.readouterr().err
    finally:
        logging.getLogger().removeHandler(handler)
    assert "Task run failed" not in quiet and "Traceback" not in quiet and "Finished" not in quiet
    assert "Task run failed" in loud and "Traceback" in loud


@pytest.mark.slow       # 15-20 s of flow beside the session's server: in make test-all
@pytest.mark.server
def test_run_of_a_failing_stage_prints_one_error_line(tmp_path, prefect_server):
    """End to end: no Prefect line, no traceback, no exit-time warning; one error line."""
    runs = tmp_path / "runs"
    rec = runs / "t" / "e" / "r1"
    rec.mkdir(parents=True)
    bad = tmp_path / "bad.laz"
    bad.write_bytes(b"\x15>\x00`" + bytes(range(256)) * 20)
    (rec / "run.json").write_text(json.dumps({
        "tunnel": "t", "epoch": "e", "run_id": "r1", "status": "complete",
        "params": {"input": str(bad), "tunnel": "t", "runs": str(runs), "method": "sor",
                   "workers": 1}}))
    r = subprocess.run([sys.executable, "-m", "tunnelclean_cli", "run", "sections", "--from",
                        str(rec)], cwd=REPO, env=dict(os.environ), capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 2, r.stderr[-3000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {bad}: cannot decode"), r.stderr[-3000:]
    assert r.stdout == ""


# --- the stage cache -------------------------------------------------------------------------

DAY = 86400.0


def _entry(root: Path, stage: str, key: str, size: int, age_days: float = 0.0) -> Path:
    from tunnelclean_tasks.cached_stages import COMPLETE, _Building

    b = _Building(str(root / stage / key))
    with b as d:
        (d / "data.bin").write_bytes(b"\x01" * size)
    if age_days:
        t = time.time() - age_days * DAY
        os.utime(b.final / COMPLETE, (t, t))
    return b.final


@pytest.fixture
def cache(tmp_path):
    """A runs folder whose cache holds: an old inference entry, an old outputs entry a run
    folder hard-links, a fresh tile entry, a damaged entry and a dead process's build."""
    runs = tmp_path / "runs"
    root = runs / ".cache"
    e = {"old": _entry(root, "inference", "inference-aaa", 3_000_000, age_days=10),
         "linked": _entry(root, "outputs", "outputs-bbb", 2_000_000, age_days=20),
         "fresh": _entry(root, "tile", "tile-ccc", 1_000_000),
         "damaged": _entry(root, "voxel", "voxel-ddd", 500_000, age_days=1)}
    run = runs / "t" / "e" / "r1"
    run.mkdir(parents=True)
    os.link(e["linked"] / "data.bin", run / "t.clean.laz")
    (run / "run.json").write_text(json.dumps({"status": "complete"}))
    (e["damaged"] / "data.bin").unlink()
    from tunnelclean_tasks.cached_stages import _host

    e["abandoned"] = root / "merge" / f".merge-eee.tmp-{_host()}-999999999-0123abcd"
    e["abandoned"].mkdir(parents=True)
    (e["abandoned"] / "part.bin").write_bytes(b"\x00" * 100)
    return runs, root, e


def test_cache_info_says_what_the_cache_holds(cache):
    runs, root, e = cache
    r = CliRunner().invoke(app, ["cache", "info", "--runs", str(runs), "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.output)
    assert info["root"] == str(root) and info["entries"] == 5
    assert info["by_stage"] == {"tile": 1, "voxel": 1, "inference": 1, "merge": 1, "outputs": 1}
    # the files, and each entry's small file record (.complete)
    assert 6_000_100 < info["bytes"] < 6_004_000 and info["linked_bytes"] == 2_000_000
    assert info["damaged"] == 1 and info["abandoned"] == 1
    r = CliRunner().invoke(app, ["cache", "info", "--runs", str(runs)])
    assert "0.01 GB in 5 entries" in r.output and "tunnelclean cache prune" in r.output
    from tunnelclean_tasks.cached_stages import cache_note

    assert cache_note(root, runs).startswith(f"stage cache: {root} (0.01 GB in 5 entries, ")


def _left(root: Path) -> set[str]:
    return {p.name for p in root.glob("*/*")}


def test_cache_prune_never_removes_what_a_run_folder_links(cache):
    runs, root, e = cache
    invoke = CliRunner().invoke
    everything = _left(root)
    r = invoke(app, ["cache", "prune", "--runs", str(runs), "--max-gb", "0", "--dry-run"])
    assert r.exit_code == 0 and _left(root) == everything, r.output
    assert str(e["old"]) in r.output and str(e["linked"]) not in r.output
    # no limit: only what can never be reused
    r = invoke(app, ["cache", "prune", "--runs", str(runs)])
    assert r.exit_code == 0, r.output
    assert _left(root) == {"inference-aaa", "outputs-bbb", "tile-ccc"}
    # by age: the old entry goes, the linked one (older still) and the fresh one stay
    r = invoke(app, ["cache", "prune", "--runs", str(runs), "--older-than", "5"])
    assert r.exit_code == 0 and _left(root) == {"outputs-bbb", "tile-ccc"}, r.output
    assert "removed 1 entries (0.00 GB)" in r.output and "1 linked from run folders" in r.output
    # by size: down to nothing, still keeping the run's files and what a run may be reading
    r = invoke(app, ["cache", "prune", "--runs", str(runs), "--max-gb", "0"])
    assert _left(root) == {"outputs-bbb", "tile-ccc"}, r.output
    r = invoke(app, ["cache", "prune", "--runs", str(runs), "--max-gb", "0", "--keep-recent", "0"])
    assert _left(root) == {"outputs-bbb"}, r.output
    assert (runs / "t" / "e" / "r1" / "t.clean.laz").read_bytes() == b"\x01" * 2_000_000
    r = invoke(app, ["cache", "prune", "--runs", str(runs), "--max-gb", "-1"])
    assert r.exit_code == 2 and "--max-gb -1" in r.output


def test_cache_prune_removes_the_least_recently_used_first(tmp_path):
    from tunnelclean_tasks.cached_stages import damage, prune_cache

    root = tmp_path / "out.cache"
    a = _entry(root, "inference", "inference-a", 1_000_000, age_days=3)
    b = _entry(root, "inference", "inference-b", 1_000_000, age_days=2)
    c = _entry(root, "inference", "inference-c", 1_000_000, age_days=1)
    assert damage(a) is None                       # a run reused a: its last use is now
    res = prune_cache(root, max_bytes=1_500_000, keep_recent_s=0)
    assert res["removed_paths"] == [str(b), str(c)]
    assert 1_000_000 < res["bytes_left"] < 1_001_000
    assert a.is_dir()


def test_the_cache_is_bounded_after_each_flow_run(tmp_path, monkeypatch):
    """$TUNNELCLEAN_CACHE_MAX_GB (default 50) holds the cache to its size after a run, least
    recently used first, never what the last hour used; `none` lifts it; nonsense is one
    error; the end-of-run line says the limit."""
    from tunnelclean.errors import ConfigError
    from tunnelclean_tasks.cached_stages import (CACHE_MAX_ENV, DEFAULT_CACHE_MAX_GB, bound_cache,
                                                 cache_limit_bytes, cache_note)

    root = tmp_path / "runs" / ".cache"
    old = _entry(root, "inference", "inference-old", 1_000_000, age_days=3)
    mid = _entry(root, "inference", "inference-mid", 1_000_000, age_days=2)
    now = _entry(root, "inference", "inference-now", 1_000_000)        # the run that just ended
    monkeypatch.delenv(CACHE_MAX_ENV, raising=False)
    assert cache_limit_bytes() == DEFAULT_CACHE_MAX_GB * 1e9
    assert bound_cache(root)["removed"] == 0 and "kept under 50 GB" in cache_note(root)
    monkeypatch.setenv(CACHE_MAX_ENV, "0.0015")
    res = bound_cache(root)
    assert res["removed_paths"] == [str(old), str(mid)] and now.is_dir()
    assert "kept under 0.0015 GB" in cache_note(root)
    monkeypatch.setenv(CACHE_MAX_ENV, "none")
    assert bound_cache(root) is None and "no size limit" in cache_note(root)
    for bad in ("-1", "lots", "inf"):
        monkeypatch.setenv(CACHE_MAX_ENV, bad)
        with pytest.raises(ConfigError, match=CACHE_MAX_ENV):
            bound_cache(root)
    # on the command line: one line, exit 2, before any server starts or output is written
    scan = tmp_path / "s.xyz"
    scan.write_text("0 0 0\n")
    r = CliRunner().invoke(app, ["inspect", str(scan), "--runs", str(tmp_path / "r")])
    assert r.exit_code == 2 and CACHE_MAX_ENV in r.output and not (tmp_path / "r").exists()
    assert len(r.output.strip().splitlines()) == 1, r.output


def test_the_denoise_flows_cache_is_found_beside_its_output_folder(tmp_path):
    from tunnelclean.denoise.runners import flow_cache_dir
    from tunnelclean_tasks.cached_stages import find_cache

    out = tmp_path / "cleaned"
    _entry(flow_cache_dir(out), "tile", "tile-x", 10)
    assert find_cache(out) == flow_cache_dir(out)
    assert find_cache(flow_cache_dir(out)) == flow_cache_dir(out)
    with pytest.raises(TunnelcleanError, match="holds no stage cache"):
        find_cache(tmp_path / "elsewhere")
