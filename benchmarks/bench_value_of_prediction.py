"""The value of prediction (issue 20): real days planned on what the operator knows.

Prints (1) each session predictor's errors on the bundled ACN months (every day after a 14-day
warm-up, each fitted only on the sessions that ended before it), by month, with the per-user
predictor's ratios to the driver's stated inputs; (2) the value-of-prediction table (offline with the
truth, MPC with the truth, each predictor with evopt's MPC, its interval MPC and the peers, and
uncontrolled) over every eligible ACN weekday (>= 10 sessions; capacity at half the uncontrolled
peak) and, with ``--dundee``, the Dundee rapid hub's days on the site-history predictor: per day and
its distribution (min / median / max); (3) the issue's targets, each with ok or MISS.

Run: python benchmarks/bench_value_of_prediction.py [--days N] [--dundee] [--early-share]
(``--days`` keeps the first N eligible days; the full ACN run takes about half an hour on 2 cores;
``--early-share`` compares the interval MPC's early-charging weight of 1 and 10 instead.)
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pandas as pd  # noqa: E402

from evopt.demand.sessions import prediction_errors, rolling_predictions  # noqa: E402
from evopt.station.policies import IntervalMPC  # noqa: E402
from evopt.station.real_days import bundled_sessions  # noqa: E402
from evopt.station.value import default_policies, value_of_prediction, value_summary  # noqa: E402

pd.set_option("display.width", 200)
pd.set_option("display.max_columns", 20)


def predictor_errors() -> dict:
    v = bundled_sessions("acn").vehicles
    out = {}
    for name in ("stated", "site", "user", "range", "blend"):
        rolled = rolling_predictions(v, name)
        by_month = prediction_errors(rolled, "month")
        whole = prediction_errors(rolled, "all").iloc[0]
        out[name] = whole
        print(f"\n{name}: {int(whole.sessions)} sessions")
        print(by_month.round(3).to_string())
    s, u = out["stated"], out["user"]
    ratio_e = u.energy_mae_kwh / s.energy_mae_kwh
    ratio_d = u.departure_mae_h / s.departure_mae_h
    print(f"\nuser history / stated: energy MAE {u.energy_mae_kwh:.2f} / {s.energy_mae_kwh:.2f} kWh = {ratio_e:.3f} "
          f"({'ok' if ratio_e <= 0.5 else 'MISS'} <= 0.5); departure MAE {u.departure_mae_h:.2f} / "
          f"{s.departure_mae_h:.2f} h = {ratio_d:.3f} ({'ok' if ratio_d <= 0.5 else 'MISS'} <= 0.5); coverage of the "
          f"80 % intervals: energy {u.energy_coverage:.3f}, departure {u.departure_coverage:.3f}")
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=int, default=None)
    ap.add_argument("--dundee", action="store_true")
    ap.add_argument("--early-share", action="store_true")
    args = ap.parse_args()
    if args.early_share:
        pols = {"interval-mpc-1": IntervalMPC(early_share=1.0, name="interval-mpc-1"),
                "interval-mpc-10": IntervalMPC(early_share=10.0, name="interval-mpc-10")}
        t = value_of_prediction("acn", max_days=args.days or 10, policies=pols, progress=True)
        print(value_summary(t).round(4).to_string())
        return 0
    predictor_errors()
    tables = [("acn", value_of_prediction("acn", max_days=args.days, progress=True))]
    if args.dundee:
        tables.append(("dundee", value_of_prediction("dundee", max_days=args.days, progress=True)))
    ok = True
    for source, t in tables:
        print(f"\n{source}: by day (energy and cost per kWh against the offline optimum with the truth)")
        wide = t.pivot_table(index="date", columns=["information", "policy"], values="energy_ratio", sort=False)
        print(wide.round(4).to_string())
        summary = value_summary(t)
        print(f"\n{source}: distribution over {t.date.nunique()} days")
        print(summary.round(4).to_string())
        info = "stated" if source == "acn" else "site"
        learnt = "user" if source == "acn" else "site"
        best = summary.loc[(info, "interval-mpc")]
        good = best.energy_min >= 0.97 and best.cost_per_kwh_max <= 1.05
        ok &= good
        print(f"target: {info} inputs, interval MPC: energy min {best.energy_min:.4f} (>= 0.97), cost/kWh max "
              f"{best.cost_per_kwh_max:.4f} (<= 1.05) {'ok' if good else 'MISS'}")
        if source == "acn":
            lr = summary.loc[(learnt, "interval-mpc")]
            better = lr.energy_total_ratio > best.energy_total_ratio and lr.cost_per_kwh_median <= best.cost_per_kwh_median
            ok &= better
            print(f"target: learnt strictly better than stated: energy {lr.energy_total_ratio:.4f} vs "
                  f"{best.energy_total_ratio:.4f}, cost/kWh median {lr.cost_per_kwh_median:.4f} vs "
                  f"{best.cost_per_kwh_median:.4f} {'ok' if better else 'MISS'}")
            for peer in ("llf", "edf"):
                p = summary.loc[(learnt, peer)]
                margin = lr.energy_total_ratio - p.energy_total_ratio
                ok &= margin >= 0.02
                print(f"target: learnt + interval MPC >= {peer} + 2 points: {margin * 100:+.2f} points "
                      f"{'ok' if margin >= 0.02 else 'MISS'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
