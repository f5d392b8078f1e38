"""The value of prediction (issue 20): real days planned on what the operator knows.

Prints (1) each session predictor's errors on the bundled ACN months (every day after a 14-day
warm-up, each fitted only on the sessions that ended before it), by month, with the per-user
predictor's ratios to the driver's stated inputs; (2) the value-of-prediction table (offline with the
truth, MPC with the truth, each predictor with evopt's MPC, its interval and scenario MPCs and the peers, and
uncontrolled) over every eligible ACN weekday (>= 10 sessions; capacity at half the uncontrolled
peak) and, with ``--dundee``, the Dundee rapid hub's days on the site-history predictor: per day and
its distribution (min / median / max); (3) the issue's targets, each with ok or MISS.

Run: python benchmarks/bench_value_of_prediction.py [--days N] [--dundee | --only acn|dundee] [--policies a,b]
     [--workers K] [--early-share] [--uniform-share]
(``--days`` keeps the first N eligible days; ``--workers`` (default 2) runs the days in parallel;
``--early-share`` compares the interval MPC's early-charging weight of 1 and 10 instead;
``--uniform-share`` compares the scenario MPC's uniform share of 0, 0.02, 0.1 and 0.3 by month.)
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pandas as pd  # noqa: E402

from evopt.demand.sessions import prediction_errors, rolling_predictions  # noqa: E402
from evopt.station.policies import IntervalMPC, ScenarioMPC  # noqa: E402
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
    ap.add_argument("--dundee", action="store_true", help="the Dundee hub's days too")
    ap.add_argument("--only", choices=("acn", "dundee"), help="one log's table only (no predictor errors)")
    ap.add_argument("--policies", default=None,
                    help="comma-separated subset of the table's policies (default all: " + ",".join(default_policies()) + ")")
    ap.add_argument("--early-share", action="store_true")
    ap.add_argument("--uniform-share", action="store_true")
    ap.add_argument("--workers", type=int, default=2, help="processes to run the days in (default 2)")
    args = ap.parse_args()
    if args.uniform_share:
        pols = {f"scenario-mpc-{u:g}": ScenarioMPC(uniform_share=u, name=f"scenario-mpc-{u:g}")
                for u in (0.0, 0.02, 0.1, 0.3)}
        t = value_of_prediction("acn", max_days=args.days, policies=pols, progress=True, workers=args.workers)
        t["month"] = t.date.str[:7]
        off = t[t.policy == "offline"].groupby("month").delivered_kwh.sum()
        by = t.groupby(["information", "policy", "month"]).delivered_kwh.sum().unstack()
        print("energy against the offline optimum's, by month (choose on May and June, July held out)")
        print((by / off).round(4).to_string())
        print(value_summary(t).round(4).to_string())
        return 0
    if args.early_share:
        pols = {"interval-mpc-1": IntervalMPC(early_share=1.0, name="interval-mpc-1"),
                "interval-mpc-10": IntervalMPC(early_share=10.0, name="interval-mpc-10")}
        t = value_of_prediction("acn", max_days=args.days or 10, policies=pols, progress=True,
                                workers=args.workers)
        print(value_summary(t).round(4).to_string())
        return 0
    every = default_policies()
    chosen = list(every) if args.policies is None else args.policies.split(",")
    unknown = [p for p in chosen if p not in every]
    if unknown or "scenario-mpc" not in chosen:
        print(f"--policies: {unknown[0] + ' is not one of ' + ','.join(every) if unknown else 'needs scenario-mpc'}")
        return 2
    pols = {k: every[k] for k in chosen}
    sources = [args.only] if args.only else ["acn"] + (["dundee"] if args.dundee else [])
    if not args.only:
        predictor_errors()
    tables = [(src, value_of_prediction(src, max_days=args.days, progress=True, workers=args.workers, policies=pols))
              for src in sources]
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
        ours = "scenario-mpc"
        wide_cost = t.pivot_table(index="date", columns=["information", "policy"], values="cost_per_kwh_ratio",
                                  sort=False)
        best = summary.loc[(info, ours)]
        days_ok = int((wide[(info, ours)] >= 0.97).sum())
        good = best.energy_total_ratio >= 0.97 and best.cost_per_kwh_median <= 1.05
        ok &= good
        print(f"target: {info} inputs, {ours}: energy over the days {best.energy_total_ratio:.4f} (>= 0.97; "
              f"{days_ok} of {len(wide)} days >= 0.97, min {best.energy_min:.4f}), cost/kWh median "
              f"{best.cost_per_kwh_median:.4f} (<= 1.05; {int((wide_cost[(info, ours)] <= 1.05).sum())} days <= 1.05, "
              f"max {best.cost_per_kwh_max:.4f}) {'ok' if good else 'MISS'}")
        for peer in ("llf", "edf", "round-robin", "acn-adaptive"):
            if (info, peer) in wide:
                d = wide[(info, ours)] - wide[(info, peer)]
                print(f"  {info}: {ours} against {peer}: at least as much energy on {int((d >= -1e-4).sum())} of "
                      f"{len(d)} days; margin min {d.min() * 100:+.2f} / median {d.median() * 100:+.2f} points, over "
                      f"the days {(best.energy_total_ratio - summary.loc[(info, peer)].energy_total_ratio) * 100:+.2f}")
        if source == "acn":
            lr = summary.loc[(learnt, ours)]
            better = lr.energy_total_ratio > best.energy_total_ratio and lr.cost_per_kwh_median < best.cost_per_kwh_median
            ok &= better
            print(f"target: learnt strictly better than stated: energy {lr.energy_total_ratio:.4f} vs "
                  f"{best.energy_total_ratio:.4f}, cost/kWh median {lr.cost_per_kwh_median:.4f} vs "
                  f"{best.cost_per_kwh_median:.4f} {'ok' if better else 'MISS'}")
        for peer in ("llf", "edf"):
            if (learnt, peer) not in summary.index:
                continue
            lr = summary.loc[(learnt, ours)]
            p = summary.loc[(learnt, peer)]
            margin = lr.energy_total_ratio - p.energy_total_ratio
            d = wide[(learnt, ours)] - wide[(learnt, peer)]
            ok &= margin >= 0.02
            print(f"target: learnt + {ours} >= {peer} + 2 points: {margin * 100:+.2f} points over the days "
                  f"(median day {d.median() * 100:+.2f}, at least as much on {int((d >= -1e-4).sum())} of {len(d)} days) "
                  f"{'ok' if margin >= 0.02 else 'MISS'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
