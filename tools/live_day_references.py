"""References for the zoo's live_day instances: the same day through the offline engine, and its optimum.

For each ACN date below, the day's inputs as the live_day kind builds them (session_day_inputs over
24 h, the drivers' stated inputs as what is known) are run through evopt.schedule_day (its default
window solver, the minimum-cost flow, as the live station's) with the same policy (MPC, every arrival planned with everyone present, 30-minute restarts): the engine that
knows the whole day's table in advance and re-plans at its restarts and where the plan meets the
truth. The live station must reach the same energy and cost from the events alone (it shares only
the window LP with schedule_day). The offline optimum with the truth is solved by tests/direct_lp.py
(scipy.optimize.linprog, no code shared with evopt.station.builders): no online run delivers more.

Run: python tools/live_day_references.py [DATE ...]
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from direct_lp import solve_direct  # noqa: E402
from evopt.demand.sessions import get_predictor  # noqa: E402
from evopt.station.model import prepare_day  # noqa: E402
from evopt.station.policies import MPC  # noqa: E402
from evopt.station.real_days import bundled_sessions  # noqa: E402
from evopt.station.schedule import schedule_day  # noqa: E402
from evopt.station.unfolding import with_known  # noqa: E402
from evopt.station.value import session_day_inputs  # noqa: E402

DAYS = ("2021-07-22", "2021-06-15")


def main(days: list[str]) -> None:
    log = bundled_sessions("acn")
    for d in days or DAYS:
        date = pd.Timestamp(d).tz_localize(log.zone)
        station, vehicles, series = session_day_inputs(log, date, hours=24)
        hist = log.vehicles[log.vehicles.departure <= date]
        known = with_known(vehicles, get_predictor("stated").fit(hist).predict(vehicles))
        ref = schedule_day(station, known, series, policy=MPC(admit="arrival"), resolution="5min", past_end="cut")
        opt = solve_direct(prepare_day(station, vehicles, series, resolution="5min", past_end="cut"), v2g=False,
                           details=True)
        print(f"# acn {d}: {len(vehicles)} sessions, capacity {station.capacity_kw:.6g} kW")
        print(f"delivered_kwh = {ref.vehicles.delivered_kwh.sum():.9g}   # schedule_day, stated inputs")
        print(f"cost = {ref.costs['ev']:.9g}")
        lp = schedule_day(station, known, series, policy=MPC(admit="arrival"), resolution="5min", past_end="cut",
                          solver="HIGHS")
        print(f"offline optimum (direct LP, truth): delivered_kwh = {opt['delivered_kwh']:.9g}")
        print(f"the same through the window LPs (solver='HIGHS'): delivered_kwh = {lp.vehicles.delivered_kwh.sum():.9g}, "
              f"cost = {lp.costs['ev']:.9g} (ties: another optimum of some windows)")


if __name__ == "__main__":
    main(sys.argv[1:])
