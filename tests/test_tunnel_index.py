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
