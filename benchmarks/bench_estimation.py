"""Estimation speed and calibration (issue 4 targets), each printed as a ratio against its baseline.

- state estimation: an 1800-sample trip under 50 ms; a 24-hour 1 Hz log (86,400 samples) under 2 s;
- stage A's least-squares solve on 1,000,000 rows within 2x numpy.linalg.lstsq on the same matrix;
- ``--coverage``: over 200 seeded replications the 95 % intervals of stages A and B cover the
  truth 92-98 % of the time, for the thesis's f_rc 0.0010 and a realistic 0.010 (about 1 minute).

Run: python benchmarks/bench_estimation.py [--coverage] [--reps 200]; exits 1 if a target is missed.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import evopt  # noqa: E402
from _timing import median_time  # noqa: E402
from evopt.estimation.lsq import solve_weighted  # noqa: E402
from evopt.estimation.parameters import road_load_rows  # noqa: E402


def repeated_wltc(times: int) -> pd.DataFrame:
    w = evopt.load_cycle("wltc_3b")
    v = np.concatenate([w.speed_mps.to_numpy()[:-1]] * times + [w.speed_mps.to_numpy()[-1:]])
    return pd.DataFrame({"time_s": np.arange(len(v), dtype=float), "speed_mps": v})


def bench_state_estimation() -> bool:
    ok = True
    for label, trip, target in (("1800-sample WLTC", "wltc_3b", 0.050), ("24 h at 1 Hz (86,400)", repeated_wltc(48), 2.0)):
        m = evopt.synthesize_measurements("bmw-i3-120ah", trip, seed=1)
        est = evopt.estimate_states(m)
        t = median_time(lambda: evopt.estimate_states(m), 5 if len(m.table) < 10_000 else 3)
        ok &= t < target
        print(f"state estimation, {label:24s}: {t * 1e3:8.1f} ms ({est.iterations} iterations, "
              f"J/dof {est.J / est.dof:.3f}); target {target * 1e3:.0f} ms -> ratio {t / target:.2f}")
    return ok


def bench_stage_a_solve(rows: int = 1_000_000) -> bool:
    rng = np.random.default_rng(0)
    # stage A's regressors at their real scales (N s, N s, m^2/s) and row weights
    A = np.column_stack([1500 * rng.normal(0, 3, rows), 1500 * 9.8 * rng.uniform(5, 15, rows),
                         rng.uniform(50, 3000, rows)])
    sd = 50 + 0.02 * np.abs(A @ [1.1, 0.01, 0.74])
    y = A @ [1.1, 0.01, 0.74] + rng.normal(0, 1, rows) * sd
    w = 1 / sd
    t_lstsq = median_time(lambda: np.linalg.lstsq(A * w[:, None], y * w, rcond=None), 3)
    t_ours = median_time(lambda: solve_weighted(A, y, w, names=("sigma", "f_rc", "f_aero")), 3)
    t_bounded = median_time(lambda: solve_weighted(A, y, w, names=("sigma", "f_rc", "f_aero"),
                                                   lower=np.array([1.0, 0.0, 0.0])), 3)
    ref = np.linalg.lstsq(A * w[:, None], y * w, rcond=None)[0]
    err = float(np.max(np.abs(solve_weighted(A, y, w, names=("a", "b", "c")).p / ref - 1)))
    ratio = t_ours / t_lstsq
    print(f"stage A solve on {rows:,} rows: cvxpy (compressed) {t_ours * 1e3:.0f} ms, with bounds "
          f"{t_bounded * 1e3:.0f} ms; numpy lstsq {t_lstsq * 1e3:.0f} ms -> ratio {ratio:.2f} "
          f"(target <= 2); max relative difference {err:.1e}")
    # end to end on a 1e6-sample log (states given): row building + solve
    m = evopt.synthesize_measurements("bmw-i3-120ah", repeated_wltc(556), seed=2)
    states = evopt.estimate_states(m)
    t_rows = median_time(lambda: road_load_rows(states), 3)
    t_total = median_time(lambda: evopt.estimate_road_load(m, "bmw-i3-120ah", states=states), 3)
    print(f"stage A end to end on a {len(m.table):,}-sample log (states given): {t_total * 1e3:.0f} ms, "
          f"of which building the {len(road_load_rows(states)):,} window rows {t_rows * 1e3:.0f} ms")
    return ratio <= 2.0 and err < 1e-9


def bench_coverage(reps: int) -> bool:
    warnings.simplefilter("ignore", evopt.IdentifiabilityWarning)
    ok = True
    for f_rc in (0.0010, 0.010):
        truth = evopt.load_vehicle("bmw-i3-120ah").replace(sigma=1.10, f_rc=f_rc).with_f_aero(0.7389)
        start = truth.replace(mass_kg=1400.0, f_rc=0.0015)
        ta, tb = np.array([1.10, f_rc, 0.7389]), np.array([truth.mass_kg, f_rc])
        ha, hb, ea, eb = np.zeros(3), np.zeros(2), [], []
        t0 = time.perf_counter()
        for seed in range(reps):
            m = evopt.synthesize_measurements(truth, "wltc_3b", seed=10_000 + seed)
            states = evopt.estimate_states(m)
            a = evopt.estimate_road_load(m, truth, states=states)
            b = evopt.estimate_mass(m, start, states=states)
            ha += (a.ci.low.to_numpy() <= ta) & (ta <= a.ci.high.to_numpy())
            hb += (b.ci.low.to_numpy() <= tb) & (tb <= b.ci.high.to_numpy())
            ea.append(a.estimates.to_numpy())
            eb.append(b.estimates.to_numpy())
        ea, eb = np.array(ea), np.array(eb)
        print(f"\ncoverage of the 95 % intervals over {reps} WLTC 3b replications, f_rc = {f_rc:g} "
              f"({time.perf_counter() - t0:.0f} s)")
        for stage, names, hits, est, true in (("A", ("sigma", "f_rc", "f_aero"), ha, ea, ta),
                                              ("B", ("mass_kg", "f_rc"), hb, eb, tb)):
            for j, name in enumerate(names):
                cov = hits[j] / reps
                ok &= 0.92 <= cov <= 0.98
                print(f"  stage {stage} {name:8s} coverage {cov:6.1%}  bias {100 * (est[:, j].mean() / true[j] - 1):+7.3f} %"
                      f"  sd {100 * est[:, j].std() / true[j]:6.3f} %  {'ok' if 0.92 <= cov <= 0.98 else 'OUTSIDE 92-98 %'}")
    return ok


def bench_battery_map() -> bool:
    """The battery-side MAP fit (priors, noise scale re-estimated) against plain least squares on the
    same 30 real drives; target: at most 3x (the MAP solves 4 small LS problems per linearisation)."""
    from evopt.estimation.battery_model import estimate_battery_model
    from evopt.io import list_trip_logs, load_trip_log

    logs = [load_trip_log(n) for n in list_trip_logs()[::2]]
    veh = evopt.load_vehicle("bmw-i3-120ah").replace(mass_kg=1270.0)
    t_map = median_time(lambda: estimate_battery_model(logs, veh, leave_one_out=False), 3)
    t_ls = median_time(lambda: estimate_battery_model(logs, veh, leave_one_out=False, prior=None), 3)
    ratio = t_map / t_ls
    print(f"battery-side fit, 30 real drives: MAP {t_map * 1e3:.0f} ms, plain LS {t_ls * 1e3:.0f} ms -> ratio "
          f"{ratio:.2f} (target 3)")
    return ratio <= 3.0


def bench_qp_solvers(record_path=None) -> None:
    """The estimators' QPs by Clarabel (interior point, the default) and OSQP (ADMM): time per solve and
    the distance of the answer from scipy's (``lsq_linear`` for the bounded squared loss,
    ``least_squares(loss="huber")`` for Huber), after evopt's polish (which both get)."""
    from scipy.optimize import least_squares, lsq_linear

    rng = np.random.default_rng(3)
    rows = {}
    for label, n, loss, lower in (("squared, 1800 rows, bound free", 1800, "squared", [1.0, 0.0, 0.0]),
                                  ("squared, 1800 rows, bound active", 1800, "squared", [1.0, 0.02, 0.0]),
                                  ("huber, 1800 rows", 1800, "huber", None),
                                  ("huber, 18000 rows", 18000, "huber", None)):
        A = np.column_stack([1500 * rng.normal(0, 3, n), 1500 * 9.8 * rng.uniform(5, 15, n), rng.uniform(50, 3000, n)])
        sd = 50 + 0.02 * np.abs(A @ [1.1, 0.01, 0.74])
        y = A @ [1.1, 0.01, 0.74] + rng.standard_t(3, n) * sd
        w = 1 / sd
        lo = None if lower is None else np.asarray(lower, float)
        if loss == "squared":
            ref = lsq_linear(A * w[:, None], y * w, bounds=(lo, np.inf), tol=1e-14, lsmr_tol="auto").x
        else:
            scale = np.linalg.norm(A * w[:, None], axis=0)
            fit = least_squares(lambda u: (y - A @ (u / scale)) * w, np.linalg.lstsq(A * w[:, None], y * w, rcond=None)[0]
                                * scale, loss="huber", f_scale=1.345, xtol=1e-15, ftol=1e-15, gtol=1e-15)
            ref = fit.x / scale
        for solver in ("CLARABEL", "OSQP"):
            def run():
                return solve_weighted(A, y, w, names=("sigma", "f_rc", "f_aero"), lower=lo, loss=loss, solver=solver)
            fit = run()
            t = median_time(run, 5)
            err = float(np.max(np.abs(np.asarray(fit.p, float) - ref) / np.abs(ref)))
            rows[f"{label}, {solver}"] = {"seconds": t, "max_rel_error": err, "status": fit.status}
            print(f"{label:34s} {solver:8s}: {t * 1e3:7.2f} ms, max relative distance from scipy {err:.1e} "
                  f"({fit.status})")
    if record_path is not None:
        from _timing import record

        record(record_path, {"benchmark": "benchmarks/bench_estimation.py --solvers", "qp_solvers": rows})


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--coverage", action="store_true", help="run the 200-replication Monte Carlo")
    parser.add_argument("--reps", type=int, default=200)
    parser.add_argument("--solvers", action="store_true", help="only the estimators' QPs by Clarabel and OSQP")
    parser.add_argument("--record", default=None, help="with --solvers: write the figures as JSON "
                        "(docs/_measured/qp_solvers.json is what docs/dependencies.md shows)")
    args = parser.parse_args()
    if args.solvers:
        bench_qp_solvers(args.record)
        return 0
    ok = bench_state_estimation()
    ok &= bench_stage_a_solve()
    ok &= bench_battery_map()
    if args.coverage:
        ok &= bench_coverage(args.reps)
    print("\nall targets met" if ok else "\nTARGET MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
