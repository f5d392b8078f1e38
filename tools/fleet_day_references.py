"""References for the zoo's fleet_station_days_direct: each synthetic station-day's offline optimum by an
independent formulation (tests/direct_lp.py: the LP built row by row with scipy.sparse and solved by
scipy.optimize.linprog, no code shared with evopt.station.builders). Prints the reference.toml checks.

Run: python tools/fleet_day_references.py
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from direct_lp import solve_direct  # noqa: E402
from evopt.fleet import synthetic_station_day  # noqa: E402
from evopt.station.model import prepare_day  # noqa: E402


def main() -> None:
    inputs = tomllib.loads((ROOT / "problems" / "fleet_station_days_direct" / "scenario.toml").read_text())["inputs"]
    for k, n in enumerate(inputs["sizes"]):
        sd = synthetic_station_day(f"day-{k}", int(n), seed=int(inputs["seed"]))
        ref = solve_direct(prepare_day(sd.station, sd.vehicles, sd.series), v2g=False, details=True)
        print(f'[[check]]\nmetric = "cost_ev.{k}"\nvalue = {ref["ev_cost"]:.9g}\nrtol = 1e-6')
        print(f'[[check]]\nmetric = "delivered_kwh.{k}"\nvalue = {ref["delivered_kwh"]:.9g}\nrtol = 1e-6')


if __name__ == "__main__":
    main()
