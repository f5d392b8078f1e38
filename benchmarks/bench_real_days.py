"""Real charging days (issue 12): the default rolling policy against the offline optimum and uncontrolled.

The five busiest ACN-Data weekdays (JPL, 2021) and the Dundee rapid hub's busiest day (2018), each
with its chargers as port groups, PG&E's EV time-of-use tariff and a capacity at half the
uncontrolled peak (evopt.station.real_days). Prints, per day, the energy and cost of each, the
ratios the issue's bars are on (energy >= 0.99 x offline, cost per kWh <= 1.05 x offline, never
worse than uncontrolled on both) and the policy's time beside the offline LP's.

Run: python benchmarks/bench_real_days.py
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from evopt.station.real_days import real_day_table  # noqa: E402


def main() -> int:
    t = real_day_table()
    ok = True
    for r in t.itertuples():
        good = r.energy_ratio >= 0.99 and r.cost_per_kwh_ratio <= 1.05 and not r.worse_than_uncontrolled
        ok &= good
        print(f"{r.site:28s} {r.date} {r.vehicles:4d} sessions, {r.capacity_kw:7.2f} kW: "
              f"offline {r.offline_delivered_kwh:8.2f} kWh {r.offline_cost:8.2f} $ ({r.offline_seconds:.2f} s); "
              f"mpc {r.policy_delivered_kwh:8.2f} kWh {r.policy_cost:8.2f} $ ({r.policy_seconds:.2f} s = "
              f"{r.policy_seconds / r.offline_seconds:.0f} x offline); uncontrolled {r.uncontrolled_delivered_kwh:8.2f} kWh "
              f"{r.uncontrolled_cost:8.2f} $ -> energy {r.energy_ratio:.4f}, cost/kWh {r.cost_per_kwh_ratio:.4f} "
              f"{'ok' if good else 'MISS'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
