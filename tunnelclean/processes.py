"""Worker processes of a run leave Ctrl-C to the process that started them.

A terminal's Ctrl-C sends SIGINT to every process of the foreground group: the command, its
process pools, its Dask workers. Each child that took it would die printing its own traceback
(a Dask worker: 30 lines, then its nanny's "died unexpectedly"), and a pool whose child died
breaks under the parent's own clean-up. The children ignore it instead; the parent stops on
KeyboardInterrupt, says "interrupted" once and closes the pools and the cluster, which ends them.

- :func:`spawn_pool`: a ``ProcessPoolExecutor`` (spawn, not fork: the caller may hold threads)
  whose workers ignore SIGINT.
- ``dask_setup``: this module as a Dask worker preload (``preload=["tunnelclean.processes"]``,
  :func:`tunnelclean_flows.runners.local_cluster_kwargs`) makes a local cluster's workers, and
  any a nanny restarts, ignore it.
"""
from __future__ import annotations

import contextlib
import signal

__all__ = ["ignore_interrupt", "spawn_pool", "stopped_on_error", "dask_setup"]


def ignore_interrupt() -> None:
    """Ignore SIGINT in this process (where that can be set: the main thread)."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:          # not the main thread of the process
        pass


def spawn_pool(workers: int, **kw):
    """A process pool of ``workers`` spawned processes that leave Ctrl-C to this one."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    kw.setdefault("mp_context", mp.get_context("spawn"))
    return ProcessPoolExecutor(max_workers=workers, initializer=ignore_interrupt, **kw)


@contextlib.contextmanager
def stopped_on_error(pool):
    """``with stopped_on_error(spawn_pool(n)) as pool:``: as ``with pool``, except that an
    exception (Ctrl-C among them) cancels the queued work and stops the workers at once, instead
    of waiting for every job submitted to run (a pool's exit does)."""
    try:
        yield pool
    except BaseException:
        # the workers first (Python 3.14: terminate_workers): the pool then finds them gone and
        # closes its queue; shut down first, it would wait for its queue to take the jobs that
        # no worker is left to read
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def dask_setup(worker) -> None:
    """Dask preload hook, run in each worker process as it starts."""
    ignore_interrupt()
