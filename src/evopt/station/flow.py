"""A window of the day as a minimum-cost flow: exact, and 20-30x faster than the LP on large stations.

Without storage, V2G, deadlines, grid limits, export prices or extra builders, the offline LP is a
transportation problem: energy flows from each vehicle (its need) through the cells of its stay
(each at most its power x the step) into the steps (each at most the station's capacity x the
step), and a kWh in step t costs that step's price whichever vehicle takes it. The LP's order,
the most energy first and then the least cost, is the maximum flow of least cost, which a network
simplex (OR-tools' ``SimpleMinCostFlow``) solves exactly in integers. Energies are counted in
units of 1e-7 kWh and prices in integer units fine enough that the flow's total cost fits in 64
bits, so the flow's optimum is the LP's to about 1e-7 relative (the tests hold its energy to 1e-7
and its cost to 1e-6 against the LP on random days, up to 800 vehicles on a one-minute grid); each
vehicle served but for that rounding has its cells scaled to deliver its need, and what the units'
floors leave unused goes to vehicles still short where their power and the step have room (limits
are never exceeded).

A rolling window (MPC, the thesis policy) is a flow too: the early-charging tie-break is a cost per
cell, the energy a vehicle staying past the window defers an arc into a chain of departures bounded by
the capacity left by each ([`DeferredEnergy`][evopt.station.builders.DeferredEnergy]), frozen power a lower
step capacity (`window_terms`); a window whose builders have no such form takes the LP.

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


def applicable(day: Any, station: Any, *, v2g: bool, extra: list) -> str | None:
    """None if the day is a transportation problem (module docstring), else why it is not."""
    v = day.vehicles
    reasons = [(v2g, "V2G"), (station.storage is not None, "storage"),
               (bool(extra), "extra builders"), (station.pv_curtailable, "curtailable PV"),
               (station.grid_import_kw is not None or station.grid_export_kw is not None, "grid limits"),
               (day.export_price is not None, "an export price"),
               ("label" in v and bool(v["label"].fillna(False).astype(bool).any()), "deadline labels")]
    found = [why for cond, why in reasons if cond]
    return ", ".join(found) if found else None


def solve_flow(layout: dict[str, np.ndarray], price: np.ndarray, capacity_kw: float | np.ndarray, dt_h: float,
               steps: int, *, cell_cost: np.ndarray | None = None, deferred: dict | None = None
               ) -> tuple[np.ndarray, np.ndarray, dict]:
    """The maximum flow of least cost of one window; returns (cell power [kW], shortfall per
    vehicle [kWh], a solve record). ``layout`` is [`EVFleet.layout`][evopt.station.builders.EVFleet.layout]'s;
    ``capacity_kw`` the
    station's capacity for EV power, one value or one per step.

    A rolling window adds (`window_terms`): ``cell_cost``, a cost per kWh of each cell on
    top of its step's price (the early-charging tie-break), and ``deferred``, the energy that
    vehicles staying past the window may leave to the rest of their stay: per vehicle ``cap``
    [kWh] (what the window need not deliver) and ``cost`` [$/kWh], and ``order``/``room`` (vehicles
    whose deferred energy is bounded by the capacity left by their departure, cumulatively [kWh]).
    A deferred kWh counts as served, as in the LP, where it is not a shortfall."""
    from ortools.graph.python import min_cost_flow

    start = time.perf_counter()
    veh, step, upper, need = layout["veh"], layout["step"], layout["upper"], layout["need"]
    nv = len(need)
    unit = ENERGY_UNIT_KWH
    cap_kw = np.broadcast_to(np.asarray(capacity_kw, float), (steps,))
    # floors: a cell or a step never carries more than its limit, whatever the rounding
    cell_cap = np.floor(upper * dt_h / unit * (1 + 1e-12)).astype(np.int64)
    supply = np.round(np.maximum(need, 0.0) / unit).astype(np.int64)
    # a step's capacity rounded up: the flow may pass it by less than a unit, which the scaling
    # below takes back (rounded down, a capacity-bound day lost a unit a step: 5e-8 relative)
    step_cap = np.ceil(np.maximum(cap_kw, 0.0) * dt_h / unit * (1 - 1e-12)).astype(np.int64)
    unit_cost = price[step] if cell_cost is None else price[step] + cell_cost
    tails, heads, caps, costs = [veh, nv + np.arange(steps)], [nv + step, np.full(steps, -1)], [cell_cap, step_cap], [unit_cost, np.zeros(steps)]
    nodes = nv + steps
    if deferred is not None and len(deferred["rows"]):
        rows, order, room = deferred["rows"], deferred["order"], np.asarray(deferred["room"], float)
        cap_units = np.floor(np.maximum(deferred["cap"], 0.0) / unit).astype(np.int64)
        # the chain of departures: the arc after the k-th departure carries what the first k+1 defer,
        # at most room[k] (DeferredEnergy's cumulative bound). Only the bounds that can bind are
        # kept: one the first k+1 cannot reach (their caps sum to less) or that a later, lower bound
        # implies is dropped, and the departures between two kept bounds share a node (a long
        # chain is what makes the flow slow: measured 6x on a full station's 3 h window)
        room_units = np.floor(np.maximum(room, 0.0) / unit).astype(np.int64)
        reach = np.cumsum(cap_units[order]) if len(order) else np.zeros(0, np.int64)
        later_min = np.minimum.accumulate(room_units[::-1])[::-1]
        keep = (reach > room_units) & (room_units <= later_min)
        group = np.concatenate([[0], np.cumsum(keep)[:-1]]) if len(order) else np.zeros(0, np.int64)
        m = int(keep.sum()) + 1  # groups: the last one goes to the sink unbounded
        head = np.full(len(rows), -1)
        head[order] = nodes + group
        tails += [rows, nodes + np.arange(m)]
        heads += [head, np.append(nodes + np.arange(1, m), -1)]
        caps += [cap_units, np.append(room_units[keep], int(cap_units.sum()))]
        costs += [np.asarray(deferred["cost"], float), np.zeros(m)]
        nodes += m
    sink = nodes
    tails, heads = np.concatenate(tails), np.concatenate(heads)
    heads = np.where(heads < 0, sink, heads)
    caps, costs = np.concatenate(caps), np.concatenate(costs)
    # the cost unit: as fine as 64-bit totals allow (the flow's cost is at most supply x |cost|)
    top = max(float(np.abs(costs).max(initial=0.0)), 1e-12) * max(int(supply.sum()), 1)
    scale = min(1e9, 2e18 / top)
    flow = min_cost_flow.SimpleMinCostFlow()
    arcs = flow.add_arcs_with_capacity_and_unit_cost(tails, heads, caps, np.round(costs * scale).astype(np.int64))
    flow.set_nodes_supplies(np.arange(sink + 1), np.concatenate([supply, np.zeros(sink - nv, np.int64),
                                                                 [-int(supply.sum())]]))
    status = flow.solve_max_flow_with_min_cost()
    if status != flow.OPTIMAL:
        raise SolverError(f"min-cost flow: status {status}")
    power, short = _power_from_flow(flow.flows(arcs), layout, cell_cap, step_cap, supply, cap_kw, dt_h, steps,
                                    deferred)
    record = {"solver": "MCF", "status": "optimal", "seconds": time.perf_counter() - start, "fallback_from": None}
    return power, short, record


def _power_from_flow(flows: np.ndarray, layout: dict[str, np.ndarray], cell_cap: np.ndarray, step_cap: np.ndarray,
                     supply: np.ndarray, cap_kw: np.ndarray, dt_h: float, steps: int, deferred: dict | None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The flow's integer units back to cell power [kW] and each vehicle's shortfall [kWh]: limits
    restored where the units' floors cut them, full vehicles given their need, the floors' leftovers
    to vehicles still short (never past a cell's power or a step's capacity)."""
    veh, step, upper, need = layout["veh"], layout["step"], layout["upper"], layout["need"]
    nv, unit = len(need), ENERGY_UNIT_KWH
    cells = flows[:len(veh)].astype(float)
    got = np.bincount(veh, weights=cells, minlength=nv)
    if deferred is not None and len(deferred["rows"]):
        first = len(veh) + steps
        got = got + np.bincount(deferred["rows"], weights=flows[first:first + len(deferred["rows"])].astype(float),
                                minlength=nv)
    power = cells * unit / dt_h
    # a cell the flow filled to its floored limit is at the limit itself (the floor cost it up to a
    # unit a cell: 1e-6 relative on a capacity-bound one-minute day)
    power = np.where(flows[:len(veh)] >= cell_cap, upper, power)
    # a vehicle served but for the units' rounding (at most one unit a cell) gets its need: scaled to
    # it, but never past a cell's power limit or a step's capacity (the limits are hard, the last
    # 1e-7 kWh of a need is not)
    full = got >= supply - layout["n_i"] - 2
    inside = np.bincount(veh, weights=power, minlength=nv) * dt_h
    owed_inside = need - (got - np.bincount(veh, weights=cells, minlength=nv)) * unit  # less what was deferred
    ratio = np.where(full & (inside > 0), owed_inside / np.maximum(inside, 1e-300), 1.0)
    power = np.minimum(power * ratio[veh], upper)
    per_step = np.bincount(step, weights=power, minlength=steps)
    over = np.where(per_step > cap_kw, cap_kw / np.maximum(per_step, 1e-300), 1.0)
    power = power * over[step]
    # what the units' floors left unused (a step's capacity, a cell's power, the share of a full
    # vehicle that its cells at their limit could not take) goes to the vehicles still short, where
    # both their power and the step's capacity have room: the flow's optimum to float precision
    deferred_in = (got - np.bincount(veh, weights=cells, minlength=nv)) * unit
    left = np.maximum(need - deferred_in - np.bincount(veh, weights=power, minlength=nv) * dt_h, 0.0)
    per_step = np.bincount(step, weights=power, minlength=steps)
    slack = np.maximum(cap_kw - per_step, 0.0)
    room = np.where(left[veh] > 0, np.minimum(np.maximum(upper - power, 0.0), slack[step]), 0.0)
    if room.any():
        head = np.bincount(step, weights=room, minlength=steps)
        give = room * np.minimum(1.0, slack[step] / np.maximum(head[step], 1e-300))
        # never past what the vehicle still needs inside the window
        asked = np.bincount(veh, weights=give, minlength=nv) * dt_h
        give = give * np.minimum(1.0, left / np.maximum(asked, 1e-300))[veh]
        power = power + give
    # what the vehicle did not get, from the power as it is now: a step's capacity may have taken
    # back a little of a full vehicle's scaling, which is then short (not served beyond its power)
    deferred_kwh = (got - np.bincount(veh, weights=cells, minlength=nv)) * unit
    energy = np.bincount(veh, weights=power, minlength=nv) * dt_h
    short = np.maximum(need - energy - deferred_kwh, 0.0)
    short[short < 1e-9] = 0.0  # float noise of a served vehicle
    return power, short


