"""References for the zoo's rolling_window instances: the same window solved as the LP of its builders.

Each instance's window (evopt.zoo.rolling_window_case: a real day's state mid-day under MPC) is solved
by the lexicographic station LP (cvxpy and HiGHS: the most energy first, then the least cost), the
formulation evopt used for rolling windows before they were solved as flows. Its total shortfall and
its cost terms (without the site's fixed load and PV) are the references of the flow's. The two share
the builders' terms (each vehicle's deferred-energy rate, the capacity left after the window, the
tie-break's cost per cell), not their formulation or solver.

The window's state (the power the earlier windows committed) is the instance's ``state`` file, so that
the window stays fixed when the flow's path through the earlier windows' non-unique optima changes;
``--freeze`` (re)writes it from the earlier windows as evopt solves them now.

Run: python tools/rolling_window_references.py [--freeze] [INSTANCE ...]
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np

from evopt.station import schedule as engine
from evopt.zoo import rolling_window_case
from evopt.zoo.station import write_window_state

ROOT = Path(__file__).resolve().parents[1] / "problems"


def main(names: list[str]) -> None:
    freeze = "--freeze" in names
    names = [n for n in names if n != "--freeze"]
    folders = [ROOT / n for n in names] if names else sorted(ROOT.glob("rolling_window_*"))
    for folder in folders:
        inputs = tomllib.loads((folder / "scenario.toml").read_text())["inputs"]
        if freeze:
            rows = write_window_state(inputs, folder / inputs.get("state", "state.csv"))
            print(f"# {folder.name}: the earlier windows' power written to {inputs.get('state', 'state.csv')} "
                  f"({rows} cells)")
        day, state, pol, w0, w1 = rolling_window_case(inputs, folder)
        made = []

        class Recorded(engine.StationProblem):
            def __init__(self, *a, **k):
                super().__init__(*a, **k)
                made.append(self)

        engine.StationProblem, plain = Recorded, engine.StationProblem
        try:
            engine.solve_window(day, state, pol, w0, w1, solver_options={"presolve": "off"}, v2g=bool(state.v2g))
        finally:
            engine.StationProblem = plain
        prob = made[-1]
        fixed = day.dt_h * float(day.price[w0:w1] @ (day.load_kw[w0:w1] - day.pv_kw[w0:w1]))
        print(f"# {folder.name}: window steps {w0}-{w1}, {len(prob.builders[2].vehicles)} vehicles, "
              f"{len(prob.solves)} HiGHS solves")
        print(f"shortfall_kwh = {float(prob.shortfall.value):.9g}")
        print(f"objective = {float(prob.cost.value) - fixed:.9g}")
        if state.v2g:
            fleet = prob.builders[2]
            print(f"discharged_kwh = {float(np.maximum(-fleet.power.value, 0.0).sum() * day.dt_h):.9g}")
        assert np.isfinite(prob.cost.value)


if __name__ == "__main__":
    main(sys.argv[1:])
