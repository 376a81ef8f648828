"""Task runners for the flows: a Dask cluster given by address, or a local one sized to the machine."""
from __future__ import annotations

import os

__all__ = ["dask_runner", "deployment_runner", "local_workers", "local_cluster_kwargs",
           "StageSink", "run_here"]


def local_workers(requested: int | None = None) -> int:
    """Workers for a local cluster: as asked, else one per CPU core."""
    if requested:
        return int(requested)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def dask_runner(workers: int | None = None, address: str | None = None):
    """``DaskTaskRunner`` on an existing cluster (``tcp://host:8786``) or a local process cluster."""
    from prefect_dask import DaskTaskRunner

    if address:
        return DaskTaskRunner(address=address)
    return DaskTaskRunner(cluster_kwargs=local_cluster_kwargs(workers))


DASHBOARD_ENV = "TUNNELCLEAN_DASK_DASHBOARD"


def local_cluster_kwargs(workers: int | None = None) -> dict:
    """A local Dask cluster without a dashboard: its scheduler's HTTP server (health, metrics)
    on a free port, not on 8787 (where a busy machine's other cluster warns on the console).
    ``$TUNNELCLEAN_DASK_DASHBOARD`` (an address such as ``:8787``) asks for the dashboard there;
    it needs bokeh, which the project does not install."""
    asked = os.environ.get(DASHBOARD_ENV, "").strip()
    if asked:
        try:
            import bokeh  # noqa: F401
        except ImportError:
            from tunnelclean.errors import ConfigError

            raise ConfigError(f"${DASHBOARD_ENV}={asked} asks for a Dask dashboard, which needs "
                             "bokeh: pip install 'bokeh>=3.1', or unset the variable") from None
    # the workers leave Ctrl-C to this process (tunnelclean.processes: no traceback per worker)
    return {"n_workers": local_workers(workers), "threads_per_worker": 1, "processes": True,
            "dashboard_address": asked or None, "preload": ["tunnelclean.processes"],
            "scheduler_kwargs": {"dashboard_address": asked or ":0"}}


def deployment_runner():
    """The task runner a flow has when it runs as a deployment (its parameters cannot choose one
    there): the Dask cluster at ``$TUNNELCLEAN_DASK_ADDRESS`` when set (e.g. in the work pool's or
    the deployment's ``job_variables.env``), else a local cluster sized to the machine. The CLI
    replaces it by the runner its ``dask_address`` / ``workers`` parameters ask for."""
    return dask_runner(None, os.environ.get("TUNNELCLEAN_DASK_ADDRESS") or None)


class StageSink:
    """Where a flow run in this process reports its stages (the CLI's progress display): a
    flow's parameters cannot carry a callable, and the flow's body runs in the process that
    calls it. ``fn`` is the callback of the run in progress (None: nobody listens)."""

    def __init__(self):
        self.fn = None


def run_here(flow, params, sink: StageSink, progress=None):
    """Run ``flow(params)`` in this process on a Dask task runner (an existing cluster when
    ``params.dask_address`` is set), ``progress`` receiving the stages it reports to ``sink``."""
    sink.fn = progress
    try:
        runner = dask_runner(params.workers, params.dask_address)
        return flow.with_options(task_runner=runner)(params)
    finally:
        sink.fn = None
