"""The offline day as a minimum-cost flow: exact, and 20-30x faster than the LP on large stations.

Without storage, V2G, deadlines, grid limits, export prices or extra builders, the offline LP is a
transportation problem: energy flows from each vehicle (its need) through the cells of its stay
(each at most its power x the step) into the steps (each at most the station's capacity x the
step), and a kWh in step t costs that step's price whichever vehicle takes it. The LP's order,
the most energy first and then the least cost, is the maximum flow of least cost, which a network
simplex (OR-tools' ``SimpleMinCostFlow``) solves exactly in integers. Energies are counted in
units of 1e-7 kWh and prices in integer units fine enough that the flow's total cost fits in 64
bits, so the flow's optimum is the LP's to about 1e-7 relative (the tests hold it to 1e-6 against
the LP on random days); each vehicle served but for that rounding has its cells scaled to deliver
its need (to within the rounding where a cell or a step is at its limit: limits are never exceeded).

Measured on this machine (one core, one-minute day 09:00-22:00, capacity 0.15 x n x 7 kW,
``benchmarks/bench_large_station.py``): 4000 vehicles in 1.3 s, where the same LP built directly
for highspy takes 67 s by its dual simplex (and evopt's LP path took 40 s). The flow gives no capacity
shadow prices; ``solver="HIGHS"`` does.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..errors import SolverError

#: energy unit of the flow [kWh]
ENERGY_UNIT_KWH = 1e-7


def available() -> bool:
    """Whether OR-tools' min-cost flow can be imported."""
    try:
        from ortools.graph.python import min_cost_flow  # noqa: F401
    except ImportError:
        return False
    return True


def applicable(day: Any, station: Any, *, v2g: bool, extra: list, offline: bool) -> str | None:
    """None if the day is a transportation problem (module docstring), else why it is not."""
    v = day.vehicles
    reasons = [(not offline, "a rolling policy"), (v2g, "V2G"), (station.storage is not None, "storage"),
               (bool(extra), "extra builders"), (station.pv_curtailable, "curtailable PV"),
               (station.grid_import_kw is not None or station.grid_export_kw is not None, "grid limits"),
               (day.export_price is not None, "an export price"),
               ("label" in v and bool(v["label"].fillna(False).astype(bool).any()), "deadline labels"),
               ("carried_out" in v and bool(v["carried_out"].astype(bool).any()), "vehicles carried past the end")]
    found = [why for cond, why in reasons if cond]
    return ", ".join(found) if found else None


def solve_flow(layout: dict[str, np.ndarray], price: np.ndarray, capacity_kw: float, dt_h: float,
               steps: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """The maximum flow of least cost of one window; returns (cell power [kW], shortfall per
    vehicle [kWh], a solve record). ``layout`` is :meth:`EVFleet.layout`'s."""
    from ortools.graph.python import min_cost_flow

    start = time.perf_counter()
    veh, step, upper, need = layout["veh"], layout["step"], layout["upper"], layout["need"]
    nv = len(need)
    unit = ENERGY_UNIT_KWH
    # floors: a cell or a step never carries more than its limit, whatever the rounding
    cell_cap = np.floor(upper * dt_h / unit * (1 + 1e-12)).astype(np.int64)
    supply = np.round(np.maximum(need, 0.0) / unit).astype(np.int64)
    step_cap = np.full(steps, int(np.floor(capacity_kw * dt_h / unit)), dtype=np.int64)
    # the cost unit: as fine as 64-bit totals allow (the flow's cost is at most supply x |price|)
    top = max(float(np.abs(price).max()), 1e-12) * max(int(supply.sum()), 1)
    scale = min(1e9, 2e18 / top)
    cost = np.round(price[step] * scale).astype(np.int64)
    flow = min_cost_flow.SimpleMinCostFlow()
    sink = nv + steps
    tails = np.concatenate([veh, nv + np.arange(steps)])
    heads = np.concatenate([nv + step, np.full(steps, sink)])
    arcs = flow.add_arcs_with_capacity_and_unit_cost(tails, heads, np.concatenate([cell_cap, step_cap]),
                                                     np.concatenate([cost, np.zeros(steps, np.int64)]))
    flow.set_nodes_supplies(np.arange(sink + 1), np.concatenate([supply, np.zeros(steps, np.int64),
                                                                 [-int(supply.sum())]]))
    status = flow.solve_max_flow_with_min_cost()
    if status != flow.OPTIMAL:
        raise SolverError(f"min-cost flow: status {status}")
    cells = flow.flows(arcs)[:len(veh)].astype(float)
    got = np.bincount(veh, weights=cells, minlength=nv)
    power = cells * unit / dt_h
    # a vehicle served but for the units' rounding (at most one unit a cell) gets its need: scaled to
    # it, but never past a cell's power limit or a step's capacity (the limits are hard, the last
    # 1e-7 kWh of a need is not)
    full = got >= supply - layout["n_i"] - 1
    ratio = np.where(full & (got > 0), need / np.maximum(got * unit, 1e-300), 1.0)
    power = np.minimum(power * ratio[veh], upper)
    per_step = np.bincount(step, weights=power, minlength=steps)
    over = np.where(per_step > capacity_kw, capacity_kw / np.maximum(per_step, 1e-300), 1.0)
    power = power * over[step]
    short = np.where(full, 0.0, np.maximum(need - got * unit, 0.0))
    record = {"solver": "MCF", "status": "optimal", "seconds": time.perf_counter() - start, "fallback_from": None}
    return power, short, record
