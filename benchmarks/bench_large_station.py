"""One large station (issues 14 and 23): a one-minute day (09:00-22:00) with a binding capacity
(0.15 x n x 7 kW), n = 300 ... 4000 vehicles, by evopt's default path beside the LP.

- ``--job plain``: the offline day (the min-cost flow) against the same LP built directly for highspy
  (dual simplex; ``--ipm``: also interior point without crossover). Target: 4000 vehicles <= 10 s.
- ``--job v2g``: the offline day with V2G (the network simplex) against the direct LP (up to
  ``--lp-max`` vehicles: it takes 82 s at 1000) and evopt's own LP path (``solver="HIGHS"``, up to
  ``--evopt-lp-max``), the growth exponent between sizes (evopt's time the median of ``--repeats``
  runs), and the simplex's pivots (with the nodes whose potentials a pivot shifts, on average), stretch
  rounds and relaxations solved, beside the same day from the artificial start (no merged stations, no crash start; up to
  ``--cold-max``).
  Targets: 1000 <= 5 s, 4000 <= 20 s, n^1.2.
- ``--job growth``: the V2G day's growth exponent between 1000 and 4000 vehicles on ``--seeds`` days of the
  generator (each size the median of ``--repeats`` runs), with its mean, spread and range.
- ``--job mpc``: the default MPC (26 windows), plain and with V2G, with the LP path's time for the
  smallest size. Targets: 4000 vehicles <= 5 s; with V2G 1000 <= 5 s.

Every row checks that the optima agree (1e-6 relative). ``--record PATH`` writes the rows as JSON
(docs/_measured/large_station*.json are what docs/station.md shows).

Run: python benchmarks/bench_large_station.py [--job plain|v2g|growth|mpc] [--sizes ...] [--record PATH]
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path
import os
import time

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

from bench_station import direct_highspy  # noqa: E402
from evopt import schedule_day  # noqa: E402
from evopt.fleet import synthetic_station_day  # noqa: E402
from _timing import record  # noqa: E402
from evopt.station import flow  # noqa: E402
from evopt.station.model import prepare_day  # noqa: E402

TARGET_S = 10.0


def bench_plain(args) -> list[dict]:
    rows = []
    print(f"{'vehicles':>8s} {'evopt s':>8s} {'direct simplex s':>17s} {'ratio':>6s} "
          f"{'direct IPM s':>13s}  optima agree")
    for n in args.sizes:
        sd = synthetic_station_day(f"large-{n}", n, seed=0)
        start = time.perf_counter()
        res = schedule_day(sd.station, sd.vehicles, sd.series, policy="offline", progress=False)
        ours = time.perf_counter() - start
        day = prepare_day(sd.station, sd.vehicles, sd.series)
        start = time.perf_counter()
        ref = direct_highspy(day, v2g=False)
        direct = time.perf_counter() - start
        ipm = float("nan")
        if args.ipm:
            start = time.perf_counter()
            ref_ipm = direct_highspy(day, v2g=False, options={"solver": "ipm", "run_crossover": "off"})
            ipm = time.perf_counter() - start
            assert abs(ref_ipm - ref) <= 1e-6 * abs(ref), (ref_ipm, ref)
        agree = abs(res.cost - ref) <= 1e-6 * max(1.0, abs(ref))
        print(f"{n:8d} {ours:8.2f} {direct:17.2f} {ours / direct:6.2f} {ipm:13.2f}  "
              f"{'yes' if agree else 'NO'} ({res.cost:.6f} vs {ref:.6f})")
        rows.append({"vehicles": n, "evopt_s": ours, "direct_s": direct, "ratio": ours / direct,
                     "relative_gap": abs(res.cost - ref) / max(1.0, abs(ref))})
        if n == 4000:
            print(f"target: 4000 vehicles in <= {TARGET_S:.0f} s: {'met' if ours <= TARGET_S else 'MISSED'} "
                  f"({ours:.1f} s, {ours / TARGET_S:.1f} x the target)")
    return rows


def _target(label: str, seconds: float, target: float) -> None:
    print(f"target: {label} <= {target:g} s: {'met' if seconds <= target else 'MISSED'} ({seconds:.1f} s, "
          f"{seconds / target:.2f} x the target)")


def _growth(rows: list[dict], key: str) -> None:
    for a, b in zip(rows[:-1], rows[1:]):
        if b[key] > 0 and a[key] > 0:
            k = np.log(b[key] / a[key]) / np.log(b["vehicles"] / a["vehicles"])
            print(f"growth {a['vehicles']} -> {b['vehicles']} vehicles: n^{k:.2f}")


def bench_v2g(args) -> list[dict]:
    rows = []
    print(f"{'vehicles':>8s} {'evopt s':>8s} {'solved by':>15s} {'pivots':>8s} {'shift/pivot':>11s} {'rounds':>6s} {'relax':>5s} {'artificial s':>12s} "
          f"{'direct LP s':>12s} {'ratio':>6s} {'evopt LP s':>11s} {'ratio':>6s}  optima agree")
    for n in args.sizes:
        sd = synthetic_station_day(f"large-{n}", n, seed=0)
        runs = []
        for _ in range(args.repeats):  # the median of a few runs: the machine's speed drifts
            start = time.perf_counter()
            res = schedule_day(sd.station, sd.vehicles, sd.series, policy="offline", v2g=True, progress=False)
            runs.append(time.perf_counter() - start)
        ours = float(np.median(runs))
        row = {"vehicles": n, "evopt_s": ours, "evopt_runs_s": runs, "path": res.path, "direct_s": None,
               "evopt_lp_s": None, "relaxations": int(res.solves["relaxations"].max()),
               "shifted": int(res.solves["shifted"].sum()),
               "pivots": int(res.solves["pivots"].sum()), "rounds": int(res.solves["rounds"].max()),
               "start": str(res.solves["start"].iloc[0]),
               "cold_s": None, "cold_pivots": None}
        gaps = []
        if n <= args.cold_max:  # the same day from the simplex's artificial start (no merging, no crash start)
            plain = flow.solve_v2g_flow
            flow.solve_v2g_flow = functools.partial(plain, crash=False, merge=False)
            try:
                start = time.perf_counter()
                cold = schedule_day(sd.station, sd.vehicles, sd.series, policy="offline", v2g=True, progress=False)
                row["cold_s"], row["cold_pivots"] = time.perf_counter() - start, int(cold.solves["pivots"].sum())
            finally:
                flow.solve_v2g_flow = plain
            gaps.append(abs(res.cost - cold.cost) / max(1.0, abs(cold.cost)))
        if n <= args.lp_max:
            day = prepare_day(sd.station, sd.vehicles, sd.series)
            start = time.perf_counter()
            ref = direct_highspy(day, v2g=True)
            row["direct_s"] = time.perf_counter() - start
            gaps.append(abs(res.cost - ref) / max(1.0, abs(ref)))
        if n <= args.evopt_lp_max:
            start = time.perf_counter()
            lp = schedule_day(sd.station, sd.vehicles, sd.series, policy="offline", v2g=True, solver="HIGHS",
                              progress=False)
            row["evopt_lp_s"] = time.perf_counter() - start
            gaps.append(abs(res.cost - lp.cost) / max(1.0, abs(lp.cost)))
        row["relative_gap"] = max(gaps) if gaps else None
        rows.append(row)
        fmt = lambda x: f"{x:.2f}" if x is not None else "-"  # noqa: E731
        ratio = lambda x: f"{x / ours:.1f}" if x is not None else "-"  # noqa: E731
        print(f"{n:8d} {ours:8.2f} {row['start']:>15s} {row['pivots']:8d} {row['shifted'] / max(row['pivots'], 1):11.0f} {row['rounds']:6d} {row['relaxations']:5d} {fmt(row['cold_s']):>12s} "
              f"{fmt(row['direct_s']):>12s} {ratio(row['direct_s']):>6s} "
              f"{fmt(row['evopt_lp_s']):>11s} {ratio(row['evopt_lp_s']):>6s}  "
              + ("-" if not gaps else ("yes" if max(gaps) <= 1e-6 else "NO") + f" ({max(gaps):.1e})"))
        for size, target in ((1000, 5.0), (4000, 20.0)):
            if n == size:
                _target(f"offline V2G day, {size} vehicles", ours, target)
    _growth(rows, "evopt_s")
    by = {r["vehicles"]: r["evopt_s"] for r in rows}
    if 1000 in by and 4000 in by:
        k = np.log(by[4000] / by[1000]) / np.log(4)
        print(f"target: growth 1000 -> 4000 vehicles no worse than n^1.2: {'met' if k <= 1.2 else 'MISSED'} (n^{k:.2f})")
    return rows


def bench_growth(args) -> list[dict]:
    """The growth exponent of the offline V2G day between the two sizes (the first and last of
    ``--sizes``; default 1000 and 4000) on ``--seeds`` days of the generator, each size's time the median
    of ``--repeats`` runs, the sizes in turn (so the machine's drift falls on both)."""
    small, large = (args.sizes[0], args.sizes[-1]) if len(args.sizes) > 1 else (1000, 4000)
    rows = []
    print(f"{'seed':>4s} {str(small) + ' s':>8s} {str(large) + ' s':>8s} {'growth':>7s}")
    for seed in range(args.seeds):
        days = {n: synthetic_station_day(f"large-{n}", n, seed=seed) for n in (small, large)}
        runs = {small: [], large: []}
        for _ in range(args.repeats):
            for n, sd in days.items():
                start = time.perf_counter()
                schedule_day(sd.station, sd.vehicles, sd.series, policy="offline", v2g=True, progress=False)
                runs[n].append(time.perf_counter() - start)
        t_small, t_large = float(np.median(runs[small])), float(np.median(runs[large]))
        k = float(np.log(t_large / t_small) / np.log(large / small))
        rows.append({"seed": seed, "small": small, "large": large, "small_s": t_small, "large_s": t_large,
                     "exponent": k, "small_runs_s": runs[small], "large_runs_s": runs[large]})
        print(f"{seed:4d} {t_small:8.2f} {t_large:8.2f} {'n^' + format(k, '.2f'):>7s}")
    ks = np.array([r["exponent"] for r in rows])
    print(f"growth {small} -> {large} over {len(ks)} seeds: n^{ks.mean():.2f} +- {ks.std(ddof=1) if len(ks) > 1 else 0:.2f} "
          f"(n^{ks.min():.2f} - n^{ks.max():.2f}); no worse than n^1.2 on {int((ks <= 1.2).sum())} of {len(ks)}")
    return rows


def bench_mpc(args) -> list[dict]:
    rows = []
    for v2g in (False, True):
        for n in (args.sizes if not v2g else [x for x in args.sizes if x <= args.mpc_v2g_max]):
            sd = synthetic_station_day(f"large-{n}", n, seed=0)
            start = time.perf_counter()
            res = schedule_day(sd.station, sd.vehicles, sd.series, policy="mpc", v2g=v2g, progress=False)
            ours = time.perf_counter() - start
            row = {"vehicles": n, "v2g": v2g, "evopt_s": ours, "path": res.path, "windows": len(res.solves),
                   "lp_s": None, "cost": res.cost, "shortfall_kwh": float(res.vehicles.shortfall_kwh.sum())}
            if n == min(args.sizes):
                start = time.perf_counter()
                lp = schedule_day(sd.station, sd.vehicles, sd.series, policy="mpc", v2g=v2g, solver="HIGHS",
                                  progress=False)
                row["lp_s"] = time.perf_counter() - start
                row["lp_cost"] = lp.cost
            rows.append(row)
            extra = (f"; the LP path {row['lp_s']:.2f} s ({row['lp_s'] / ours:.1f} x), cost {row['lp_cost']:.4f}"
                     if row["lp_s"] is not None else "")
            print(f"default MPC{' V2G' if v2g else '    '} {n:5d} vehicles: {ours:6.2f} s ({res.path}), cost "
                  f"{res.cost:.4f}, short {row['shortfall_kwh']:.3f} kWh{extra}")
        if v2g and any(r["vehicles"] == 1000 for r in rows if r["v2g"]):
            _target("default MPC with V2G, 1000 vehicles", next(r["evopt_s"] for r in rows if r["v2g"] and
                                                                  r["vehicles"] == 1000), 5.0)
        if not v2g and any(r["vehicles"] == 4000 for r in rows):
            _target("default MPC, 4000 vehicles", next(r["evopt_s"] for r in rows if r["vehicles"] == 4000), 5.0)
    return rows


def _warm_up() -> None:
    """The first call's one-off costs (numba's cached simplex loaded, OR-tools imported), timed apart so
    that the first size's row is the solve's alone."""
    from evopt.station import netsimplex

    start = time.perf_counter()
    netsimplex.warm()
    flow.solve_flow({"veh": np.zeros(1, int), "step": np.zeros(1, int), "upper": np.ones(1), "need": np.ones(1),
                     "n_i": np.ones(1, int)}, np.ones(1), 1.0, 1.0, 1)
    print(f"first call (the compiled simplex loaded, OR-tools imported): {time.perf_counter() - start:.2f} s, "
          "not in the rows")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--job", choices=["plain", "v2g", "mpc", "growth"], default="plain",
                        help="which day (default plain; growth: the V2G day's growth over --seeds days)")
    parser.add_argument("--seeds", type=int, default=10, help="growth: the generator's days (default 10)")
    parser.add_argument("--sizes", type=int, nargs="+", default=None,
                        help="vehicles (default 500-4000; v2g and mpc: 300-4000)")
    parser.add_argument("--ipm", action="store_true", help="also time the direct model by HiGHS's IPM without crossover")
    parser.add_argument("--lp-max", type=int, default=1000, help="v2g: the direct LP up to this size (default 1000)")
    parser.add_argument("--evopt-lp-max", type=int, default=300,
                        help="v2g: evopt's LP path up to this size (default 300: it takes 161 s at 1000)")
    parser.add_argument("--cold-max", type=int, default=4000,
                        help="v2g: also from the simplex's artificial start up to this size (default 4000)")
    parser.add_argument("--repeats", type=int, default=3, help="v2g: evopt's day this many times, the median (default 3)")
    parser.add_argument("--mpc-v2g-max", type=int, default=2000, help="mpc: with V2G up to this size (default 2000)")
    parser.add_argument("--record", type=Path, default=None, help="write the rows as JSON")
    args = parser.parse_args()
    if args.sizes is None:
        args.sizes = {"plain": [500, 1000, 2000, 4000], "growth": [1000, 4000]}.get(args.job, [300, 1000, 2000, 4000])
    _warm_up()
    rows = {"plain": bench_plain, "v2g": bench_v2g, "mpc": bench_mpc, "growth": bench_growth}[args.job](args)
    if args.record is not None:
        record(args.record, {"benchmark": f"benchmarks/bench_large_station.py --job {args.job}", "rows": rows})


if __name__ == "__main__":
    main()
