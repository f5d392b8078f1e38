"""A window of the day as a minimum-cost flow: exact, and 20-30x faster than the LP on large stations.

Without V2G, deadlines, grid limits, export prices or extra builders, the vehicles' part of the LP is
a transportation problem (storage and curtailable PV are then a small LP of their own: the cost is
linear in the net power and the station's capacity binds EV power only, so nothing joins them): energy flows from each vehicle (its need) through the cells of its stay
(each at most its power x the step) into the steps (each at most the station's capacity x the
step), and a kWh in step t costs that step's price whichever vehicle takes it. The LP's order,
the most energy first and then the least cost, is the maximum flow of least cost, which OR-tools'
``SimpleMinCostFlow`` (cost-scaling push-relabel) solves exactly in integers. Energies are counted in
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

With V2G the vehicles are a flow over a time-expanded network (`solve_v2g_flow`: a battery node per
step of a vehicle's stay, chained by its cumulative energy), solved exactly by evopt's network simplex
([`evopt.station.netsimplex`][evopt.station.netsimplex]).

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
    """None if the day's EV problem is a flow (module docstring) and its site part stands apart,
    else why not. V2G needs the network simplex (numba); storage and curtailable PV are solved apart
    from the vehicles, which is exact while nothing but the linear cost joins them (no grid limits, no
    export price)."""
    from . import netsimplex

    v = day.vehicles
    reasons = [(v2g and not netsimplex.available(), "V2G without numba"),
               (bool(extra), "extra builders"),
               (station.grid_import_kw is not None or station.grid_export_kw is not None, "grid limits"),
               (day.export_price is not None, "an export price"),
               (_has_deadlines(v), "deadline labels")]
    found = [why for cond, why in reasons if cond]
    return ", ".join(found) if found else None


def _has_deadlines(v: Any) -> bool:
    """Whether a labelled vehicle's deadline comes before its departure (DeadlineLabels then binds)."""
    if "label" not in v or "deadline_step" not in v:
        return False
    labelled = v["label"].fillna(False).astype(bool).to_numpy()
    return bool((labelled & (v["deadline_step"].to_numpy(int) < v["end_step"].to_numpy(int))).any())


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
        keep, group = _binding_bounds(cap_units, order, room_units)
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


