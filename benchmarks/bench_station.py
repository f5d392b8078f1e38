"""Station speed (issues 5 and 23): evopt's default path (the flows, issue 23) and its cvxpy + HiGHS
LP against the same LP built directly for highspy.

- one window, 600 vehicles x 180 steps (1 minute): evopt's default path (the min-cost flow; with V2G
  the network simplex) and its LP path (cvxpy canonicalisation + HiGHS, ``solver="HIGHS"``) vs a
  direct sparse model passed to highspy; the ratios are printed and the optima must agree to 1e-6;
- the same with V2G (cumulative-energy floors);
- the thesis day (1000 vehicles, 780 steps, the station's storage): each policy, with and without V2G
  (Table 4.3's tests; offline with V2G is test 3's day), beside the offline day, by the default path
  (``path`` says which); the LP path with HiGHS presolve on and off for the rolling V2G day (the
  default, off, is chosen by this measurement).
  Before the sound policies (issue 12) the plain rolling window took 2.4 s (13.0 s with V2G) here.

Run: python benchmarks/bench_station.py [--quick]
"""

from __future__ import annotations

import argparse
from pathlib import Path
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import scipy.sparse as sp  # noqa: E402

import evopt  # noqa: E402
from _timing import median_time  # noqa: E402
from evopt.station.model import prepare_day  # noqa: E402


