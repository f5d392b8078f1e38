"""References for the zoo's session_day instances: the offline optimum by an independent formulation.

For each (source, date, site, resolution) below, the day's inputs as evopt.station.value.session_day
builds them (session_day_inputs: the truth, the PG&E tariff, the capacity at half the uncontrolled
peak) on evopt's step grid (evopt.station.model.prepare_day) are solved by tests/direct_lp.py, which
builds the LP row by row with scipy.sparse and solves it with scipy.optimize.linprog (HiGHS through
scipy, not cvxpy; no code shared with evopt.station.builders). Prints the offline energy and cost for
each instance's reference.toml.

Run: python tools/session_day_references.py [DATE ...]   (ACN dates; "dundee:DATE" for the Dundee hub)
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from direct_lp import solve_direct  # noqa: E402
from evopt.station.model import prepare_day  # noqa: E402
from evopt.station.real_days import DUNDEE_HUB, bundled_sessions  # noqa: E402
from evopt.station.value import session_day_inputs  # noqa: E402

DAYS = ("2021-07-06", "2021-07-22", "2021-07-29", "dundee:2018-06-01")


def main(days: list[str]) -> None:
    for d in days or DAYS:
        source, date = d.split(":") if ":" in d else ("acn", d)
        log = bundled_sessions(source)
        site, resolution = (DUNDEE_HUB, "1min") if source == "dundee" else (None, "5min")
        station, vehicles, series = session_day_inputs(log, pd.Timestamp(date), site=site, resolution=resolution)
        day = prepare_day(station, vehicles, series, resolution=resolution, past_end="cut")
        ref = solve_direct(day, v2g=False, details=True)
        print(f"# {source} {date}: {len(vehicles)} sessions, capacity {station.capacity_kw:.6g} kW")
        print(f"offline_delivered_kwh = {ref['delivered_kwh']:.9g}")
        print(f"offline_ev_cost = {ref['ev_cost']:.9g}")


if __name__ == "__main__":
    main(sys.argv[1:])
