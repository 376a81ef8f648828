"""The Prefect API server of a CLI run of a flow.

Without ``PREFECT_API_URL`` Prefect starts a temporary server in each process that runs a flow,
the CLI's and every Dask worker's, and a killed CLI (SIGKILL, or SIGTERM, which skips Python's
exit handlers) leaves them running. :func:`api_server` starts one server instead, tied to the
CLI: on Linux the kernel sends it SIGTERM when the CLI process dies, however it dies (elsewhere
it is stopped on exit only). The flow and its Dask workers share it through ``PREFECT_API_URL``.
"""
from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

from tunnelclean.errors import TunnelcleanError

__all__ = ["api_server", "spawn_tied", "ServerStartError"]

_PR_SET_PDEATHSIG = 1


class ServerStartError(TunnelcleanError):
    """The Prefect server a CLI run started did not answer."""


def _parent_death_signal():
    """A ``preexec_fn`` giving the child SIGTERM when this process dies (Linux), or None."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    prctl = libc.prctl
    parent = os.getpid()

    def tie():
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent:        # the parent died before the tie was made
            os._exit(1)

    return tie


def spawn_tied(args: list[str], **kw) -> subprocess.Popen:
    """``subprocess.Popen(args)`` for a helper that must not outlive this process (Linux: the
    kernel's parent-death signal; the caller must spawn it from the thread that lives longest,
    the main thread)."""
    return subprocess.Popen(args, preexec_fn=_parent_death_signal(), **kw)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _configured_url() -> str | None:
    if os.environ.get("PREFECT_API_URL"):
        return os.environ["PREFECT_API_URL"]
    from prefect.settings import PREFECT_API_URL

    return PREFECT_API_URL.value() or None


@contextlib.contextmanager
def api_server(timeout_s: float | None = None) -> Iterator[str]:
    """The API URL a flow run uses: the configured one (``PREFECT_API_URL``, a profile), else a
    loopback server started here for the duration of the block and tied to this process."""
    url = _configured_url()
    if url:
        yield url
        return
    from prefect.settings import (PREFECT_API_URL, PREFECT_HOME,
                                  PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS,
                                  temporary_settings)

    # a fresh database takes 10-20 s of migrations on 2 cores (docs: PREFECT-NOTES)
    timeout_s = timeout_s or max(90.0, float(PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS.value()))
    home = Path(PREFECT_HOME.value())
    home.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    url = f"http://127.0.0.1:{port}/api"
    with open(home / "tunnelclean-server.log", "ab") as log:
        proc = spawn_tied([sys.executable, "-m", "prefect", "server", "start", "--host",
                           "127.0.0.1", "--port", str(port), "--no-ui", "--analytics-off"],
                          stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                          env=dict(os.environ, PREFECT_SERVER_ANALYTICS_ENABLED="false"))
    try:
        _wait(url, proc, timeout_s, home / "tunnelclean-server.log")
        os.environ["PREFECT_API_URL"] = url        # the Dask workers inherit it
        try:
            with temporary_settings(updates={PREFECT_API_URL: url}):
                yield url
        finally:
            _drain_api_logs()
            os.environ.pop("PREFECT_API_URL", None)
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _drain_api_logs() -> None:
    """Send the runs' queued log records while the server still answers; otherwise Prefect
    flushes them at exit, finds no server and prints "Error logging to API"."""
    try:
        from prefect.logging.handlers import APILogWorker

        APILogWorker.drain_all(timeout=5)
    except Exception:      # never fail a finished run over its log records
        pass


def _wait(url: str, proc: subprocess.Popen, timeout_s: float, log: Path) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ServerStartError(f"the Prefect server exited with code {proc.returncode} "
                                   f"before answering (see {log})")
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.25)
    raise ServerStartError(f"the Prefect server at {url} did not answer within {timeout_s:.0f} s "
                           f"(see {log}); set PREFECT_API_URL to a running server")