def _binding_bounds(cap_units: np.ndarray, order: np.ndarray, room_units: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Of DeferredEnergy's cumulative bounds (``room_units`` on what the first k+1 vehicles of ``order``
    defer), the ones that can bind: not one the first k+1 cannot reach (their caps sum to less) nor one
    a later, lower bound implies. Returns (kept, each position's group: the bounds kept before it)."""
    if not len(order):
        return np.zeros(0, bool), np.zeros(0, np.int64)
    reach = np.cumsum(cap_units[order])
    later_min = np.minimum.accumulate(room_units[::-1])[::-1]
    keep = (reach > room_units) & (room_units <= later_min)
    return keep, np.concatenate([[0], np.cumsum(keep)[:-1]])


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


def v2g_limits(vehicles: Any, layout: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Each vehicle's cumulative-energy band in the window [kWh],
    [`V2GLimits`][evopt.station.builders.V2GLimits]' own: (floor, headroom), relative to its energy at
    the window's start, the floor at most 0 and the headroom at least 0 (float noise of earlier windows
    cut off: the flow's chain starts at the floor)."""
    from .builders import V2GLimits

    floor, head = V2GLimits.band(vehicles)
    return np.minimum(floor, 0.0), np.maximum(head, 0.0)


#: energy unit of the V2G flow [kWh]: finer than the plain flow's (its cells' floors cost a vehicle at
#: full power up to a unit a cell; the network simplex's work does not grow with the magnitudes)
V2G_ENERGY_UNIT_KWH = 1e-8

#: the V2G flow's cost unit: the largest cost of an arc is this many units (an exact int64 optimum
#: with room for the potentials; see `solve_v2g_flow`)
V2G_COST_UNITS = 1e10
#: the merged stations' relaxation is split and solved again while it has at most this share of the
#: network's step nodes (past it, the network itself is solved)
MERGE_SHARE = 0.5


def _v2g_network(layout: dict[str, np.ndarray], floor: np.ndarray, head: np.ndarray, price: np.ndarray,
                 up_kw: np.ndarray, down_kw: np.ndarray, dt_h: float, steps: int, cell_cost: np.ndarray | None,
                 deferred: dict | None, eps: float, seg: np.ndarray | None = None) -> dict:
    """The time-expanded network of `solve_v2g_flow` as arrays (energy in `V2G_ENERGY_UNIT_KWH`, costs in $/kWh).
    ``seg``: each V2G cell's battery node (non-decreasing, a vehicle's own; default one a cell)."""
    veh, step, upper, need = layout["veh"], layout["step"], layout["upper"], layout["need"]
    nv, unit = len(need), V2G_ENERGY_UNIT_KWH
    two_way = layout["lower"] < 0
    cell_cap = np.floor(upper * dt_h / unit * (1 + 1e-12)).astype(np.int64)
    # floors everywhere: the flow never passes a limit, and a vehicle never gets more than its need
    need_u = np.floor(np.maximum(need, 0.0) / unit * (1 + 1e-12)).astype(np.int64)
    stock = np.floor(-floor / unit * (1 + 1e-12)).astype(np.int64)  # what it may give back [units]
    band = np.floor(head / unit * (1 + 1e-12)).astype(np.int64) + stock
    k = np.flatnonzero(two_way)
    m = len(k)
    seg = np.arange(m) if seg is None else np.asarray(seg, np.int64)
    g = int(seg[-1]) + 1 if m else 0
    owner = np.zeros(g, np.int64)
    owner[seg] = veh[k]  # each battery node's vehicle
    G, S, E = 0, 1 + np.arange(steps), 1 + steps + np.arange(nv)
    N = 1 + steps + nv + np.arange(g)  # a V2G vehicle's battery over each stretch of its stay
    X = 1 + steps + nv + g  # the shortfall's node
    one = np.flatnonzero(~two_way)
    firsts = np.r_[True, owner[1:] != owner[:-1]] if g else np.zeros(0, bool)
    lasts = np.r_[owner[1:] != owner[:-1], True] if g else np.zeros(0, bool)
    ccost = np.zeros(len(veh)) if cell_cost is None else np.asarray(cell_cost, float)
    up_u = np.floor(np.maximum(up_kw, 0.0) * dt_h / unit).astype(np.int64)
    down_u = np.floor(np.maximum(down_kw, 0.0) * dt_h / unit).astype(np.int64)
    parts = [  # (tails, heads, capacities, costs)
        (np.zeros(steps, np.int64), S, up_u, price),  # the grid into the station
        (S, np.zeros(steps, np.int64), down_u, -price),  # the station back into the grid (V2G)
        (S[step[one]], E[veh[one]], cell_cap[one], ccost[one]),  # one-way cells
        (S[step[k]], N[seg], cell_cap[k], ccost[k]),  # charging a V2G vehicle
        # discharging it, at the tie-break's cost (THROUGHPUT_COST: equal-cost plans in which one
        # vehicle discharges into another are not taken over the one that does not)
        (N[seg], S[step[k]], cell_cap[k], np.full(m, eps)),
        (N, np.where(lasts, E[owner], np.r_[N[1:], 0]) if g else N, band[owner], np.zeros(g)),  # its battery
        (np.array([G]), np.array([X]), np.array([int(need_u.sum())]), np.array([np.nan])),  # shortfall
        (np.full(nv, X), E, need_u, np.zeros(nv)),
    ]
    nodes = X + 1
    supply = np.zeros(nodes, np.int64)
    supply[G] = need_u.sum()
    np.add.at(supply, N[firsts], stock[owner[firsts]])
    two_veh = np.zeros(nv, bool)
    two_veh[owner] = True
    supply[E] -= need_u + np.where(two_veh, stock, 0)
    if deferred is not None and len(deferred["rows"]):
        # what vehicles staying past the window may leave to the rest of their stay, from the grid
        # through a chain of departures: the arc into the k-th group carries what the first k+1
        # groups defer, at most room[k] (DeferredEnergy's cumulative bound; as in solve_flow, only
        # the bounds that can bind are kept)
        rows, order, room = deferred["rows"], deferred["order"], np.asarray(deferred["room"], float)
        cap_units = np.minimum(np.floor(np.maximum(deferred["cap"], 0.0) / unit).astype(np.int64), need_u[rows])
        room_units = np.floor(np.maximum(room, 0.0) / unit).astype(np.int64)
        keep, group = _binding_bounds(cap_units, order, room_units)
        g = int(keep.sum()) + 1
        chain = nodes + np.arange(g)
        tail = np.zeros(len(rows), np.int64)  # unbounded rows straight from the grid
        tail[order] = chain[group]
        parts += [(tail, E[rows], cap_units, np.asarray(deferred["cost"], float)),
                  # grid -> last group -> ... -> group 0: the arc into group k carries groups <= k
                  (np.r_[G, chain[1:][::-1]], chain[::-1], np.r_[int(cap_units.sum()), room_units[keep][::-1]],
                   np.zeros(g))]
        nodes += g
        supply = np.r_[supply, np.zeros(g, np.int64)]
    tails, heads, caps, costs = (np.concatenate([p[i] for p in parts]) for i in range(4))
    # where each part's arcs start: the one-way cells, charging, discharging, and the deferred rows
    starts = np.concatenate([[0], np.cumsum([len(p[0]) for p in parts])])
    return {"tails": tails.astype(np.int64), "heads": heads.astype(np.int64), "caps": caps.astype(np.int64),
            "costs": costs, "supply": supply, "nodes": nodes, "k": k, "one": one,
            "at": {"grid": starts[0], "one": starts[2], "charge": starts[3], "discharge": starts[4],
                   "battery": starts[5], "short": starts[6], "short_each": starts[7], "deferred": starts[8]},
            "ids": {"S": S, "E": E, "N": N, "X": X}, "seg": seg,
            "units": {"cell": cell_cap, "need": need_u, "stock": stock, "band": band, "up": up_u, "down": down_u}}


def _v2g_start(net: dict, layout: dict[str, np.ndarray], start_kw: np.ndarray, steps: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """A first basis of the V2G network (the simplex's crash start) from a one-way schedule
    ``start_kw`` per cell (the plain flow's): its full cells charged, the rest of each need short.
    The tree: the grid's arcs into the steps that charge, the shortfall's arcs into the vehicles short,
    each battery's chain into its vehicle (cut where the battery is full); every other node hangs from
    the root by its artificial arc, empty. Every tree arc that is empty is directed towards the root and
    every full one away from it, so the tree is strongly feasible. Returns (flows, parent arc per node)."""
    veh, step, upper = layout["veh"], layout["step"], layout["upper"]
    u, at, ids, k, one = net["units"], net["at"], net["ids"], net["k"], net["one"]
    nv, m = len(u["need"]), len(k)
    cells = np.where((np.asarray(start_kw) >= upper * (1 - 1e-12)) & (upper > 0), u["cell"], 0)
    # what a vehicle may take: its need, and a V2G one no more than its battery's headroom
    limit = u["need"].copy()
    limit[veh[k]] = np.minimum(limit[veh[k]], u["band"][veh[k]] - u["stock"][veh[k]])
    first = np.concatenate([[0], np.cumsum(layout["n_i"])[:-1]])
    # a full cell past the limit taken out, then every cell of a step past the grid's capacity (taking
    # cells out only lowers what a vehicle has had, so the limits hold after both)
    cum = np.cumsum(cells)
    cum = cum - (cum[first] - cells[first])[veh]
    cells = np.where(cum <= limit[veh], cells, 0)
    per_step = np.bincount(step, weights=cells, minlength=steps).astype(np.int64)
    cells = np.where(per_step[step] <= u["up"][step], cells, 0)
    per_step = np.bincount(step, weights=cells, minlength=steps).astype(np.int64)
    cum = np.cumsum(cells)
    cum = cum - (cum[first] - cells[first])[veh]
    short = u["need"] - np.bincount(veh, weights=cells, minlength=nv).astype(np.int64)
    flows = np.zeros(len(net["tails"]), np.int64)
    flows[at["grid"]:at["grid"] + steps] = per_step
    flows[at["one"]:at["one"] + len(one)] = cells[one]
    flows[at["charge"]:at["charge"] + m] = cells[k]
    ends = np.r_[net["seg"][1:] != net["seg"][:-1], True] if m else np.zeros(0, bool)
    chain = (u["stock"][veh[k]] + cum[k])[ends]  # each battery node's energy as it hands on
    flows[at["battery"]:at["battery"] + len(chain)] = chain
    flows[at["short"]] = short.sum()
    flows[at["short_each"]:at["short_each"] + nv] = short
    pred = np.full(net["nodes"], -1, np.int64)
    pred[ids["S"]] = np.where(per_step > 0, at["grid"] + np.arange(steps), -1)
    pred[ids["X"]] = at["short"] if short.sum() > 0 else -1
    pred[ids["E"]] = np.where(short > 0, at["short_each"] + np.arange(nv), -1)
    pred[ids["N"]] = np.where(chain < u["band"][veh[k][ends]], at["battery"] + np.arange(len(chain)), -1)
    return flows, pred


def solve_v2g_flow(layout: dict[str, np.ndarray], floor_kwh: np.ndarray, head_kwh: np.ndarray, price: np.ndarray,
                   capacity_kw: float | np.ndarray, dt_h: float, steps: int, *, base_kw: np.ndarray | None = None,
                   cell_cost: np.ndarray | None = None, deferred: dict | None = None,
                   eps: float | None = None, crash: bool = True, merge: bool = True
                   ) -> tuple[np.ndarray, np.ndarray, dict]:
    """The station's EV problem with V2G as a minimum-cost flow over a time-expanded network; returns
    (cell power [kW], shortfall per vehicle [kWh], a solve record), as `solve_flow`.

    The grid feeds the station's step nodes (at most the capacity x the step, at the step's price)
    and takes back from them (at most the capacity x the step, at minus the price: a kWh discharged
    earns the step's price, as the LP's net cost has it). A step node charges one-way vehicles
    directly and a V2G vehicle's battery node, which discharges back into it at the tie-break's cost
    (`THROUGHPUT_COST`); the battery nodes of a vehicle form a chain over its stay whose arcs carry
    its cumulative energy less its floor, so that [`V2GLimits`][evopt.station.builders.V2GLimits]'
    band is their capacity. The floor is the vehicle's own energy at the window's start, a supply of
    the chain's first node; its demand is its need plus that floor. The shortfall is one arc from the
    grid of cost above any path's (number of nodes x the largest cost), so the optimum is the LP's
    lexicographic one: the most energy, then the least cost, exactly.

    A battery node covers a stretch of steps of one cost, not one step: the band then holds at the
    stretch's ends only, a relaxation. Its optimum is checked cell by cell, and a stretch whose
    energy leaves the band inside it is split where it does, and solved again (``rounds`` in the
    record): the optimum returned keeps the band at every step, so it is the full network's.

    With ``merge``, each network is first solved with its station nodes merged over each stretch of
    one price (a fifth of the arcs on a one-minute grid with five-minute prices): a relaxation whose
    optimal potentials, put back on the steps, are feasible duals of the network. Complementary
    slackness with them fixes the arcs of non-zero reduced cost; if a maximum flow on the rest meets
    the balances (from the relaxation's flow spread over the steps: `_disaggregated`), that flow is
    the network's optimum (its cost is the duals' value), else the relaxation's value was below the
    network's: its minimum cut splits merged nodes, and the relaxation is solved again from the last
    basis (``relaxations`` in the record; `_v2g_relaxed`), or past `MERGE_SHARE` the network itself
    (``start`` in the record: "merged stations", or how the simplex started). With ``crash``, the
    network's simplex starts from the one-way day's flow (`solve_flow`: `_v2g_start`).
    ``floor_kwh``/``head_kwh`` are `v2g_limits`'s; ``base_kw`` frozen EV power (the thesis
    policy's); ``cell_cost`` and ``deferred`` as in `solve_flow`.
    """
    from . import netsimplex
    from .builders import THROUGHPUT_COST

    start = time.perf_counter()
    cap_kw = np.broadcast_to(np.asarray(capacity_kw, float), (steps,))
    base = np.zeros(steps) if base_kw is None else np.asarray(base_kw, float)
    one_way, relax, solved_by = None, merge and available(), None
    cut = _price_cuts(layout, price, cell_cost)
    pivots, rounds, relaxations, shifted = 0, 0, 0, 0
    blocks = np.r_[True, np.asarray(price, float)[1:] != np.asarray(price, float)[:-1]]
    while True:
        net = _v2g_network(layout, np.asarray(floor_kwh, float), np.asarray(head_kwh, float),
                           np.asarray(price, float), cap_kw - base, cap_kw + base, dt_h, steps, cell_cost, deferred,
                           THROUGHPUT_COST if eps is None else float(eps), seg=np.cumsum(cut) - 1)
        units = _integer_costs(net)
        flows, used, solved, moved = _v2g_relaxed(net, units, blocks) if relax else (None, 0, 0, 0)
        pivots, rounds, relaxations, shifted = pivots + used, rounds + 1, relaxations + solved, shifted + moved
        if flows is None:
            relax, solved_by = False, None  # the relaxation's value was below the network's: the network itself
            if crash and available() and one_way is None:
                one_way, _, _ = solve_flow(layout, price, cap_kw - base, dt_h, steps, cell_cost=cell_cost,
                                           deferred=deferred)
            begin = None if one_way is None else _v2g_start(net, layout, one_way, steps)
            took = {}
            flows, feasible, used = netsimplex.min_cost_flow(net["tails"], net["heads"], net["caps"], units,
                                                             net["supply"], start=begin,
                                                             scan=_scan_order(net["tails"], net["heads"]), info=took)
            solved_by, shifted = took["start"], shifted + took["shifted"]
            pivots += used
            if not feasible:
                raise SolverError("V2G flow: infeasible (a vehicle's own energy cannot reach its departure)")
        else:
            solved_by = "merged stations"
        split = _band_breaks(flows, layout, net)
        if not len(split):
            break
        cut[split + 1] = True
    power, short = _power_from_v2g_flow(flows, layout, net, dt_h, deferred)
    record = {"solver": "MCF-V2G", "status": "optimal", "seconds": time.perf_counter() - start,
              "fallback_from": None, "pivots": pivots, "shifted": shifted, "rounds": rounds,
              "relaxations": relaxations, "start": solved_by}
    return power, short, record


def _v2g_relaxed(net: dict, units: np.ndarray, blocks: np.ndarray) -> tuple[np.ndarray | None, int, int, int]:
    """The network's optimum through its relaxation with merged station nodes (`_merged_stations`,
    `_from_duals`): (flows or None, the relaxations' pivots, how many were solved, the nodes their
    pivots shifted). Where the lifted duals are not the network's, the maximum flow's minimum cut
    splits some merged node's steps
    between its sides (it cannot run along the merged nodes: their relaxation would then have had a
    better dual); each such node is split where the cut passes through it (``blocks``, each step's
    flag of starting a merged node, is updated in place) and the relaxation solved again from the
    last one's basis (`_split_start`), while it stays smaller than the network itself (`MERGE_SHARE`)."""
    from . import netsimplex

    pivots, solved, last, shifted = 0, 0, None, 0
    S = net["ids"]["S"]
    while blocks.sum() <= MERGE_SHARE * len(blocks):
        tails, heads, caps, costs, where, run = _merged_stations(net, units, blocks)
        begin = None if last is None else _split_start(*last, run, tails, heads, caps, net["supply"])
        took = {}
        got, feasible, used, pi = netsimplex.min_cost_flow(tails, heads, caps, costs, net["supply"], duals=True,
                                                           scan=_scan_order(tails, heads), start=begin, info=took)
        pivots, solved, shifted = pivots + used, solved + 1, shifted + took["shifted"]
        if not feasible:
            break
        lifted = pi[where]
        rc = units - lifted[net["tails"]] + lifted[net["heads"]]  # each arc's reduced cost, for both steps
        flows, side = _from_duals(net, rc, _disaggregated(net, rc, got, run, where))
        if flows is not None:
            return flows, pivots, solved, shifted
        split = np.r_[False, side[S][1:] != side[S][:-1]] & ~blocks
        if not split.any():
            break
        blocks |= split
        last = (got, run)
    return None, pivots, solved, shifted


def _split_start(flows: np.ndarray, old_run: np.ndarray, run: np.ndarray, tails: np.ndarray, heads: np.ndarray,
                 caps: np.ndarray, supply: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A first basis for a relaxation whose merged nodes split the last one's, from the last one's
    optimal ``flows`` (``old_run``/``run``: each network arc's merged arc, before and after). Each old
    arc's flow fills its new parts in turn, so at most one part is strictly inside its bounds; those
    parts are a forest (the old ones, inside the old optimal tree, were), and each of its trees hangs
    from the root by one node's artificial arc: the node the split leaves out of balance, if the tree
    has one (the split nodes' parts, seen at 1000-4000 vehicles), so that the other arcs keep their
    flows. The simplex takes it if the tree's flows, which follow from the balances, keep their bounds
    (`netsimplex.min_cost_flow`'s ``start``; else its artificial start)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    first = np.flatnonzero(np.r_[True, run[1:] != run[:-1]])
    parent = old_run[first]  # each new arc's old one (non-decreasing: the new runs split the old)
    group = np.r_[True, parent[1:] != parent[:-1]]
    before = np.cumsum(caps) - caps  # the capacity of the parts before each, within its old arc
    before -= before[group][np.cumsum(group) - 1]
    part = np.clip(flows[parent] - before, 0, caps).astype(np.int64)
    free = np.flatnonzero((part > 0) & (part < caps))
    nodes = len(supply)
    graph = coo_matrix((np.ones(len(free)), (tails[free], heads[free])), shape=(nodes, nodes)).tocsr()
    _, label = connected_components(graph, directed=False)
    off = np.flatnonzero(supply - np.bincount(tails, weights=part, minlength=nodes)
                         + np.bincount(heads, weights=part, minlength=nodes))
    roots = np.unique(label, return_index=True)[1]
    roots[label[off]] = off  # a tree's root: its node out of balance, if any
    top = nodes  # a super node joined to one node of each tree: its breadth-first tree is the forest's
    both = coo_matrix((np.r_[free + 1, free + 1, np.ones(len(roots))],
                       (np.r_[tails[free], heads[free], np.full(len(roots), top)],
                        np.r_[heads[free], tails[free], roots])), shape=(nodes + 1, nodes + 1)).tocsr()
    _, pred_node = breadth_first_order(both, top, directed=True, return_predecessors=True)
    pred = np.full(nodes, -1, np.int64)
    inner = np.flatnonzero(pred_node[:nodes] >= 0)
    inner = inner[pred_node[inner] != top]
    pred[inner] = np.asarray(both[pred_node[inner], inner]).ravel().astype(np.int64) - 1
    return part, pred


def _merged_stations(net: dict, units: np.ndarray, blocks: np.ndarray) -> tuple[np.ndarray, ...]:
    """The network with the station's step nodes merged over each block of steps (``blocks``: where each
    starts; a relaxation: merging nodes is adding free arcs between them), and the parallel arcs that this
    makes, consecutive, merged into one of their summed capacity. Returns (tails, heads, capacities, costs,
    node map, arc map): the maps take each node and arc to the one it is merged into."""
    block_start = np.flatnonzero(blocks)
    steps = len(blocks)
    first_step = block_start[np.searchsorted(block_start, np.arange(steps), side="right") - 1]
    where = np.arange(net["nodes"])
    where[net["ids"]["S"]] = net["ids"]["S"][first_step]
    tails, heads = where[net["tails"]], where[net["heads"]]
    new = np.r_[True, (tails[1:] != tails[:-1]) | (heads[1:] != heads[:-1]) | (units[1:] != units[:-1])]
    run = np.cumsum(new) - 1
    caps = np.bincount(run, weights=net["caps"].astype(float), minlength=run[-1] + 1)
    # summed in float64: exact while a merged capacity is below 2^53 units (9e7 kWh)
    return tails[new], heads[new], np.round(caps).astype(np.int64), units[new], where, run


def _disaggregated(net: dict, rc: np.ndarray, got: np.ndarray, run: np.ndarray, where: np.ndarray) -> np.ndarray:
    """The relaxation's optimal flow ``got`` (on the merged arcs; ``run``, ``where``: each arc's and node's
    merged one) spread over the network's arcs, as far as it goes. Only the arcs at the station's step
    nodes differ: each other arc is its own merged arc. What the relaxation sends between a merged node and another
    node (the grid, a battery node, a vehicle) must then pass between that other node and the merged
    node's steps: a maximum flow, one small bipartite problem a merged node, on the arcs that
    complementary slackness with the lifted duals leaves free (``rc``, each arc's reduced cost, zero;
    the others at the bound it fixes).
    Every arc keeps its bounds and complementary slackness; if the maximum flow meets every total, the
    flow keeps every balance too and is the network's optimum. If not (the per-step capacity binds
    where a vehicle comes or goes inside a merged node: the relaxation's totals cannot be spread as
    they are), the maximum flow over the whole network (`_from_duals`) moves the rest from it."""
    from ortools.graph.python import max_flow

    is_step = np.zeros(net["nodes"], bool)
    is_step[net["ids"]["S"]] = True
    flows = got[run]  # exact on the arcs that no merging touched
    at = slice(0, net["at"]["battery"])  # the station's arcs: the grid's, the cells (charging, discharging)
    tails, heads, caps, run = net["tails"][at], net["heads"][at], net["caps"][at], run[at]
    into = is_step[tails]  # the arc runs from a step into its other node (no arc joins two steps)
    step = np.where(into, tails, heads)
    other = np.where(into, heads, tails)
    rc = rc[at]
    fixed = np.where(rc < 0, caps, 0)
    free = (rc == 0) & (caps > 0)
    # a node for each (other node, merged node) pair, found among the merged arcs (a merged arc's
    # arcs are consecutive and share it); the steps keep their own numbers
    new = np.r_[True, run[1:] != run[:-1]]
    first = np.flatnonzero(new)  # each merged arc once
    pair, pair_id = np.unique(other[first] * net["nodes"] + where[step[first]], return_inverse=True)
    pair_node = net["nodes"] + pair_id[np.cumsum(new) - 1]
    sign = np.where(into, 1, -1)
    need = np.zeros(net["nodes"] + len(pair), np.int64)  # what each node must take in by the free arcs
    np.add.at(need, pair_node[first], sign[first] * got[run[first]])
    np.add.at(need, pair_node, -sign * fixed)
    np.add.at(need, step, sign * fixed)
    src = np.where(into, step, pair_node)
    dst = np.where(into, pair_node, step)
    k = np.flatnonzero(free)
    source, sink = len(need), len(need) + 1
    give, take = np.flatnonzero(need < 0), np.flatnonzero(need > 0)
    solver = max_flow.SimpleMaxFlow()
    arcs = solver.add_arcs_with_capacity(src[k], dst[k], caps[k])
    solver.add_arcs_with_capacity(np.full(len(give), source), give, -need[give])
    solver.add_arcs_with_capacity(take, np.full(len(take), sink), need[take])
    spread = fixed.copy()
    if solver.solve(source, sink) == solver.OPTIMAL:  # else the free arcs start empty
        spread[k] = solver.flows(arcs)
    flows[at] = spread
    return flows


def _from_duals(net: dict, rc: np.ndarray, base: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    """An optimal flow of the network from the reduced costs ``rc`` of node potentials that are optimal
    for a relaxation with the same value (`_merged_stations`'s, lifted): (flows, None), or (None, the
    source side of the maximum flow's minimum cut, a mask of the nodes) if there is none. Complementary slackness fixes
    every arc of non-zero reduced cost at a bound; the arcs of reduced cost zero must then carry the
    rest of the balances, a maximum flow. If they can, the flow's cost equals the potentials' dual
    value, so it is optimal; if they cannot, the relaxation's value is below the network's.
    ``base``: a flow that keeps the bounds complementary slackness sets (`_disaggregated`'s), from
    which the maximum flow starts (on its residual arcs), so that only what it leaves out of balance
    is moved."""
    from ortools.graph.python import max_flow

    tails, heads, caps = net["tails"], net["heads"], net["caps"]
    free = np.flatnonzero((rc == 0) & (caps > 0))
    flows = base.copy()
    nodes = net["nodes"]
    rest = net["supply"] - np.bincount(tails, weights=flows, minlength=nodes).astype(np.int64) \
        + np.bincount(heads, weights=flows, minlength=nodes).astype(np.int64)
    if not rest.any():
        return flows, None
    give, take = np.flatnonzero(rest > 0), np.flatnonzero(rest < 0)
    source, sink = nodes, nodes + 1
    solver = max_flow.SimpleMaxFlow()
    # the residual arcs that can carry something (about 0.6 of them at 4000 V2G vehicles)
    room, held = caps[free] - flows[free], flows[free]
    fwd, rev = free[room > 0], free[held > 0]
    up = solver.add_arcs_with_capacity(tails[fwd], heads[fwd], room[room > 0])
    back = solver.add_arcs_with_capacity(heads[rev], tails[rev], held[held > 0])
    solver.add_arcs_with_capacity(np.full(len(give), source), give, rest[give])
    solver.add_arcs_with_capacity(take, np.full(len(take), sink), -rest[take])
    if solver.solve(source, sink) != solver.OPTIMAL:
        return None, np.zeros(nodes + 2, bool)
    if solver.optimal_flow() != int(rest[give].sum()):
        side = np.zeros(nodes + 2, bool)
        side[np.asarray(solver.get_source_side_min_cut(), np.int64)] = True
        return None, side
    flows[fwd] += solver.flows(up)
    flows[rev] -= solver.flows(back)
    return flows, None


def _scan_order(tails: np.ndarray, heads: np.ndarray) -> np.ndarray:
    """The order in which the simplex prices the V2G network's arcs: each vehicle's together (its
    charging, discharging and battery arcs: by the larger of their nodes, which are its battery's)
    and the grid's last. Measured at 1000-4000 vehicles on the merged stations: a third fewer pivots
    than part by part (benchmarks/bench_large_station.py)."""
    return np.lexsort((np.maximum(tails, heads), (tails == 0) | (heads == 0)))


def _integer_costs(net: dict) -> np.ndarray:
    """The network's costs in integer units: the largest arc cost is `V2G_COST_UNITS` units, the
    shortfall's above any path's."""
    costs = net["costs"]
    big = np.isnan(costs)
    top = float(np.abs(costs[~big]).max(initial=0.0))
    scale = V2G_COST_UNITS / max(top, 1e-300)
    units = np.round(np.where(big, 0.0, costs) * scale).astype(np.int64)
    units[big] = (net["nodes"] + 2) * int(V2G_COST_UNITS) + 1
    return units


def _price_cuts(layout: dict[str, np.ndarray], price: np.ndarray, cell_cost: np.ndarray | None) -> np.ndarray:
    """Where a V2G vehicle's battery starts a new node (per V2G cell): at its first cell and wherever its
    cell's cost changes. Within a stretch of one cost, moving energy back in time gains nothing."""
    veh, step = layout["veh"], layout["step"]
    k = np.flatnonzero(layout["lower"] < 0)
    cost = np.asarray(price, float)[step[k]]
    if cell_cost is not None:
        cost = cost + np.asarray(cell_cost, float)[k]
    owner = veh[k]
    return np.r_[True, (owner[1:] != owner[:-1]) | (cost[1:] != cost[:-1])] if len(k) else np.zeros(0, bool)


def _band_breaks(flows: np.ndarray, layout: dict[str, np.ndarray], net: dict) -> np.ndarray:
    """The V2G cells after which a battery node must be split: in each node whose energy, cell by cell,
    leaves its band [0, band] inside it (the node's own arcs bound it only at its ends), the cell
    furthest above and the one furthest below."""
    k, at, u, seg = net["k"], net["at"], net["units"], net["seg"]
    m = len(k)
    if not m:
        return np.zeros(0, np.int64)
    owner = layout["veh"][k]
    net_units = flows[at["charge"]:at["charge"] + m] - flows[at["discharge"]:at["discharge"] + m]
    level = np.cumsum(net_units)
    first = np.r_[True, owner[1:] != owner[:-1]]
    starts = np.flatnonzero(first)
    level = level - np.repeat(level[starts] - net_units[starts], np.diff(np.r_[starts, m])) + u["stock"][owner]
    split = []
    for excess in (level - u["band"][owner], -level):
        bad = np.flatnonzero(excess > 0)
        if len(bad):
            order = bad[np.lexsort((-excess[bad], seg[bad]))]
            split.append(order[np.r_[True, seg[order][1:] != seg[order][:-1]]])
    return np.unique(np.concatenate(split)) if split else np.zeros(0, np.int64)


def _power_from_v2g_flow(flows: np.ndarray, layout: dict[str, np.ndarray], net: dict, dt_h: float,
                         deferred: dict | None) -> tuple[np.ndarray, np.ndarray]:
    """The V2G flow's integer units back to cell power [kW] and each vehicle's shortfall [kWh]."""
    veh, need = layout["veh"], layout["need"]
    nv, unit, k, one, at = len(need), V2G_ENERGY_UNIT_KWH, net["k"], net["one"], net["at"]
    m = len(k)
    units = np.zeros(len(veh))
    units[one] = flows[at["one"]:at["one"] + len(one)]
    units[k] = (flows[at["charge"]:at["charge"] + m].astype(float)
                - flows[at["discharge"]:at["discharge"] + m])
    # the floors of the units keep every cell within its limits; the clip is for float rounding only
    power = np.clip(units * unit / dt_h, layout["lower"], layout["upper"])
    energy = np.bincount(veh, weights=power, minlength=nv) * dt_h
    deferred_kwh = np.zeros(nv)
    if deferred is not None and len(deferred["rows"]):
        first = at["deferred"]
        np.add.at(deferred_kwh, deferred["rows"], flows[first:first + len(deferred["rows"])] * unit)
    # what the units' floors cost a vehicle (under a unit a cell, 1e-8 kWh) stays in its shortfall: the
    # schedule's statuses count a vehicle served within SERVED_TOL_KWH
    short = np.maximum(need - energy - deferred_kwh, 0.0)
    short[short < 1e-12] = 0.0
    return power, short
