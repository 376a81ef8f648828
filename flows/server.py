"""The Prefect API server of a CLI run of a flow.

Without ``PREFECT_API_URL`` Prefect starts a temporary server in each process that runs a flow,
the CLI's and every Dask worker's, and a killed CLI (SIGKILL, or SIGTERM, which skips Python's
exit handlers) leaves them running. :func:`api_server` starts one server instead, tied to the
CLI: on Linux the kernel sends it SIGTERM when the CLI process dies, however it dies (elsewhere
it is stopped on exit only). The flow and its Dask workers share it through ``PREFECT_API_URL``.

The start takes 10-20 s on a fresh database on 2 cores, minutes on a busy machine: the wait goes
on while the server's processes make progress (CPU time, log lines), up to a ceiling of
``TUNNELCLEAN_SERVER_START_TIMEOUT`` seconds (default 900), and fails early only when the server
exits or stops making progress for :data:`STALL_S` seconds; the message then says what to do.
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
from collections.abc import Callable, Iterator
from pathlib import Path

from tunnelclean.errors import TunnelcleanError

__all__ = ["api_server", "spawn_tied", "ServerStartError", "start_timeout_s", "START_TIMEOUT_ENV",
           "DEFAULT_START_TIMEOUT_S", "STALL_S"]

_PR_SET_PDEATHSIG = 1

#: Environment variable: the most seconds to wait for the local server to answer.
START_TIMEOUT_ENV = "TUNNELCLEAN_SERVER_START_TIMEOUT"
#: Its default: a fresh database takes 10-20 s on 2 idle cores, several times that when loaded.
DEFAULT_START_TIMEOUT_S = 900.0
#: Seconds without progress (no CPU time used by the server's processes, no log line) after
#: which a server that has not answered is judged stuck.
STALL_S = 120.0
#: Seconds between the "still starting" lines.
_REPORT_EVERY_S = 30.0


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


def spawn_server(args: list[str], **kw) -> subprocess.Popen:
    """:func:`spawn_tied` in a session of its own: a terminal's Ctrl-C (SIGINT to the command's
    process group) must not stop the server while the run it serves still reports its end (the
    run's last API calls then failed into a traceback and a hang); :func:`api_server` stops it."""
    return spawn_tied(args, start_new_session=True, **kw)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _configured_url() -> str | None:
    if os.environ.get("PREFECT_API_URL"):
        return os.environ["PREFECT_API_URL"]
    from prefect.settings import PREFECT_API_URL

    return PREFECT_API_URL.value() or None


def start_timeout_s() -> float:
    """The ceiling of the server's start (s): ``TUNNELCLEAN_SERVER_START_TIMEOUT``, else the
    default, never below Prefect's own ephemeral-server timeout."""
    from prefect.settings import PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS

    raw = os.environ.get(START_TIMEOUT_ENV)
    try:
        ceiling = float(raw) if raw else DEFAULT_START_TIMEOUT_S
    except ValueError:
        raise ServerStartError(f"{START_TIMEOUT_ENV}={raw!r}: give a number of seconds") from None
    if not ceiling > 0:
        raise ServerStartError(f"{START_TIMEOUT_ENV}={raw!r}: give a positive number of seconds")
    return max(ceiling, float(PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS.value()))


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@contextlib.contextmanager
def api_server(timeout_s: float | None = None,
               notify: Callable[[str], None] | None = _stderr) -> Iterator[str]:
    """The API URL a flow run uses: the configured one (``PREFECT_API_URL``, a profile), else a
    loopback server started here for the duration of the block and tied to this process.
    ``timeout_s``: the ceiling of the start (default :func:`start_timeout_s`); ``notify``
    receives the lines saying that the server is starting (default: stderr; None: silent)."""
    url = _configured_url()
    if url:
        try:
            yield url
        finally:
            _drain_api_logs()
        return
    from prefect.settings import PREFECT_API_URL, PREFECT_HOME, temporary_settings

    timeout_s = timeout_s or start_timeout_s()
    home = Path(PREFECT_HOME.value())
    home.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    url = f"http://127.0.0.1:{port}/api"
    log_path = home / "tunnelclean-server.log"
    if notify:
        notify(f"starting the local Prefect server at {url} (log: {log_path}); set "
               "PREFECT_API_URL to use a running server instead")
    with open(log_path, "ab") as log:
        proc = spawn_server([sys.executable, "-m", "prefect", "server", "start", "--host",
                           "127.0.0.1", "--port", str(port), "--no-ui", "--analytics-off"],
                          stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                          env=dict(os.environ, PREFECT_SERVER_ANALYTICS_ENABLED="false"))
    try:
        _wait(url, proc, timeout_s, log_path, notify=notify)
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
    """Send the runs' queued log records and events while the server still answers; otherwise
    Prefect flushes them at exit, finds no server and prints "Error logging to API", or warns
    "EventsWorker: Still processing items" after the command's last line."""
    import importlib
    import logging

    for name in ("prefect.logging.handlers:APILogWorker", "prefect.events.worker:EventsWorker"):
        module, cls = name.split(":")
        chatty = logging.getLogger(cls)        # "Still processing items: 7 items remaining..."
        level = chatty.level
        chatty.setLevel(logging.ERROR)
        try:
            getattr(importlib.import_module(module), cls).drain_all(timeout=5)
        except Exception:      # never fail a finished run over its log records
            pass
        finally:
            chatty.setLevel(level)


class _Progress:
    """Whether a process tree is still working: its CPU time (its own and its children's) or
    its log file grew since the last look."""

    def __init__(self, proc: subprocess.Popen, log: Path):
        self.pid, self.log = proc.pid, log
        self.last = self._sample()

    def _sample(self) -> tuple[float, int]:
        import psutil

        cpu = 0.0
        try:
            root = psutil.Process(self.pid)
            for p in [root, *root.children(recursive=True)]:
                try:
                    t = p.cpu_times()
                    cpu += t.user + t.system
                except psutil.Error:
                    pass
        except psutil.Error:
            pass
        try:
            size = self.log.stat().st_size
        except OSError:
            size = 0
        return cpu, size

    def moved(self) -> bool:
        now = self._sample()
        moved = now[0] > self.last[0] + 0.01 or now[1] != self.last[1]
        self.last = now
        return moved


def _load_text() -> str:
    try:
        load = os.getloadavg()[0]
    except OSError:
        return ""
    return f"; load {load:.1f} on {os.cpu_count()} cores"


def _what_to_do(log: Path) -> str:
    return (f"see {log}. Start a server yourself and point tunnelclean at it: `prefect server "
            "start --host 127.0.0.1 --port 4200 --no-ui` in another terminal, then `export "
            f"PREFECT_API_URL=http://127.0.0.1:4200/api`; or wait longer ({START_TIMEOUT_ENV}="
            "SECONDS); or use --engine local where the command has it")


def _wait(url: str, proc: subprocess.Popen, timeout_s: float, log: Path, *,
          stall_s: float = STALL_S, notify: Callable[[str], None] | None = None,
          poll_s: float = 0.25) -> None:
    """Until ``url``/health answers: raises ServerStartError when the server exits, makes no
    progress for ``stall_s`` seconds, or has not answered within ``timeout_s``."""
    t0 = time.monotonic()
    progress = _Progress(proc, log)
    last_move = next_report = t0
    next_report += _REPORT_EVERY_S
    while True:
        if proc.poll() is not None:
            raise ServerStartError(f"the Prefect server exited with code {proc.returncode} "
                                   f"before answering; {_what_to_do(log)}")
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=5) as r:
                if r.status == 200:
                    if notify and time.monotonic() - t0 > _REPORT_EVERY_S:
                        notify(f"the Prefect server answered after "
                               f"{time.monotonic() - t0:.0f} s")
                    return
        except OSError:
            pass
        now = time.monotonic()
        if progress.moved():
            last_move = now
        if now - t0 > timeout_s:
            raise ServerStartError(f"the Prefect server at {url} did not answer within "
                                   f"{timeout_s:.0f} s{_load_text()}; {_what_to_do(log)}")
        if now - last_move > stall_s:
            raise ServerStartError(f"the Prefect server at {url} has made no progress for "
                                   f"{stall_s:.0f} s without answering{_load_text()}; "
                                   f"{_what_to_do(log)}")
        if notify and now >= next_report:
            notify(f"still starting the Prefect server ({now - t0:.0f} s{_load_text()}; "
                   f"waiting up to {timeout_s:.0f} s)")
            next_report = now + _REPORT_EVERY_S
        time.sleep(poll_s)
