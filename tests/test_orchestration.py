"""Orchestration against real components: a Prefect server, the inspect flow's cache and resume,
re-running one stage, prefect.yaml deployed and run by a process worker, an event trigger, and an
external Dask cluster of separate processes."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import laspy
import pytest

from conftest import REPO, free_port

pytestmark = pytest.mark.server


def _inspect(small_tunnel, tiny_model, runs, **kw):
    from tunnelclean_flows.inspection import run_inspect
    from tunnelclean_schemas.inspect import InspectParams

    base = dict(input=small_tunnel, tunnel="t1", epoch="2026-01", runs=runs, model=str(tiny_model),
                tile_length=8.0, section_spacing=1.0, workers=1)
    base.update(kw)
    return run_inspect(InspectParams(**base))


def _mtimes(root: Path, stage: str) -> dict:
    return {p.name: p.stat().st_mtime_ns for p in (root / ".cache" / stage).iterdir()
            if not p.name.startswith(".")}


@pytest.mark.slow       # about 85 s: three inspect flows; in make test-all and CI
def test_inspect_caches_inference_and_reruns_only_sections(small_tunnel, tiny_model, tmp_path,
                                                           prefect_server):
    runs = tmp_path / "runs"
    t0 = time.perf_counter()
    a = _inspect(small_tunnel, tiny_model, runs)
    first_s = time.perf_counter() - t0
    inf = _mtimes(runs, "inference")
    assert len(inf) == 4
    t0 = time.perf_counter()
    b = _inspect(small_tunnel, tiny_model, runs, section_spacing=0.5)
    second_s = time.perf_counter() - t0
    assert _mtimes(runs, "inference") == inf                 # inference served from the cache
    assert a["run_dir"] != b["run_dir"]                       # each run has its own folder
    ra = json.loads((Path(a["run_dir"]) / "run.json").read_text())
    rb = json.loads((Path(b["run_dir"]) / "run.json").read_text())
    for k in ("axis", "tile", "merge", "outputs"):
        assert ra["stage_keys"][k] == rb["stage_keys"][k]
    assert ra["stage_keys"]["sections"] != rb["stage_keys"]["sections"]
    import pyarrow.parquet as pq

    na = len(pq.read_table(Path(a["run_dir"]) / "sections.parquet"))
    nb = len(pq.read_table(Path(b["run_dir"]) / "sections.parquet"))
    assert nb > 1.6 * na
    for name in ("report.md", "run.json"):
        assert (Path(b["run_dir"]) / name).exists()
    labelled = next(Path(b["run_dir"]).glob("*.labelled.laz"))
    assert laspy.read(labelled).header.point_count > 0
    # the second epoch compares with the first: same scan, no alert
    c = _inspect(small_tunnel, tiny_model, runs, epoch="2026-02")
    assert c["comparison"]["alerts"] == 0 and c["comparison"]["previous_epoch"] == "2026-01"
    print(f"\ninspect: first run {first_s:.1f} s, spacing-only re-run {second_s:.1f} s")
    # --refresh forces a stage even when cached
    _inspect(small_tunnel, tiny_model, runs, refresh=["inference"])
    assert all(v != inf[k] for k, v in _mtimes(runs, "inference").items() if k in inf)


def test_run_one_stage_from_an_earlier_run(small_tunnel, tiny_model, tmp_path, prefect_server):
    from typer.testing import CliRunner

    from tunnelclean_cli import app

    runs = tmp_path / "runs"
    a = _inspect(small_tunnel, tiny_model, runs)
    inf = _mtimes(runs, "inference")
    r = CliRunner().invoke(app, ["run", "sections", "--from", a["run_dir"], "--set",
                                 "section_spacing=2.0"])
    assert r.exit_code == 0, r.output
    new = json.loads(r.output[r.output.index("{"):])
    assert new["run_dir"] != a["run_dir"] and _mtimes(runs, "inference") == inf
    rec = json.loads((Path(new["run_dir"]) / "run.json").read_text())
    assert rec["params"]["section_spacing"] == 2.0 and "sections" in rec["params"]["refresh"]


@pytest.mark.slow       # about 55 s: a flow killed and resumed; in make test-all and CI
def test_killed_run_resumes_from_finished_tasks(small_tunnel, tiny_model, tmp_path, prefect_server):
    ref = _inspect(small_tunnel, tiny_model, tmp_path / "ref")
    runs = tmp_path / "runs"
    cmd = [sys.executable, "-m", "tunnelclean_cli", "inspect", str(small_tunnel), "--tunnel", "t1",
           "--epoch", "2026-01", "--runs", str(runs), "--model", str(tiny_model),
           "--tile-length", "8", "--workers", "1"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=dict(os.environ), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    inf_dir = runs / ".cache" / "inference"
    deadline = time.time() + 300
    while time.time() < deadline:
        done = [p for p in inf_dir.glob("inference-*") if (p / ".complete").exists()] \
            if inf_dir.exists() else []
        if done:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)          # killed mid-inference
    proc.wait()
    assert done, "the run never finished a tile"
    survived = _mtimes(runs, "inference")
    assert 1 <= len(survived) < 4
    res = _inspect(small_tunnel, tiny_model, runs)
    after = _mtimes(runs, "inference")
    assert all(after[k] == v for k, v in survived.items())     # finished tiles were not redone
    a = laspy.read(next(Path(ref["run_dir"]).glob("*.labelled.laz")))
    b = laspy.read(next(Path(res["run_dir"]).glob("*.labelled.laz")))
    assert a.points.array.tobytes() == b.points.array.tobytes()


def _prefect(*args, env, timeout=180):
    return subprocess.run([sys.executable, "-m", "prefect", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow       # about 50 s: deploy, a worker, a triggered run; in make test-all and CI
def test_prefect_yaml_deploys_and_a_worker_runs_it(small_tunnel, tiny_model, tmp_path,
                                                   prefect_server):
    env = dict(os.environ, TUNNELCLEAN_HOME=str(REPO), PREFECT_API_URL=prefect_server)
    r = _prefect("work-pool", "create", "tunnelclean", "--type", "process", env=env)
    assert r.returncode == 0 or "already exists" in (r.stdout + r.stderr), r.stderr
    r = _prefect("deploy", "--all", "--no-prompt", env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = tmp_path / "deployed"
    params = {"params": {"input": str(small_tunnel), "out": str(out), "model": str(tiny_model),
                         "overwrite": True}}
    r = _prefect("deployment", "run", "denoise/denoise", "--params", json.dumps(params), env=env)
    assert r.returncode == 0, r.stderr
    r = _prefect("worker", "start", "--pool", "tunnelclean", "--run-once", env=env, timeout=400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert (out / "summary.json").exists(), r.stdout[-4000:] + r.stderr[-4000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["points"] == laspy.read(small_tunnel).header.point_count

    import asyncio

    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import DeploymentFilter, DeploymentFilterName

    async def states(name):
        async with get_client() as c:
            runs = await c.read_flow_runs(deployment_filter=DeploymentFilter(
                name=DeploymentFilterName(any_=[name])))
            return [fr.state.type.value for fr in runs], runs

    st, _ = asyncio.run(states("denoise"))
    assert "COMPLETED" in st
    # the schedules made future runs of the monthly inspections
    st, runs = asyncio.run(states("inspect-metro-line-2"))
    assert runs and all(s == "SCHEDULED" for s in st)
    # a new scan event triggers the inspect-on-arrival deployment with templated parameters
    from prefect.events import emit_event

    emit_event(event="tunnelclean.scan.arrived",
               resource={"prefect.resource.id": "tunnelclean.scan.x", "tunnelclean.path": "/data/x.laz",
                         "tunnelclean.tunnel": "line-9"})
    for _ in range(60):
        st, runs = asyncio.run(states("inspect-on-arrival"))
        if runs:
            break
        time.sleep(0.5)
    assert runs, "the event trigger created no run"
    assert runs[0].parameters["params"]["input"] == "/data/x.laz"
    assert runs[0].parameters["params"]["tunnel"] == "line-9"


@pytest.fixture
def dask_cluster(tmp_path):
    port = free_port()
    env = dict(os.environ)
    sched = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host",
                              "127.0.0.1", "--port", str(port), "--no-dashboard"], env=env,
                             cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    addr = f"tcp://127.0.0.1:{port}"
    time.sleep(1.0)
    work = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", addr, "--host",
                             "127.0.0.1", "--nworkers", "2", "--nthreads", "1", "--no-dashboard"],
                            env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    from distributed import Client

    with Client(addr, timeout=60) as c:
        c.wait_for_workers(2, timeout=60)
    yield addr
    for p in (work, sched):
        p.terminate()
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()


@pytest.mark.slow       # about 45 s, a second Dask check (the default set runs inspect flows on Dask): CI
def test_external_dask_cluster_gives_the_serial_results(small_tunnel, tiny_model, tmp_path,
                                                        prefect_server, dask_cluster):
    from tunnelclean_flows.denoise import run_denoise
    from tunnelclean_flows.synthesize import run_synthesize
    from tunnelclean_schemas.denoise import DenoiseParams
    from tunnelclean_schemas.synth import SynthesizeParams
    from tunnelclean.denoise import denoise
    from tunnelclean.synth.batch import synthesize_local

    ov = {"length": 4.0, "resolution": 0.05}
    s1 = synthesize_local(SynthesizeParams(preset="wuxi", n=3, out=tmp_path / "serial", seed=8,
                                           workers=1, overrides=ov))
    s2 = run_synthesize(SynthesizeParams(preset="wuxi", n=3, out=tmp_path / "dask", seed=8,
                                         overrides=ov, dask_address=dask_cluster))
    assert s1["dataset_hash"] == s2["dataset_hash"]
    a = denoise(DenoiseParams(input=small_tunnel, out=tmp_path / "d1", model=str(tiny_model),
                              tile_length=8.0))
    b = run_denoise(DenoiseParams(input=small_tunnel, out=tmp_path / "d2", model=str(tiny_model),
                                  tile_length=8.0, dask_address=dask_cluster))
    la = laspy.read(tmp_path / "d1" / a["outputs"]["labelled"])
    lb = laspy.read(tmp_path / "d2" / b["outputs"]["labelled"])
    assert la.points.array.tobytes() == lb.points.array.tobytes()


def test_inbox_watcher_announces_each_new_scan_once(tmp_path, prefect_server):
    from tunnelclean_flows.watch import watch_inbox
    from tunnelclean_schemas.inspect import WatchParams

    inbox = tmp_path / "inbox"
    inbox.mkdir()
    (inbox / "scan1.laz").write_bytes(b"x")
    (inbox / "notes.txt").write_text("ignored")
    p = WatchParams(inbox=inbox, tunnel="line-2", min_age_s=0)
    assert [Path(f).name for f in watch_inbox(p)] == ["scan1.laz"]
    assert watch_inbox(p) == []                       # remembered
    (inbox / "scan2.laz").write_bytes(b"y")
    assert [Path(f).name for f in watch_inbox(p)] == ["scan2.laz"]
    # an inbox that does not exist yet (a fresh deployment): nothing announced, no crash
    assert watch_inbox(WatchParams(inbox=tmp_path / "not-yet", tunnel="line-2")) == []
