"""Shared fixtures: an isolated Prefect home, one real Prefect server per session, small
synthetic clouds, and the real scans from ../shared (skipped where absent)."""
from __future__ import annotations

import atexit
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

# Prefect reads its settings at import: isolate them before anything imports prefect.
_SESSION_TMP = Path(tempfile.mkdtemp(prefix="tunnelclean-tests-"))
atexit.register(shutil.rmtree, _SESSION_TMP, True)
os.environ["PREFECT_HOME"] = str(_SESSION_TMP / "prefect-home")
os.environ["PREFECT_RESULTS_LOCAL_STORAGE_PATH"] = str(_SESSION_TMP / "prefect-results")
os.environ["DO_NOT_TRACK"] = "1"
os.environ["PREFECT_SERVER_ANALYTICS_ENABLED"] = "false"
os.environ["PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS"] = "120"
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
os.environ.pop("PREFECT_API_URL", None)
# one intra-op thread per process: tests run beside Dask workers and subprocesses on few cores,
# where oversubscribed torch thread pools slow every operation down many times
os.environ["OMP_NUM_THREADS"] = "1"
os.environ.pop("PREFECT_PROFILES_PATH", None)

REPO = Path(__file__).resolve().parent.parent
REAL = REPO.parent / "shared" / "data" / "real"


def nested(base: dict, **kw) -> dict:
    """``base`` with overrides given as ``a__b__c=value`` (nested keys)."""
    for k, v in kw.items():
        node = base
        parts = k.split("__")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return base


def tiny_train_val(root: Path, length: float, resolution: float, seed: int) -> Path:
    """Two small wuxi training tunnels (seed ``seed``) and one validation tunnel (``seed`` + 1)
    under ``root/train`` and ``root/val``, uniform density: data for the training tests."""
    from tunnelclean.synth.batch import synthesize_local
    from tunnelclean_schemas.synth import SynthesizeParams

    ov = {"length": length, "resolution": resolution, "density.mode": "uniform"}
    for name, n, sd in (("train", 2, seed), ("val", 1, seed + 1)):
        synthesize_local(SynthesizeParams(preset="wuxi", n=n, out=root / name, seed=sd,
                                          workers=1, overrides=ov))
    return root


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, timeout: float, proc: subprocess.Popen | None = None) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before {url} answered")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.5)
    raise TimeoutError(f"{url} did not answer within {timeout:.0f} s")


@pytest.fixture(scope="session")
def session_tmp() -> Path:
    return _SESSION_TMP


@pytest.fixture(scope="session")
def prefect_server(session_tmp):
    """A real Prefect API server on loopback (SQLite), shared by the whole test session."""
    port = free_port()
    log = open(session_tmp / "prefect-server.log", "w")
    env = dict(os.environ)
    from tunnelclean_flows.server import spawn_tied

    # tied to this process: a killed test run leaves no server behind
    proc = spawn_tied(
        [sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1",
         "--port", str(port), "--no-ui"],
        stdout=log, stderr=subprocess.STDOUT, env=env, cwd=str(session_tmp))
    url = f"http://127.0.0.1:{port}/api"
    try:
        wait_http(f"{url}/health", 180, proc)
    except Exception:
        proc.kill()
        log.close()
        raise
    os.environ["PREFECT_API_URL"] = url
    from prefect.settings import PREFECT_API_URL, temporary_settings

    with temporary_settings(updates={PREFECT_API_URL: url}):
        yield url
    os.environ.pop("PREFECT_API_URL", None)
    proc.terminate()
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()
    log.close()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def real_dir() -> Path:
    if not REAL.is_dir():
        pytest.skip(f"real scans not available ({REAL} is absent)")
    return REAL


@pytest.fixture(scope="session")
def small_config():
    """A 6 m metro-like tunnel at 3 cm: every generator feature on, fast to build."""
    from tunnelclean_schemas.synth import SynthParams

    return SynthParams.model_validate({
        "name": "small", "scheme": "full", "length": 6.0, "resolution": 0.03, "roughness": 0.002,
        "profile": {"kind": "circle", "radius": 2.75, "pavement_z": -2.0},
        "cavities": {"ratio_lining": 0.2, "ratio_pavement": 0.1, "max_radius": 0.6},
        "noise": {"edge_fraction": 0.2, "stray_ratio": 0.001},
        "joints": {"enabled": True, "ring_width": 1.5},
        "ancillary": {"track": {"enabled": True}, "walkway": {"enabled": True},
                      "cables": {"enabled": True}, "pipes": {"enabled": True},
                      "fixtures": {"enabled": True}},
    })


TINY_MODEL = dict(dims=[8, 16], ratios=[4, 4], dim_features=4, k=8, num_points=1024)


@pytest.fixture(scope="session")
def tiny_model(session_tmp):
    """A small wuxi-scheme network trained for a few steps on synthetic tiles (about 15 s): fast
    enough for pipeline mechanics, good enough to predict both classes."""
    import torch

    from tunnelclean_schemas.synth import SynthesizeParams
    from tunnelclean_schemas.train import TrainParams
    from tunnelclean.model.train import train
    from tunnelclean.synth.batch import synthesize_local

    root = session_tmp / "tiny-model"
    ov = {"length": 8.0, "resolution": 0.04, "density.mode": "uniform"}
    synthesize_local(SynthesizeParams(preset="wuxi", n=2, out=root / "train", seed=11, workers=1,
                                      overrides=ov))
    synthesize_local(SynthesizeParams(preset="wuxi", n=1, out=root / "val", seed=12, workers=1,
                                      overrides=ov))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train(TrainParams(data=[root / "train"], val=[root / "val"], out=root / "model",
                          model=TINY_MODEL, epochs=3, steps_per_epoch=10, batch_size=2, voxel=0.08,
                          loader_workers=0, seed=1, threads=1))
    finally:
        torch.set_num_threads(threads)
    return root / "model"


@pytest.fixture(scope="session")
def small_tunnel(session_tmp):
    """A 30 m curved metro tunnel (LAZ, about 0.3 M points) with known truth, georeferenced."""
    from tunnelclean_schemas.synth import SynthesizeParams
    from tunnelclean.synth.batch import synthesize_local

    out = session_tmp / "small-tunnel"
    ov = {"length": 30.0, "resolution": 0.04, "alignment.horizontal_radius": 300.0,
          "pose.offset": [512000.0, 5402000.0, 200.0], "density.mode": "uniform"}
    m = synthesize_local(SynthesizeParams(preset="wuxi", n=1, out=out, seed=5, workers=1,
                                          overrides=ov))
    return out / m["samples"][0]["laz"]


@pytest.fixture(scope="session")
def tube_cloud():
    """A straight 8 m tube (r 2.75 m, 24,000 points, 3 % stray points inside), georeferenced,
    with intensity and colour: a tunnel the filters clean in well under a second."""
    from tunnelclean.io import PointCloud

    rng = np.random.default_rng(3)
    n = 24_000
    s = rng.uniform(0, 8, n)
    th = rng.uniform(-0.9 * np.pi, 0.9 * np.pi, n)
    r = 2.75 + rng.normal(0, 0.003, n)
    stray = rng.random(n) < 0.03
    r[stray] = rng.uniform(0.5, 2.4, stray.sum())
    xyz = np.c_[s, r * np.cos(th), r * np.sin(th)] + [512000.0, 5402000.0, 200.0]
    attrs = {"intensity": rng.integers(0, 4000, n).astype(np.uint16),
             **{c: rng.integers(0, 256, n).astype(np.uint16) for c in ("red", "green", "blue")}}
    return PointCloud(xyz=xyz, attributes=attrs)
