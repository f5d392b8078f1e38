"""The one place a Dask client is made: a LocalCluster of processes, or a running scheduler."""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from typing import Any, Callable, Iterator, Sequence

from ..errors import InputError

log = logging.getLogger("evopt.fleet")

#: Dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536, so that glibc hands freed memory
#: back to the system at once; the allocation-heavy tasks here (cvxpy canonicalisation, pandas) then
#: ran 10 % slower on a worker than in-process (4 MPC station-days: 12.0 s against 10.9 s), and at
#: 128 MiB as fast (10.8 s); a task's memory is one vehicle's or one day's, so little is held back.
#: Setting the trim threshold also stops glibc's own adjustment of its mmap threshold, which then
#: stays at 128 KiB: every array above it (the V2G day's network: MBs) is a fresh mmap, zeroed by
#: the kernel page by page, and unmapped when freed: V2G station-days ran slower so than in-process,
#: with the mmap threshold fixed at 32 MiB (glibc's largest dynamic value) faster
#: (benchmarks/bench_allocator.py prints the three settings' times and page faults).
#: A worker's own housekeeping (the event loop's 20 ms tick, the statistical profiler, the memory
#: monitor) takes the GIL from the task too: 16 % slower with Dask's defaults, 9-13 % without it.
QUIET_WORKERS = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
                 "distributed.worker.memory.monitor-interval": "1s",
                 "distributed.admin.system-monitor.interval": "5s",
                 "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": str(128 * 2**20),
                 "distributed.nanny.pre-spawn-environ.MALLOC_MMAP_THRESHOLD_": str(32 * 2**20)}


def _dask():
    try:
        import distributed
    except ImportError:  # pragma: no cover - the [fleet] extra
        raise InputError("evopt.fleet needs dask.distributed: pip install 'evopt-charge[fleet]'") from None
    return distributed


def warm_worker() -> None:
    """Import what the tasks run (evopt's station and estimation, cvxpy, the solvers) once per
    worker, when the cluster starts (and the V2G flow's compiled simplex), rather than inside the first task (about 2 s a worker)."""
    import importlib

    for name in ("evopt.station.schedule", "evopt.estimation.battery_model", "evopt.fleet.characterise"):
        importlib.import_module(name)
    from ..station import netsimplex

    netsimplex.warm()  # the V2G flow's compiled simplex: from numba's cache, or compiled once here


def check_cluster_args(workers: Any, scheduler: Any) -> None:
    """Refuse bad ``workers`` / ``scheduler`` before any work."""
    if scheduler is not None and (not isinstance(scheduler, str) or "://" not in scheduler):
        raise InputError(f"scheduler = {scheduler!r}: give the scheduler's address, e.g. tcp://10.0.0.5:8786")
    if workers is not None and not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 0):
        raise InputError(f"workers = {workers!r} must be an integer >= 0 (0 runs serially)")


@contextlib.contextmanager
def client_for(workers: int | None, scheduler: str | None, client: Any = None) -> Iterator[Any]:
    """A ``distributed.Client``: the given one, one connected to ``scheduler``, or a LocalCluster of
    ``workers`` processes with one thread each (default: one per core)."""
    if client is not None:
        yield client
        return
    distributed = _dask()
    if scheduler is not None:
        with distributed.Client(scheduler, timeout="20s") as c:
            yield c
        return
    n = (os.cpu_count() or 1) if workers is None else workers  # checked by the public entry points
    # one thread a worker, and one BLAS thread: the LP and LS solvers hold the GIL
    env = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    import dask

    with dask.config.set(QUIET_WORKERS), \
            distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                     silence_logs=logging.ERROR, env=env) as cluster, \
            distributed.Client(cluster) as c:
        c.run(warm_worker)
        yield c


def run_tasks(fn: Callable, items: Sequence, *, workers: int | None, scheduler: str | None, client: Any,
              progress: bool | None, label: str, keys: Sequence[str] | None = None, **kwargs) -> list:
    """``[fn(item, **kwargs) for item in items]``, serially (workers=0) or as one Dask task per item.

    Results come back in the order of ``items``. A task whose worker dies is re-run (the
    scheduler's allowed failures, and ``retries=2`` for the task itself).
    """
    items = list(items)
    if workers == 0 and scheduler is None and client is None:
        out = []
        last = time.monotonic()
        for k, item in enumerate(items):
            out.append(fn(item, **kwargs))
            if time.monotonic() - last > 10:
                log.info("%s: %d of %d done", label, k + 1, len(items))
                last = time.monotonic()
        return out
    distributed = _dask()
    with client_for(workers, scheduler, client) as c:
        names = list(keys) if keys is not None else [str(k) for k in range(len(items))]
        futures = c.map(fn, items, key=[f"{label}-{name}" for name in names], retries=2, pure=False, **kwargs)
        show = sys.stderr.isatty() if progress is None else progress
        if show:
            distributed.progress(futures)
        else:
            last, done = time.monotonic(), 0
            for _ in distributed.as_completed(futures):
                done += 1
                if time.monotonic() - last > 10:
                    log.info("%s: %d of %d done", label, done, len(futures))
                    last = time.monotonic()
        return c.gather(futures)