def instance(n=600, steps=180, seed=0):
    rng = np.random.default_rng(seed)
    t0 = pd.Timestamp("2025-01-31 09:00")
    idx = pd.date_range(t0, periods=steps // 5, freq="5min")
    series = pd.DataFrame({"price_per_kwh": rng.uniform(-0.02, 0.2, len(idx)), "load_kw": 500.0, "pv_kw": 0.0},
                          index=idx)
    arrival = t0 + pd.to_timedelta(rng.integers(0, steps // 2, n), "min")
    departure = arrival + pd.to_timedelta(rng.integers(30, steps // 2, n), "min")
    vehicles = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(n)], "arrival": arrival, "departure": departure,
                             "energy_kwh": rng.uniform(0.5, 3.0, n)})
    station = evopt.Station(slots=n, slot_kw=7.0, capacity_kw=0.5 * n * 7.0)
    return station, vehicles, series


def direct_highspy(day, v2g: bool, options: dict | None = None) -> float:
    """The single-window LP as one sparse model for highspy (variables: cells, shortfalls, cumulative)."""
    import highspy

    v = day.vehicles
    dt, T = day.dt_h, day.steps
    first, end = v.first_step.to_numpy(), v.end_step.to_numpy()
    n_i = end - first
    veh = np.repeat(np.arange(len(v)), n_i)
    offs = np.r_[0, np.cumsum(n_i)[:-1]]
    step = first[veh] + np.arange(len(veh)) - offs[veh]
    nc, nv = len(veh), len(v)
    max_kw = v.max_kw.to_numpy()
    demand = v.energy_kwh.to_numpy()
    big = 1e3 * (np.abs(day.price).max() + 1)
    cost = np.r_[dt * day.price[step], np.full(nv, big)]
    lower = np.r_[np.where(v2g, -max_kw[veh], 0.0), np.zeros(nv)]
    upper = np.r_[max_kw[veh], demand]
    # rows: energy per vehicle (= demand), EV power per step (within +-capacity)
    rows = [sp.hstack([sp.csr_matrix((np.full(nc, dt), (veh, np.arange(nc))), shape=(nv, nc)), sp.eye(nv)]),
            sp.hstack([sp.csr_matrix((np.ones(nc), (step, np.arange(nc))), shape=(T, nc)), sp.csr_matrix((T, nv))])]
    rl = [demand, np.full(T, -day.station.capacity_kw)]
    ru = [demand, np.full(T, day.station.capacity_kw)]
    if v2g:
        # cumulative energy e (bounded below by 0), e_c - e_(c-1) - dt p_c = 0
        same = np.r_[False, veh[1:] == veh[:-1]]
        D = sp.csr_matrix((np.r_[np.ones(nc), -np.ones(same.sum())],
                           (np.r_[np.arange(nc), np.flatnonzero(same)], np.r_[np.arange(nc), np.flatnonzero(same) - 1])),
                          shape=(nc, nc))
        rows = [sp.hstack([r, sp.csr_matrix((r.shape[0], nc))]) for r in rows]
        rows.append(sp.hstack([-dt * sp.eye(nc), sp.csr_matrix((nc, nv)), D]))
        rl.append(np.zeros(nc))
        ru.append(np.zeros(nc))
        cost = np.r_[cost, np.zeros(nc)]
        lower = np.r_[lower, np.zeros(nc)]
        upper = np.r_[upper, demand[veh]]
    A = sp.vstack(rows).tocsc()
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    for key, value in (options or {}).items():
        h.setOptionValue(key, value)
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = A.shape[1], A.shape[0]
    lp.col_cost_, lp.col_lower_, lp.col_upper_ = cost, lower, upper
    lp.row_lower_, lp.row_upper_ = np.concatenate(rl), np.concatenate(ru)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_, lp.a_matrix_.index_, lp.a_matrix_.value_ = A.indptr, A.indices, A.data
    h.passModel(lp)
    h.run()
    assert h.getModelStatus() == highspy.HighsModelStatus.kOptimal
    const = dt * float(day.price @ (day.load_kw - day.pv_kw))
    return h.getInfo().objective_function_value + const


def bench_single(v2g: bool) -> bool:
    station, vehicles, series = instance()
    day = prepare_day(station, vehicles, series, end=series.index[0] + pd.Timedelta("180min"))
    kw = dict(policy="single", v2g=v2g, end=series.index[0] + pd.Timedelta("180min"))
    t_direct = median_time(lambda: direct_highspy(day, v2g), 3)
    t_ours = median_time(lambda: evopt.schedule_day(station, vehicles, series, **kw), 3)
    t_lp = median_time(lambda: evopt.schedule_day(station, vehicles, series, solver="HIGHS", **kw), 3)
    res = evopt.schedule_day(station, vehicles, series, **kw)
    lp = evopt.schedule_day(station, vehicles, series, solver="HIGHS", **kw).cost
    ref = direct_highspy(day, v2g)
    ok = all(abs(x - ref) <= 1e-6 * max(1.0, abs(ref)) for x in (res.cost, lp))
    print(f"600 vehicles x 180 steps{' with V2G' if v2g else ''}: evopt {t_ours:.2f} s ({res.path}), its LP path "
          f"(cvxpy + HiGHS) {t_lp:.2f} s, direct highspy {t_direct:.2f} s -> ratios {t_ours / t_direct:.2f} and "
          f"{t_lp / t_direct:.2f}; optima {res.cost:.6f}, {lp:.6f} vs {ref:.6f} ({'agree' if ok else 'DIFFER'})")
    return ok


def bench_day(quick: bool) -> dict:
    """The thesis day by every policy, each beside the offline LP's time (the ratio is printed);
    returns the times [s] and LP counts by policy and V2G."""
    from evopt.station import MPC

    sc = evopt.thesis_day()
    kw = dict(horizon=sc.horizon, restart=sc.restart, progress=False)
    policies = {"thesis": "thesis", "mpc-immediate": MPC(horizon=sc.horizon, restart=sc.restart, admit="immediate")}
    if not quick:
        policies["mpc-auto"] = MPC(horizon=sc.horizon, restart=sc.restart)
    out: dict = {}
    for v2g in (False, True):
        start = time.perf_counter()
        off = evopt.schedule_day(sc.station, sc.vehicles, sc.series, policy="offline", v2g=v2g, **kw)
        t_off = time.perf_counter() - start
        out[f"offline{'-v2g' if v2g else ''}"] = {"seconds": t_off, "solves": len(off.solves), "path": off.path}
        print(f"thesis day, offline      {' V2G' if v2g else '    '}: {t_off:6.2f} s ({off.path}), cost {off.cost:.3f} $")
        for name, policy in policies.items():
            if name == "mpc-auto" and v2g:
                continue  # 529 LPs with V2G: minutes
            start = time.perf_counter()
            res = evopt.schedule_day(sc.station, sc.vehicles, sc.series, policy=policy, v2g=v2g, **kw)
            t = time.perf_counter() - start
            out[f"{name}{'-v2g' if v2g else ''}"] = {"seconds": t, "solves": len(res.solves), "path": res.path}
            print(f"thesis day, {name:13s}{' V2G' if v2g else '    '}: {t:6.2f} s ({len(res.solves)} solves, {res.path}, "
                  f"solver "
                  f"{res.solves.seconds.sum():.2f} s) = {t / t_off:.1f} x offline; cost {res.cost:.3f} $ "
                  f"({res.cost / off.cost:.4f} x offline)")
    for presolve in ("off", "on"):
        start = time.perf_counter()
        evopt.schedule_day(sc.station, sc.vehicles, sc.series, policy=policies["mpc-immediate"], v2g=True,
                           solver_options={"presolve": presolve}, **kw)
        print(f"thesis day, mpc-immediate V2G, the LP path, HiGHS presolve {presolve:3s}: "
              f"{time.perf_counter() - start:.2f} s")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--record", type=Path, default=None,
                        help="write the thesis day's times as JSON (docs/_measured/station_speed.json is what "
                             "docs/station.md shows)")
    args = parser.parse_args()
    ok = bench_single(False) & bench_single(True)
    day = bench_day(args.quick)
    if args.record is not None:
        from _timing import record

        record(args.record, {"benchmark": "benchmarks/bench_station.py", "thesis_day": day})
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
