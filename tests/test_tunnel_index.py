"""The tunnel's index page when runs finish at once."""
from __future__ import annotations

import json


def test_two_runs_finishing_at_once_both_reach_the_index(tmp_path, monkeypatch):
    """Run A lists the runs, then run B completes and rebuilds the index while A is still
    writing: A must not overwrite B's page with its older listing."""
    import threading
    import time

    import tunnelclean.report.html as h

    tunnel = tmp_path / "runs" / "t1"

    def complete(epoch, run_id):
        d = tunnel / epoch / run_id
        d.mkdir(parents=True)
        (d / "run.json").write_text(json.dumps({"status": "complete", "epoch": epoch,
                                                "run_id": run_id, "points": 10}))

    complete("2026-01", "run-a")
    real_runs_of = h._runs_of
    listed = threading.Event()

    def slow_runs_of(base):
        out = real_runs_of(base)
        if threading.current_thread().name == "A":
            listed.set()
            time.sleep(0.5)            # B completes and asks for the index meanwhile
        return out

    monkeypatch.setattr(h, "_runs_of", slow_runs_of)
    a = threading.Thread(target=h.write_tunnel_index, args=(tunnel,), name="A")
    a.start()
    assert listed.wait(10)
    complete("2026-06", "run-b")
    b = threading.Thread(target=h.write_tunnel_index, args=(tunnel,), name="B")
    b.start()
    a.join(10)
    b.join(10)
    page = (tunnel / "index.html").read_text()
    assert "run-a" in page and "run-b" in page


def test_a_killed_run_is_marked_interrupted_not_left_running(tmp_path):
    """A run whose process died (SIGKILL, a stopped worker) left run.json at "running": the next
    index lists it as failed, "interrupted", and rewrites its record; a run whose process lives,
    or that runs on another machine, is left as it is."""
    import os
    import socket
    import subprocess
    import sys

    from tunnelclean.report.html import write_tunnel_index

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()                                   # a pid that no longer runs
    tunnel = tmp_path / "runs" / "t1"
    cases = {"killed": (gone.pid, socket.gethostname()), "alive": (os.getpid(), socket.gethostname()),
             "elsewhere": (gone.pid, "another-host")}
    for name, (pid, host) in cases.items():
        d = tunnel / "2026-01" / name
        d.mkdir(parents=True)
        (d / "run.json").write_text(json.dumps({"status": "running", "epoch": "2026-01",
                                                "run_id": name, "pid": pid, "host": host}))
    page = write_tunnel_index(tunnel).read_text()
    rec = {n: json.loads((tunnel / "2026-01" / n / "run.json").read_text()) for n in cases}
    assert rec["killed"]["status"] == "failed" and "interrupted" in rec["killed"]["error"]
    assert rec["alive"]["status"] == rec["elsewhere"]["status"] == "running"
    assert "killed" in page and "interrupted" in page
    assert "alive" not in page and "elsewhere" not in page
