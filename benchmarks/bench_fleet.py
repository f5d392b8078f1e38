"""Scale-out (issue 14): a fleet's characterisation and a city's station-days on 1 and 2 Dask workers
against the serial path, and an extrapolation to 100,000 vehicles.

For each job: the wall time serial (workers=0, in this process), on a LocalCluster of 1 and of 2
worker processes (cluster start-up excluded, said separately), the speed-up against serial, the
seconds per unit, and the peak memory (RSS) of each worker. The results of every run must equal the
serial run's (checked). The extrapolation uses the measured per-task cost and the per-task overhead
of going through the scheduler (1 worker against serial).

Run: python benchmarks/bench_fleet.py [--vehicles 1000] [--trips 10] [--days 200] [--job fleet|city|both]
     [--v2g] [--sizes 300 1000]
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from evopt import fleet  # noqa: E402
from evopt.fleet.synthetic import REGEN_CAP_W  # noqa: E402

EST = dict(regen_cap_w=REGEN_CAP_W, friction_decel_mps2=9.0)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _timed_runs(run, same, units: int, label: str) -> tuple[float, float]:
    import distributed

    start = time.perf_counter()
    ref = run(workers=0)
    serial = time.perf_counter() - start
    rows = [("serial", serial, 1.0, [_peak_rss_mb()])]
    worker_overhead = scheduler_overhead = 0.0
    import dask

    from evopt.fleet._cluster import QUIET_WORKERS, warm_worker

    for n in (1, 2):
        t0 = time.perf_counter()
        # the clusters evopt.fleet starts itself (workers=N), made here to time them without start-up
        with dask.config.set(QUIET_WORKERS), \
                distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                         silence_logs=50) as cluster, distributed.Client(cluster) as client:
            client.run(warm_worker)  # as evopt.fleet's own clusters do: imports at start-up
            startup = time.perf_counter() - t0
            start = time.perf_counter()
            got = run(client=client)
            wall = time.perf_counter() - start
            peaks = sorted(client.run(_peak_rss_mb).values())
            if n == 1:
                # the scheduler's own cost per task: many no-op tasks through it
                t1 = time.perf_counter()
                client.gather(client.map(_noop, range(2000), pure=False))
                scheduler_overhead = (time.perf_counter() - t1) / 2000
        assert same(got, ref), f"{label}: the {n}-worker result differs from the serial one"
        rows.append((f"{n} worker{'s' if n > 1 else ''}", wall, serial / wall, peaks))
        if n == 1:
            worker_overhead = max(wall - serial, 0.0) / units
        print(f"  (LocalCluster of {n}: {startup:.1f} s to start, imports included)")
    print(f"{label}: {units} units")
    print(f"  {'run':10s} {'wall s':>8s} {'speed-up':>9s} {'s per unit':>11s}  peak RSS per worker [MB]")
    for name, wall, speedup, peaks in rows:
        print(f"  {name:10s} {wall:8.1f} {speedup:9.2f} {wall / units:11.3f}  {', '.join(f'{p:.0f}' for p in peaks)}")
    per_task = serial / units
    print(f"  per task {per_task:.3f} s serial; on a worker {worker_overhead * 1e3:.1f} ms more a task (1 worker - "
          f"serial: transfer, the worker's first imports); the scheduler {scheduler_overhead * 1e3:.2f} ms a task "
          "(2000 no-op tasks)")
    return per_task + worker_overhead, scheduler_overhead


def _noop(x):
    return x


def bench_fleet(vehicles: int, trips: int) -> None:
    folder = tempfile.mkdtemp(prefix="evopt-fleet-")
    start = time.perf_counter()
    fleet.write_synthetic_fleet(folder, vehicles=vehicles, trips=trips, seed=0)
    print(f"fleet: {vehicles} synthetic vehicles x {trips} trips written in {time.perf_counter() - start:.1f} s "
          f"({sum(f.stat().st_size for f in __import__('pathlib').Path(folder).rglob('*.parquet')) / 1e6:.0f} MB)")
    per_task, overhead = _timed_runs(
        lambda **kw: fleet.characterise(folder, progress=False, **kw, **EST),
        lambda a, b: a.equals(b), vehicles, "fleet characterisation")
    for n_workers in (2, 16, 64, 256):
        # the workers share the tasks; the scheduler hands them out one at a time, so its cost does not
        # shrink with workers and bounds the run from below
        t = max(100_000 * per_task / n_workers, 100_000 * overhead)
        print(f"  extrapolated: 100,000 vehicles on {n_workers:3d} workers ~ {t / 3600:6.2f} h "
              f"(tasks / workers, at least the scheduler's {100_000 * overhead:.0f} s)")


def bench_city(days: int, policy: str = "offline", v2g: bool = False, smallest: int = 300, largest: int = 1000) -> None:
    rng = np.random.default_rng(0)
    sizes = rng.integers(smallest, largest + 1, days)
    items = [fleet.synthetic_station_day(f"site-{k:04d}", int(n), seed=k, policy=policy) for k, n in enumerate(sizes)]
    for it in items:
        it.options["v2g"] = v2g
    print(f"city: {days} station-days of {sizes.min()}-{sizes.max()} vehicles ({policy} policy"
          f"{', V2G' if v2g else ''}, binding capacity)")
    if v2g:
        # the serial run in this process: the V2G flow's compiled simplex loaded first, as the workers do
        from evopt.station import netsimplex

        netsimplex.warm()

    def same(a, b):
        cols = [c for c in a.days.columns if c != "seconds"]
        return a.days[cols].equals(b.days[cols])

    _timed_runs(lambda **kw: fleet.schedule_days(items, progress=False, **kw), same, days, "city station-days")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=1000, help="fleet size (default 1000)")
    parser.add_argument("--trips", type=int, default=10, help="trips per vehicle (default 10)")
    parser.add_argument("--days", type=int, default=200, help="station-days (default 200)")
    parser.add_argument("--job", choices=["fleet", "city", "both"], default="both", help="which job (default both)")
    parser.add_argument("--policy", default="offline", help="the station-days' policy (default offline; mpc: rolling)")
    parser.add_argument("--v2g", action="store_true", help="the station-days with V2G (issue 23's city)")
    parser.add_argument("--sizes", type=int, nargs=2, default=[300, 1000], metavar=("SMALLEST", "LARGEST"),
                        help="station-day sizes drawn between these (default 300 1000 vehicles)")
    args = parser.parse_args()
    if args.job in ("fleet", "both"):
        bench_fleet(args.vehicles, args.trips)
    if args.job in ("city", "both"):
        bench_city(args.days, args.policy, args.v2g, *args.sizes)


if __name__ == "__main__":
    main()
