"""Re-running an inspection with only the section spacing changed: the cached stages (axis,
tiles, voxels, inference, merge, outputs) are reused and only the sections are recomputed.

    .venv/bin/python benchmarks/bench_inspect.py [CLOUD] [--model wuxi]

Needs a Prefect API: starts a local server on a free port unless PREFECT_API_URL is set.
Default cloud: ../shared/data/real/moshnet-1-1.laz, else a synthetic 60 m tunnel.
"""
from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

os.environ.setdefault("DO_NOT_TRACK", "1")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")


def _server(home: Path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, PREFECT_HOME=str(home))
    proc = subprocess.Popen([sys.executable, "-m", "prefect", "server", "start", "--host",
                             "127.0.0.1", "--port", str(port), "--no-ui"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}/api"
    for _ in range(240):
        try:
            urllib.request.urlopen(f"{url}/health", timeout=2)
            return proc, url
        except OSError:
            time.sleep(0.5)
    raise RuntimeError("prefect server did not start")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("cloud", nargs="?", type=Path)
    ap.add_argument("--model", default="wuxi")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="tunnelclean-bench-inspect-"))
    os.environ["PREFECT_HOME"] = str(work / "prefect")
    os.environ["PREFECT_RESULTS_LOCAL_STORAGE_PATH"] = str(work / "results")
    proc = None
    if "PREFECT_API_URL" not in os.environ:
        proc, url = _server(work / "prefect")
        os.environ["PREFECT_API_URL"] = url
    cloud = args.cloud
    if cloud is None:
        real = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "moshnet-1-1.laz"
        if real.exists():
            cloud = real
        else:
            from tunnelclean_schemas.synth import SynthesizeParams
            from tunnelclean.synth.batch import synthesize_local

            m = synthesize_local(SynthesizeParams(preset="demo", n=1, out=work / "scan", workers=1))
            cloud = work / "scan" / m["samples"][0]["laz"]
    from tunnelclean_flows.inspection import run_inspect
    from tunnelclean_schemas.inspect import InspectParams

    rows = []
    try:
        for label, spacing in (("first run", 1.0), ("section spacing 1.0 -> 0.5 m", 0.5)):
            t0 = time.perf_counter()
            r = run_inspect(InspectParams(input=cloud, tunnel="bench", epoch="e1", runs=work / "runs",
                                          model=args.model, section_spacing=spacing))
            rows.append((label, time.perf_counter() - t0, r["timings_s"]))
    finally:
        if proc:
            proc.terminate()
    print(f"cloud: {cloud} ({r['points']:,} points), model {args.model}")
    print("| inspect run | wall (s) | denoise stages (s) | sections (s) |")
    print("|---|---:|---:|---:|")
    for label, wall, t in rows:
        print(f"| {label} | {wall:.1f} | {t['denoise']:.1f} | {t['sections']:.1f} |")


if __name__ == "__main__":
    main()
