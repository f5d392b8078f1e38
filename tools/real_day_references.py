"""References for the zoo's real-day instances: the offline optimum by an independent formulation.

For each real day of evopt.station.real_days.real_day_table, the day's inputs on evopt's step grid
(evopt.station.model.prepare_day: the same sessions, ports and tariff) are solved by
tests/direct_lp.py, which builds the LP row by row with scipy.sparse and solves it with
scipy.optimize.linprog (HiGHS through scipy, not cvxpy; no code shared with evopt.station.builders).
Prints the TOML lines for each instance's reference.toml.

Run: python tools/real_day_references.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from direct_lp import solve_direct  # noqa: E402
from evopt.station.model import prepare_day  # noqa: E402
from evopt.station.real_days import DUNDEE_HUB, bundled_sessions, busiest_days, real_day  # noqa: E402


def main() -> None:
    acn, dundee = bundled_sessions("acn"), bundled_sessions("dundee")
    days = [(acn, d, None, "5min") for d in busiest_days(acn, 5)]
    days += [(dundee, d, DUNDEE_HUB, "1min") for d in busiest_days(dundee, 1, weekdays=False, site=DUNDEE_HUB)]
    for log, date, site, resolution in days:
        run = real_day(log, date, site=site, resolution=resolution)
        day = prepare_day(run["station"], run["vehicles"], run["series"], resolution=resolution, past_end="cut")
        ref = solve_direct(day, v2g=False, details=True)
        print(f"# {site or 'ACN JPL'} {pd.Timestamp(date).date()}: capacity {run['station'].capacity_kw:.6g} kW")
        print(f"offline_ev_cost = {ref['ev_cost']:.9g}")
        print(f"offline_delivered_kwh = {ref['delivered_kwh']:.9g}")


if __name__ == "__main__":
    main()