def window_terms(builders: list, ctx: Any, layout: dict[str, np.ndarray]) -> tuple[np.ndarray | None, dict | None] | None:
    """The flow's form of a rolling policy's builders (``cell_cost``, ``deferred`` for
    `solve_flow`), or None if one of them has no such form (the window then needs the LP)."""
    from .builders import DeferredEnergy, EarlyCharging, FrozenEV

    veh, need, leaves = layout["veh"], layout["need"], layout["leaves_inside"]
    cell_cost, deferred = None, None
    if not len(veh):
        return None, None  # nothing to plan: no power, whatever the builders
    for b in builders:
        if isinstance(b, FrozenEV):
            continue  # a fixed flow: its capacity is the caller's (base_ev_kw)
        if isinstance(b, EarlyCharging):
            one_way = ~layout["v2g"][veh]
            ends = b.fleet.vehicles["end_step"].to_numpy(int)[veh] - ctx.start
            cell_cost = b.cell_cost(ctx, layout["step"], ~leaves[veh], one_way, ends)
        elif isinstance(b, DeferredEnergy) and b.linear:
            deferred = b.terms(ctx, b.fleet.vehicles, need, leaves)
        else:
            return None
    stays = np.flatnonzero(~leaves)
    target = np.maximum(need - layout["later_kwh"], 0.0)
    # every vehicle staying past the window may defer what it could take later (need - target), at
    # no cost and without bound unless DeferredEnergy prices and bounds it
    cost = np.zeros(len(need))
    pos = np.full(len(need), -1)
    if deferred is not None:
        cost[deferred["out"]] = deferred["unit"]
        pos[deferred["out"][deferred["order"]]] = np.arange(len(deferred["order"]))
    rows = stays[need[stays] > 0]
    chain = pos[rows]
    k = np.argsort(chain[chain >= 0], kind="stable")
    order = np.flatnonzero(chain >= 0)[k]
    room = deferred["room"] if deferred is not None else np.zeros(0)
    return cell_cost, {"rows": rows, "cap": np.minimum(need, layout["later_kwh"])[rows], "cost": cost[rows],
                       "order": order, "room": room}
