"""Ctrl-C reaches every process of the command's group; only the command itself acts on it.

A terminal sends SIGINT to the whole foreground group. The local Prefect server runs in its own
session (it must still answer while the interrupted run reports its end: before, it died with
the run, whose last API calls failed into a 500-line traceback and a hang); process-pool and
Dask workers ignore it (before, each printed its own traceback), and an interrupted pool stops
its queued work instead of running it all first (inspect's sections took 63 s to stop)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tunnelclean.processes import spawn_pool, stopped_on_error


def _handler() -> int:
    return int(signal.getsignal(signal.SIGINT))


def _slow_job(marker: str) -> str:
    time.sleep(0.3)
    Path(marker).write_text("ran")
    return marker


def test_pool_workers_leave_ctrl_c_to_the_command():
    with spawn_pool(1) as pool:
        assert pool.submit(_handler).result() == int(signal.SIG_IGN)


def test_an_interrupted_pool_drops_its_queued_work(tmp_path):
    markers = [str(tmp_path / f"m{k}") for k in range(24)]
    with pytest.raises(KeyboardInterrupt):
        with stopped_on_error(spawn_pool(2)) as pool:
            jobs = [pool.submit(_slow_job, m) for m in markers]
            jobs[0].result()
            raise KeyboardInterrupt
    time.sleep(1.0)                 # anything still running would finish in 0.3 s
    ran = sum(Path(m).exists() for m in markers)
    assert 1 <= ran <= 6, ran       # a pool's own exit would have run all 24


def test_dask_workers_of_a_local_cluster_ignore_ctrl_c():
    from distributed import Client, LocalCluster

    from tunnelclean_flows.runners import local_cluster_kwargs

    kw = local_cluster_kwargs(1)
    assert "tunnelclean.processes" in kw["preload"]
    with LocalCluster(**kw) as cluster, Client(cluster) as client:
        handlers = client.run(_handler)
    assert set(handlers.values()) == {int(signal.SIG_IGN)}


def test_the_prefect_server_runs_in_a_session_of_its_own():
    from tunnelclean_flows.server import spawn_server

    p = spawn_server([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert os.getsid(p.pid) != os.getsid(0)
        assert os.getpgid(p.pid) != os.getpgid(0)     # a Ctrl-C to ours does not reach it
    finally:
        p.kill()
        p.wait()


@pytest.mark.slow           # about 40 s: an inspection interrupted in its sections
def test_ctrl_c_in_inspects_sections_is_one_line_and_quick(small_tunnel, tiny_model, tmp_path):
    """SIGINT to the command's whole process group (a terminal's Ctrl-C) while the sections of
    an inspection are fitted: exit 130, one "interrupted" line and no traceback, no process of
    the group left, the record says interrupted."""
    import json

    runs = tmp_path / "runs"
    exe = Path(sys.executable).with_name("tunnelclean")
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    env["TUNNELCLEAN_FIT_WORKERS"] = "2"
    p = subprocess.Popen(
        [str(exe), "inspect", str(small_tunnel), "--tunnel", "t", "--epoch", "e", "--runs",
         str(runs), "--model", str(tiny_model), "--fit", "arcs", "--section-spacing", "0.25",
         "--workers", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines = []
    for line in p.stderr:               # wait until the fits run
        lines.append(line)
        if "stations fitted" in line or "sections ..." in line:
            break
    time.sleep(2.0)
    os.killpg(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=120)
    err = "".join(lines) + err
    assert p.returncode == 130, err[-3000:]
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("interrupted")
    deadline = time.time() + 15          # the pool's resource tracker ends just after it
    while True:
        left = subprocess.run(["pgrep", "-g", str(p.pid)], capture_output=True, text=True)
        if not left.stdout.split() or time.time() > deadline:
            break
        time.sleep(0.2)
    assert not left.stdout.split(), subprocess.run(["ps", "-o", "pid,args", "-g", str(p.pid)],
                                                   capture_output=True, text=True).stdout
    rec = json.loads(next(runs.glob("t/e/*/run.json")).read_text())
    assert rec["status"] == "failed" and rec["error"].startswith("interrupted")
