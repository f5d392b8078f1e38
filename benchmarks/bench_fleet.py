"""Scale-out (issue 14): a fleet's characterisation and a city's station-days on 1 and 2 Dask workers
against the serial path, and an extrapolation to 100,000 vehicles.

For each job: the wall time serial (workers=0, in this process), on a LocalCluster of 1 and of 2
worker processes (cluster start-up excluded, said separately), the speed-up against serial, the
seconds per unit, and the peak memory (RSS) of each worker. The work is split into ``--parts``
parts, and each part is run serially, on 1 worker and on 2 in turn, so that the machine's drift
over the run falls on all three alike; the speed-up is given in total and part by part (mean,
spread). The results of every run must equal the serial run's (checked). The extrapolation uses the
measured per-task cost and the per-task overhead of going through the scheduler (1 worker against
serial). ``--record PATH`` adds the job's figures to a JSON file (docs/fleet.md prints
docs/_measured/fleet.json).

Run: python benchmarks/bench_fleet.py [--vehicles 1000] [--trips 10] [--days 200] [--job fleet|city|both]
     [--v2g] [--sizes 300 1000] [--parts 4] [--record docs/_measured/fleet.json]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import resource
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from evopt import fleet  # noqa: E402
from evopt.fleet.synthetic import REGEN_CAP_W  # noqa: E402
from _timing import record  # noqa: E402

EST = dict(regen_cap_w=REGEN_CAP_W, friction_decel_mps2=9.0)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _clusters():
    """LocalClusters of 1 and 2 worker processes, as evopt.fleet starts them itself (workers=N), kept for
    the whole run so that their start-up is timed apart."""
    import contextlib

    import dask
    import distributed

    from evopt.fleet._cluster import QUIET_WORKERS, warm_worker

    stack = contextlib.ExitStack()
    stack.enter_context(dask.config.set(QUIET_WORKERS))
    clients = {}
    for n in (1, 2):
        t0 = time.perf_counter()
        cluster = stack.enter_context(distributed.LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=50))
        clients[n] = stack.enter_context(distributed.Client(cluster))
        clients[n].run(warm_worker)  # as evopt.fleet's own clusters do: imports at start-up
        print(f"  (LocalCluster of {n}: {time.perf_counter() - t0:.1f} s to start, imports included)")
    return stack, clients


def _timed_runs(run, same, parts: list, units: int, label: str) -> dict:
    """``run(part, **kw)`` over each part serially, on 1 worker and on 2, interleaved part by part (the
    machine's speed drifts by tens of per cent over minutes; each part sees all three runs close
    together). Returns the figures, printed and recorded."""
    stack, clients = _clusters()
    walls = {"serial": [], "1 worker": [], "2 workers": []}
    with stack:
        for part in parts:
            start = time.perf_counter()
            ref = run(part, workers=0)
            walls["serial"].append(time.perf_counter() - start)
            for n, name in ((1, "1 worker"), (2, "2 workers")):
                start = time.perf_counter()
                got = run(part, client=clients[n])
                walls[name].append(time.perf_counter() - start)
                assert same(got, ref), f"{label}: the {n}-worker result differs from the serial one"
        peaks = {n: sorted(c.run(_peak_rss_mb).values()) for n, c in clients.items()}
        t1 = time.perf_counter()  # the scheduler's own cost per task: many no-op tasks through it
        clients[1].gather(clients[1].map(_noop, range(2000), pure=False))
        scheduler_overhead = (time.perf_counter() - t1) / 2000
    total = {k: float(np.sum(v)) for k, v in walls.items()}
    each = np.array(walls["serial"]) / np.array(walls["2 workers"])  # the speed-up part by part
    print(f"{label}: {units} units in {len(parts)} parts, each run serially, on 1 worker and on 2 in turn")
    print(f"  {'run':10s} {'wall s':>8s} {'speed-up':>9s} {'s per unit':>11s}  peak RSS per worker [MB]")
    print(f"  {'serial':10s} {total['serial']:8.1f} {1.0:9.2f} {total['serial'] / units:11.3f}  {_peak_rss_mb():.0f}")
    for n, name in ((1, "1 worker"), (2, "2 workers")):
        print(f"  {name:10s} {total[name]:8.1f} {total['serial'] / total[name]:9.2f} {total[name] / units:11.3f}  "
              f"{', '.join(f'{p:.0f}' for p in peaks[n])}")
    print(f"  2 workers against serial, part by part: {each.mean():.2f} +- {each.std(ddof=1) if len(each) > 1 else 0:.2f} "
          f"(min {each.min():.2f}, max {each.max():.2f}, {len(each)} parts)")
    worker_overhead = max(total["1 worker"] - total["serial"], 0.0) / units
    print(f"  per task {total['serial'] / units:.3f} s serial; on a worker {worker_overhead * 1e3:.1f} ms more a task "
          f"(1 worker - serial: transfer); the scheduler {scheduler_overhead * 1e3:.2f} ms a task (2000 no-op tasks)")
    return {"label": label, "units": units, "parts": len(parts), "wall_s": total,
            "speedup_2": total["serial"] / total["2 workers"], "speedup_2_vs_1": total["1 worker"] / total["2 workers"],
            "speedup_2_parts": each.tolist(), "peak_rss_mb": {"serial": _peak_rss_mb(), **{str(n): p for n, p in
                                                                                           peaks.items()}},
            "per_task_s": total["serial"] / units, "worker_overhead_s": worker_overhead,
            "scheduler_s": scheduler_overhead}


def _noop(x):
    return x


def bench_fleet(vehicles: int, trips: int, parts: int) -> dict:
    folders = []
    start = time.perf_counter()
    for k in range(parts):  # a fleet of its own per part, vehicles / parts each
        folders.append(tempfile.mkdtemp(prefix=f"evopt-fleet-{k}-"))
        fleet.write_synthetic_fleet(folders[-1], vehicles=vehicles // parts, trips=trips, seed=k)
    print(f"fleet: {vehicles // parts * parts} synthetic vehicles x {trips} trips in {parts} parts written in "
          f"{time.perf_counter() - start:.1f} s")
    out = _timed_runs(lambda folder, **kw: fleet.characterise(folder, progress=False, **kw, **EST),
                      lambda a, b: a.equals(b), folders, vehicles // parts * parts, "fleet characterisation")
    per_task, overhead = out["per_task_s"] + out["worker_overhead_s"], out["scheduler_s"]
    out["extrapolated_h"] = {}
    for n_workers in (2, 16, 64, 256):
        # the workers share the tasks; the scheduler hands them out one at a time, so its cost does not
        # shrink with workers and bounds the run from below
        t = max(100_000 * per_task / n_workers, 100_000 * overhead)
        out["extrapolated_h"][str(n_workers)] = t / 3600
        print(f"  extrapolated: 100,000 vehicles on {n_workers:3d} workers ~ {t / 3600:6.2f} h "
              f"(tasks / workers, at least the scheduler's {100_000 * overhead:.0f} s)")
    out.update(job="fleet", trips=trips)
    return out


def bench_city(days: int, policy: str = "offline", v2g: bool = False, smallest: int = 300, largest: int = 1000,
               parts: int = 4) -> dict:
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

    chunks = [items[k::parts] for k in range(parts)]  # each part a spread of sizes
    out = _timed_runs(lambda part, **kw: fleet.schedule_days(part, progress=False, **kw), same, chunks, days,
                      "city station-days")
    out.update(job="city", policy=policy, v2g=v2g, sizes=[int(sizes.min()), int(sizes.max())])
    if v2g:
        print(f"target: a city of {days} station-days with V2G on 2 workers >= 1.8 x serial: "
              f"{'met' if out['speedup_2'] >= 1.8 else 'MISSED'} ({out['speedup_2']:.2f} x)")
    return out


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
    parser.add_argument("--parts", type=int, default=4,
                        help="the work in this many parts, each run serially, on 1 worker and on 2 in turn (default 4)")
    parser.add_argument("--record", type=Path, default=None,
                        help="add the job's figures to this JSON file (by job; docs/fleet.md prints them)")
    args = parser.parse_args()
    rows = []
    if args.job in ("fleet", "both"):
        rows.append(bench_fleet(args.vehicles, args.trips, args.parts))
    if args.job in ("city", "both"):
        rows.append(bench_city(args.days, args.policy, args.v2g, *args.sizes, parts=args.parts))
    if args.record is not None:
        import json

        old = json.loads(args.record.read_text())["jobs"] if args.record.exists() else {}
        for row in rows:
            key = row["job"] if row["job"] == "fleet" else f"city-{row['policy']}{'-v2g' if row['v2g'] else ''}"
            old[key] = {**row, "command": "python benchmarks/bench_fleet.py " + " ".join(sys.argv[1:])}
        record(args.record, {"benchmark": "benchmarks/bench_fleet.py", "jobs": old})


if __name__ == "__main__":
    main()
