"""Constraint builders: the station LP assembled from small, reusable units (thesis 4.3).

Each builder owns its variables, returns named cvxpy constraints, and contributes a flow to the
site's net power [kW per step] and, if it has one, a cost term [$]. The station problem is

    minimise  sum_t price[t] * net[t] * dt  +  sum of the builders' cost terms
    net[t]  = sum of the builders' flows (load + EV + ESS - PV)                    (thesis 4.1)

assembled from a list of builders by [`StationProblem`][evopt.station.builders.StationProblem]. A new builder is a
class with a
``name`` and a ``build(ctx)`` method that adds to ``ctx.flows``, ``ctx.constraints`` and
``ctx.costs`` (and may read the flows of builders built before it); ``values(ctx)`` returns its
part of the result. Nothing else has to change.

Layout (measured before evopt existed on a 2-core machine, see docs/station.md "Speed"): EV power exists only for the steps a
vehicle is plugged in, as one flat variable whose per-cell limits are variable *bounds*, not
constraint rows (10x faster through cvxpy + HiGHS than rows); the V2G cumulative-energy limits
are bounds on an auxiliary cumulative-energy variable tied to the power by a sparse bidiagonal
equality, never a dense triangular matrix. No cvxpy expression is built per vehicle or per step.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Protocol

import cvxpy as cp
import numpy as np
import pandas as pd
import scipy.sparse as sp

from ..checks import check_solver
from ..errors import InputError, SolverError
from .model import Day, Storage


@dataclass
class Context:
    """What the builders of one LP share: its window of the day and what they have built.

    Attributes
    ----------
    start, stop
        The window's first and end step (exclusive) on the day's grid.
    flows
        Name -> cvxpy expression or array of shape (steps,), kW, adding up to net power.
    constraints
        Name -> cvxpy constraint (names must be unique).
    costs
        Name -> scalar cvxpy expression [$], added to the energy cost.
    """

    day: Day
    start: int
    stop: int
    flows: dict[str, Any] = field(default_factory=dict)
    constraints: dict[str, Any] = field(default_factory=dict)
    costs: dict[str, Any] = field(default_factory=dict)
    penalties: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return self.stop - self.start

    @property
    def dt(self) -> float:
        return self.day.dt_h

    @property
    def price(self) -> np.ndarray:
        return self.day.price[self.start:self.stop]

    def add_constraint(self, name: str, constraint: Any) -> None:
        if name in self.constraints:
            raise InputError(f"two builders define the constraint {name!r}")
        self.constraints[name] = constraint

    def add_flow(self, name: str, expr: Any) -> None:
        if name in self.flows:
            raise InputError(f"two builders define the flow {name!r}")
        self.flows[name] = expr

    def net(self) -> Any:
        return sum(self.flows.values())


class Builder(Protocol):
    name: str

    def build(self, ctx: Context) -> None: ...

    def values(self, ctx: Context) -> dict[str, Any]: ...


def _value(expr: Any) -> np.ndarray:
    return np.asarray(expr.value if hasattr(expr, "value") else expr, dtype=float)


# Fixed site flows --------------------------------------------------------------------------
@dataclass
class FixedLoad:
    """The site's own load [kW] (the mall), a fixed flow."""

    name: str = "load"

    def build(self, ctx: Context) -> None:
        ctx.add_flow("load", ctx.day.load_kw[ctx.start:ctx.stop])

    def values(self, ctx: Context) -> dict[str, Any]:
        return {"load_kw": ctx.day.load_kw[ctx.start:ctx.stop]}


@dataclass
class PV:
    """PV generation [kW]: a fixed negative flow, or curtailable (the LP may use less)."""

    curtailable: bool = False
    name: str = "pv"
    _used: Any = None

    def build(self, ctx: Context) -> None:
        pv = ctx.day.pv_kw[ctx.start:ctx.stop]
        if self.curtailable:
            self._used = cp.Variable(ctx.steps, bounds=[np.zeros(ctx.steps), pv], name="pv_used_kw")
        else:
            self._used = pv
        ctx.add_flow("pv", -self._used)

    def values(self, ctx: Context) -> dict[str, Any]:
        return {"pv_kw": _value(self._used)}


# Storage -----------------------------------------------------------------------------------
@dataclass
class StorageUnit:
    """A stationary battery: power within +-power_kw, energy within [min_kwh, max_kwh].

    Attributes
    ----------
    initial_kwh
        Energy at the window's start
    final_kwh
        Lower bound on the energy at its end (None: no end condition, as in the windows of a rolling
        horizon that are not the last). With efficiencies below 1 the power is split into charge and
        discharge parts; at negative prices the LP may then charge and discharge at once to burn
        energy through the losses, which is reported (``ess_simultaneous_kwh``) rather than hidden.
    """

    storage: Storage
    initial_kwh: float
    final_kwh: float | None = None
    name: str = "ess"
    #: the tie-break among equal-cost plans [$/kWh charged or discharged] (`THROUGHPUT_COST`)
    throughput_cost: float | None = None
    #: terminal value: (price per stored kWh, stored kWh) pieces of restoring ``target_kwh`` after the window
    terminal: tuple[np.ndarray, np.ndarray] | None = None
    target_kwh: float | None = None
    _vars: dict = field(default_factory=dict)

    def build(self, ctx: Context) -> None:
        s, T, dt = self.storage, ctx.steps, ctx.dt
        lo = np.full(T + 1, s.min_kwh)
        hi = np.full(T + 1, s.max_kwh)
        lo[0] = hi[0] = self.initial_kwh
        if self.final_kwh is not None:
            lo[-1] = max(lo[-1], self.final_kwh)
        energy = cp.Variable(T + 1, bounds=[lo, hi], name="ess_energy_kwh")
        eps = THROUGHPUT_COST if self.throughput_cost is None else float(self.throughput_cost)
        if s.lossless and eps == 0:
            power = cp.Variable(T, bounds=[np.full(T, -s.power_kw), np.full(T, s.power_kw)], name="ess_kw")
            ctx.add_constraint("ess.dynamics", energy[1:] == energy[:-1] + dt * power)
            self._vars = {"energy": energy, "power": power}
            ctx.add_flow("ess", power)
        else:
            bounds = [np.zeros(T), np.full(T, s.power_kw)]
            charge = cp.Variable(T, bounds=bounds, name="ess_charge_kw")
            discharge = cp.Variable(T, bounds=bounds, name="ess_discharge_kw")
            ctx.add_constraint("ess.dynamics", energy[1:] == energy[:-1] + dt * (
                s.charge_efficiency * charge - discharge / s.discharge_efficiency))
            self._vars = {"energy": energy, "charge": charge, "discharge": discharge}
            ctx.add_flow("ess", charge - discharge)
            if eps > 0:
                # of plans that cost the same, the one that cycles the battery least (at a flat price a
                # lossless storage otherwise flips between full charge and full discharge for nothing)
                ctx.costs["ess_throughput"] = (eps * dt) * cp.sum(charge + discharge)
        if self.terminal is not None and self.target_kwh is not None and len(self.terminal[0]):
            # energy below the target at the window's end must be bought back later, in the
            # cheapest steps left: a storage then sells now only above what buying back will cost
            price, kwh = self.terminal
            seg = cp.Variable(len(price), bounds=[np.zeros(len(price)), kwh], name="ess_restore_kwh")
            ctx.add_constraint("ess.terminal_restore", cp.sum(seg) >= self.target_kwh - energy[-1])
            ctx.costs["ess_terminal"] = price @ seg

    def values(self, ctx: Context) -> dict[str, Any]:
        v = self._vars
        energy = _value(v["energy"])
        if "power" in v:
            power = _value(v["power"])
            both = np.zeros_like(power)
        else:
            c, d = _value(v["charge"]), _value(v["discharge"])
            power, both = c - d, np.minimum(c, d)
        return {"ess_kw": power, "ess_energy_kwh": energy[1:], "ess_simultaneous_kwh": float(both.sum() * ctx.dt)}


#: the tie-break among equal-cost plans: a cost of 1e-5 per kWh a storage charges or discharges and
#: per kWh a vehicle discharges for V2G (in the tariff's currency). Of plans that cost the same, the
#: LP then picks the one that moves the least energy through batteries: no storage flipping between
#: +P and -P at a flat price, no vehicle discharging into another at the same cost. It is 3e-5 of a
#: 0.30/kWh tariff, above the solvers' tolerances (1e-7) and far below any price step, and it is
#: left out of the reported costs (which come from the flows).
THROUGHPUT_COST = 1e-5


# EV fleet ----------------------------------------------------------------------------------
@dataclass
class EVFleet:
    """The vehicles scheduled in this window: power while plugged in, energy by departure.

    A vehicle that leaves inside the window gets exactly its need (less a shortfall). One that leaves
    after it gets at most its need and at least what it could not receive later at full power (less a
    shortfall), so that the rest of its stay can still serve it. Shortfalls are variables, so every
    window is feasible by construction; the station problem minimises them first (see StationProblem).
    Public after ``build``: ``power`` (the cvxpy variable of the plugged-in cells), ``cells`` (vehicle,
    step within the window, cells per vehicle), ``energy`` (energy per vehicle in the window, a cvxpy
    expression), ``shortfall`` (the variable), ``need`` (what the LP owes each vehicle, after
    ``structural_kwh``), ``later_kwh`` (what each vehicle can still take after the window at full
    power), ``leaves_inside``.

    Attributes
    ----------
    vehicles
        Rows with ``first_step``, ``end_step`` (day grid), ``max_kw``, ``need_kwh`` (energy still to
        deliver), ``delivered_kwh`` (delivered before this window) and ``v2g`` (bool); optional
        ``first_frac``/``last_frac`` (the share of its first and last step a vehicle is plugged in,
        which scales its power bound there) and ``carried_out`` (the vehicle stays after the day's
        end: what it can get after it is not owed inside the day).
    v2g
        Let the vehicles marked ``v2g`` discharge (power down to -max_kw); their energy limits are
        the [`V2GLimits`][evopt.station.builders.V2GLimits] builder's, which must then be built too (the problem
        checks).
    """

    vehicles: pd.DataFrame
    v2g: bool = False
    name: str = "ev"
    power: Any = None
    shortfall: Any = None
    energy: Any = None
    cells: tuple = ()
    need: Any = None
    later_kwh: Any = None
    leaves_inside: Any = None
    v2g_cells: Any = None
    limited: bool = True
    structural_kwh: Any = None  #: per vehicle: demand beyond dwell x power, short before any LP [kWh]

    def layout(self, ctx: Context) -> dict[str, np.ndarray]:
        """The window's cells and limits as numpy arrays, before any cvxpy object: ``veh``, ``step``
        (within the window) and ``n_i`` of the cells, their power bounds ``lower``/``upper`` [kW],
        and per vehicle ``need`` [kWh] (after ``structural``, what no schedule can deliver),
        ``later_kwh`` and ``leaves_inside``. `build` and the flow solver share it."""
        from .model import cell_fractions, plugged_steps

        v, dt = self.vehicles, ctx.dt
        first = np.clip(v["first_step"].to_numpy(int), ctx.start, ctx.stop) - ctx.start
        end = np.clip(v["end_step"].to_numpy(int), ctx.start, ctx.stop) - ctx.start
        n_i = np.maximum(end - first, 0)
        n = int(n_i.sum())
        veh = np.repeat(np.arange(len(v)), n_i)
        offsets = np.concatenate([[0], np.cumsum(n_i)[:-1]])
        step = first[veh] + (np.arange(n) - offsets[veh])
        frac = cell_fractions(v, veh, step + ctx.start)
        max_kw = v["max_kw"].to_numpy(float)
        v2g = (v["v2g"].to_numpy(bool) if "v2g" in v else np.zeros(len(v), bool)) & self.v2g
        need = v["need_kwh"].to_numpy(float)
        inside = plugged_steps(v, ctx.start, ctx.stop)
        after = plugged_steps(v, ctx.stop, np.iinfo(np.int64).max)
        carried = v["carried_out"].to_numpy(bool) if "carried_out" in v else np.zeros(len(v), bool)
        # what the vehicle can take after this window at full power: the rest of its stay in the
        # day, and for a vehicle carried over past the day's end, without limit
        later = np.where(carried, np.inf, max_kw * dt * after)
        # what no schedule can deliver (dwell x power) is shortfall before any LP: kept out of the
        # LP, it cannot skew its scaling or its tolerances for the other vehicles
        structural = np.maximum(need - max_kw * dt * inside - later, 0.0)
        return {"veh": veh, "step": step, "n_i": n_i, "v2g": v2g,
                "lower": np.where(v2g[veh], -max_kw[veh] * frac, 0.0), "upper": max_kw[veh] * frac,
                "need": need - structural, "structural": structural, "later_kwh": later,
                "leaves_inside": (v["end_step"].to_numpy(int) <= ctx.stop) & ~carried}

    def build(self, ctx: Context) -> None:
        v, dt = self.vehicles, ctx.dt
        lay = self.layout(ctx)
        veh, step, n_i, v2g = lay["veh"], lay["step"], lay["n_i"], lay["v2g"]
        n = len(veh)
        lower = lay["lower"]
        self.cells = (veh, step, n_i)
        self.later_kwh, self.leaves_inside = lay["later_kwh"], lay["leaves_inside"]
        self.structural_kwh = lay["structural"]
        need = lay["need"]
        self.need = need
        if n == 0:
            self.power = np.zeros(0)
            self.shortfall = np.where(self.leaves_inside, need, 0.0)
            self.energy = np.zeros(len(v))
            ctx.add_flow("ev", np.zeros(ctx.steps))
            return
        p = cp.Variable(n, bounds=[lower, lay["upper"]], name="ev_kw")
        self.power = p
        S = sp.csr_matrix((np.ones(n), (step, np.arange(n))), shape=(ctx.steps, n))
        V = sp.csr_matrix((np.full(n, dt), (veh, np.arange(n))), shape=(len(v), n))
        ctx.add_flow("ev", S @ p)
        target = np.where(self.leaves_inside, need, np.maximum(need - self.later_kwh, 0.0))
        # a vehicle staying past the window may be projected short by more than its own limit
        # says (the station's capacity after the window, DeferredEnergy), never by more than its need
        short = cp.Variable(len(v), bounds=[np.zeros(len(v)), np.where(self.leaves_inside, target, need)],
                            name="shortfall_kwh")
        self.shortfall = short
        energy = V @ p
        self.energy = energy
        ins, out = np.flatnonzero(self.leaves_inside), np.flatnonzero(~self.leaves_inside)
        if len(ins):
            ctx.add_constraint("ev.energy_by_departure", energy[ins] + short[ins] == need[ins])
        if len(out):
            ctx.add_constraint("ev.energy_deliverable_later", energy[out] + short[out] >= target[out])
            # a projected shortfall is energy not delivered: it cannot exceed what the window leaves
            ctx.add_constraint("ev.energy_at_most_need", energy[out] + short[out] <= need[out])
        ctx.penalties["ev.shortfall"] = cp.sum(short)
        self.v2g_cells = v2g[veh]
        self.limited = not v2g.any()  # a V2GLimits builder must bound what discharges

    def values(self, ctx: Context) -> dict[str, Any]:
        veh, step, n_i = self.cells
        power = np.zeros((len(self.vehicles), ctx.steps))
        if len(veh):
            power[veh, step] = _value(self.power)
        return {"ev_power_kw": power, "shortfall_kwh": np.clip(_value(self.shortfall), 0.0, None) + self.structural_kwh}


def cheapest_segments(prices: np.ndarray, counts: np.ndarray, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """A convex piecewise-linear cost of energy bought in the cheapest of some future steps.

    prices : the price of each step [$/kWh]; counts : how many kWh each step can take. Returns
    (segment price, segment kWh) in increasing price: the steps sorted by price and merged into at
    most ``segments`` groups of similar size, each at its mean price (exact when the steps have
    no more distinct prices than that, as a time-of-use tariff).
    """
    if len(prices) == 0:
        return np.zeros(0), np.zeros(0)
    order = np.argsort(prices, kind="stable")
    p, c = prices[order], counts[order]
    levels, where = np.unique(p, return_inverse=True)
    if len(levels) <= segments:
        kwh = np.bincount(where, weights=c, minlength=len(levels))
        return levels, kwh
    groups = np.minimum((np.cumsum(c) - c) / max(c.sum(), 1e-300) * segments, segments - 1).astype(int)
    kwh = np.bincount(groups, weights=c, minlength=segments)
    cost = np.bincount(groups, weights=c * p, minlength=segments)
    keep = kwh > 0
    return cost[keep] / kwh[keep], kwh[keep]


@dataclass
class DeferredEnergy:
    """What ties a window's end to the rest of the day for the vehicles that stay past it.

    Energy a vehicle is owed but does not get inside the window is not free: it is priced at
    what it would cost in the cheapest steps of the vehicle's remaining stay (the known price
    series, at the vehicle's power: a convex piecewise-linear cost), and the energy deferred by
    the vehicles leaving by each later time is bounded by what the station's capacity can still
    deliver by then (``capacity_kw`` x the time after the window, less ``committed_kw`` already
    planned there). Without it a rolling window pushes charging beyond its end, where it costs
    nothing, and into the peak or past what the station can deliver. ``segments`` bounds the
    price levels of the day after the window; ``linear`` (default) prices a vehicle's deferred
    energy at one rate, the mean of the cheapest steps its need would fill (no extra variables:
    measured 30 % faster on the thesis day with V2G), and ``linear=False`` by the exact convex
    piecewise-linear curve (a variable per vehicle and price level).
    """

    fleet: EVFleet
    capacity_kw: float
    committed_kw: np.ndarray | None = None
    segments: int = 6
    linear: bool = True
    name: str = "deferred"

    def terms(self, ctx: Context, vehicles: pd.DataFrame, need: np.ndarray, leaves_inside: np.ndarray) -> dict | None:
        """The numbers of the deferred-energy terms, shared by the LP (`build`) and the
        minimum-cost flow (`evopt.station.flow`): ``out`` (the vehicles that stay past the
        window and are owed energy), and with ``linear`` ``unit`` (their price of a deferred kWh
        [$/kWh], 0 for vehicles carried past the day's end), then ``order`` (positions in ``out``
        of the vehicles bounded by the capacity after the window, by departure) and ``room`` (the
        energy the station can still deliver by each one's departure [kWh]); None if no vehicle
        stays past the window."""
        v, day = vehicles, ctx.day
        out = np.flatnonzero(~leaves_inside & (need > 0))
        if not len(out):
            return None
        dt = ctx.dt
        # the pieces of each vehicle's price curve after the window: the day's steps after it fall
        # into at most ``segments`` price levels (exact for a tariff with that few); a vehicle's
        # kWh at each level is its power x the steps of that level left in its stay
        end = v["end_step"].to_numpy(int)
        max_kw = v["max_kw"].to_numpy(float)
        rest = day.price[ctx.stop:]
        levels, where = np.unique(rest, return_inverse=True)
        if len(levels) > self.segments:
            order = np.argsort(rest, kind="stable")
            where = np.empty(len(rest), int)
            where[order] = np.minimum(np.arange(len(rest)) * self.segments // len(rest), self.segments - 1)
            levels = np.bincount(where, weights=rest) / np.bincount(where)
        K = len(levels)
        counts = np.zeros((K, len(rest) + 1))
        counts[where, np.arange(1, len(rest) + 1)] = 1.0
        counts = np.cumsum(counts, axis=1)  # counts[k, j]: steps of level k among the first j after the window
        stop_j = np.clip(end[out] - ctx.stop, 0, len(rest))
        steps_k = counts[:, stop_j].T  # (vehicles, levels)
        # the vehicle's own partial last step
        last = (v["unplug_step"] if "unplug_step" in v else v["end_step"]).to_numpy(int)[out] - 1
        lf = v["last_frac"].to_numpy(float)[out] if "last_frac" in v else np.ones(len(out))
        has_last = (last >= ctx.stop) & (last < day.steps)
        rows_l = np.flatnonzero(has_last)
        steps_k[rows_l, where[last[rows_l] - ctx.stop]] -= 1.0 - lf[rows_l]
        kwh_k = np.maximum(steps_k, 0.0) * (max_kw[out] * dt)[:, None]
        carried = v["carried_out"].to_numpy(bool)[out] if "carried_out" in v else np.zeros(len(out), bool)
        terms: dict[str, Any] = {"out": out, "carried": carried, "levels": levels, "kwh_k": kwh_k}
        if self.linear:
            # one price per vehicle: the mean price of the cheapest steps its deferred need would
            # fill (no extra variables: a linear cost on its energy and shortfall)
            owed = np.maximum(need[out], 0.0)
            before = np.cumsum(kwh_k, axis=1) - kwh_k
            take = np.clip(owed[:, None] - before, 0.0, kwh_k)
            filled = take.sum(axis=1)
            unit = np.where(filled > 0, (take * levels[None, :]).sum(axis=1) / np.maximum(filled, 1e-300), levels.max())
            terms["unit"] = np.where(carried, 0.0, unit)
        # the station's capacity after the window bounds the energy deferred by each departure
        stay = np.flatnonzero(~carried)
        order = stay[np.argsort(end[out[stay]], kind="stable")]
        dep = np.minimum(end[out[order]], day.steps)
        free = np.full(day.steps - ctx.stop, self.capacity_kw)
        if self.committed_kw is not None:
            free = np.maximum(free - self.committed_kw[ctx.stop:], 0.0)
        terms["order"] = order
        terms["room"] = np.concatenate([[0.0], np.cumsum(free) * dt])[dep - ctx.stop]
        return terms

    def build(self, ctx: Context) -> None:
        fl = self.fleet
        if not isinstance(fl.power, cp.Variable):
            return
        t = self.terms(ctx, fl.vehicles, fl.need, fl.leaves_inside)
        if t is None:
            return
        out, carried = t["out"], t["carried"]
        deferred = fl.need[out] - fl.energy[out] - fl.shortfall[out]  # what the rest of the stay must deliver
        within = np.flatnonzero(~carried)
        if self.linear:
            if len(within):
                ctx.costs["deferred_energy"] = t["unit"][within] @ deferred[within]
        else:
            kwh_k = t["kwh_k"]
            pos_i, level = np.nonzero(kwh_k > 0)
            if len(pos_i):
                seg = cp.Variable(len(pos_i), bounds=[np.zeros(len(pos_i)), kwh_k[pos_i, level]], name="deferred_kwh")
                G = sp.csr_matrix((np.ones(len(pos_i)), (pos_i, np.arange(len(pos_i)))), shape=(len(out), len(pos_i)))
                if len(within):
                    ctx.add_constraint("deferred.priced", (G @ seg)[within] >= deferred[within])
                ctx.costs["deferred_energy"] = t["levels"][level] @ seg
        order, room = t["order"], t["room"]
        m = len(order)
        if not m:
            return
        cum = cp.Variable(m, bounds=[np.zeros(m), room], name="deferred_cumulative_kwh")
        same = np.arange(1, m)
        D = sp.csr_matrix((np.concatenate([np.ones(m), -np.ones(m - 1)]),
                           (np.concatenate([np.arange(m), same]), np.concatenate([np.arange(m), same - 1]))),
                          shape=(m, m))
        ctx.add_constraint("deferred.deliverable", D @ cum == deferred[order])

    def values(self, ctx: Context) -> dict[str, Any]:
        return {}


#: how much steeper the early-charging ramp of the car leaving first is than that of a car staying
#: past the window (a share of the ramp)
URGENCY_SHARE = 0.05


@dataclass
class EarlyCharging:
    """A tie-break for the rolling policies: of equally priced steps, the earlier is preferred.

    Adds ``weight`` x (step / window length) $/kWh to each kWh of one-way (not V2G) EV energy,
    at most ``weight`` (default 1e-4 $/kWh, far below any tariff's steps), and ``weight`` to each kWh
    a vehicle staying past the window defers beyond it (as a reward of ``weight`` on what it takes
    inside): an online schedule that does not know the next arrivals then charges now rather than
    later at the same price, inside the window or past it, which keeps capacity free for those
    arrivals whatever the price's shape. The ramp of a car leaving earlier is up to
    `URGENCY_SHARE` steeper: at a full station the car that leaves first charges first, in one
    piece, and a re-plan keeps the other cars' plans (the steps are not shared out at random). The
    offline optimum does not need it.
    """

    fleet: EVFleet
    weight: float = 1e-4
    name: str = "early"

    def cell_cost(self, ctx: Context, step: np.ndarray, stays: np.ndarray, one_way: np.ndarray,
                  leaves: np.ndarray | None = None) -> np.ndarray:
        """The tie-break's cost of each cell [$/kWh], shared by the LP and the minimum-cost flow:
        ``step`` (within the window), whether its vehicle ``stays`` past the window, whether the cell
        is ``one_way`` (not V2G), and the step at which its vehicle ``leaves`` (within the window)."""
        # the ramp's top on energy deferred past the window: a kWh a staying vehicle takes now earns
        # back ``weight``, so deferring never beats charging now at the same price (at flat or falling
        # prices the window otherwise pushes energy past its end at no cost, and loses it to later arrivals)
        slope = np.ones(len(step))
        if leaves is not None:
            # of two cars at a full station, the one leaving first charges first: its ramp is a
            # little steeper. Without it the steps are shared out at random among the cars (the
            # optimum is degenerate), which breaks each car's charging into many short pieces and
            # reshuffles them at every re-plan
            span = max(int(leaves.max(initial=0)), ctx.steps, 1)
            urgency = 1.0 - np.clip(leaves / span, 0.0, 1.0)
            slope = (1.0 + URGENCY_SHARE * urgency) / (1.0 + URGENCY_SHARE)
        ramp = slope * step.astype(float) / max(ctx.steps, 1) - stays
        return self.weight * np.where(one_way, ramp, 0.0)

    def build(self, ctx: Context) -> None:
        fl = self.fleet
        if not isinstance(fl.power, cp.Variable):
            return
        veh, step, _ = fl.cells
        # not on discharging (V2G) cells: there the tie-break costs the simplex 30 % more time
        # on the thesis day with V2G (measured) for no change in its cost; on one-way cells it
        # is what keeps a rolling window from piling charging up before unknown arrivals
        # (measured on the bundled real days: 95-98 % of the offline energy without it, 99.9 % with)
        one_way = ~fl.v2g_cells if fl.v2g_cells is not None else np.ones(len(veh), bool)
        if not one_way.any():
            return
        leaves = fl.vehicles["end_step"].to_numpy(int)[veh] - ctx.start
        ctx.costs["early_charging"] = ctx.dt * (self.cell_cost(ctx, step, ~fl.leaves_inside[veh], one_way, leaves)
                                                @ fl.power)

    def values(self, ctx: Context) -> dict[str, Any]:
        return {}


@dataclass
class V2GLimits:
    """V2G energy limits of a fleet: cumulative energy e_c = e_(c-1) + p_c dt of each discharging
    vehicle, bounded below by its floor (``v2g_kwh`` below its arrival energy) and above by its
    headroom (``headroom_kwh`` above it, default its demand). Uses the fleet's power variables."""

    fleet: EVFleet
    name: str = "v2g"
    #: the tie-break [$/kWh discharged] (`THROUGHPUT_COST`)
    throughput_cost: float | None = None

    def build(self, ctx: Context) -> None:
        fl = self.fleet
        fl.limited = True
        if fl.v2g_cells is None or not np.any(fl.v2g_cells):
            return
        v, dt, p = fl.vehicles, ctx.dt, fl.power
        veh = fl.cells[0]
        cells = np.flatnonzero(fl.v2g_cells)
        m = len(cells)
        owner = veh[cells]
        floor, headroom = self.band(v)
        e = cp.Variable(m, bounds=[floor[owner], headroom[owner]], name="ev_cumulative_kwh")
        same = np.r_[False, owner[1:] == owner[:-1]]  # cells are grouped by vehicle, in step order
        rows = np.concatenate([np.arange(m), np.flatnonzero(same)])
        cols = np.concatenate([np.arange(m), np.flatnonzero(same) - 1])
        vals = np.concatenate([np.ones(m), -np.ones(int(same.sum()))])
        D = sp.csr_matrix((vals, (rows, cols)), shape=(m, m))
        P = sp.csr_matrix((np.full(m, dt), (np.arange(m), cells)), shape=(m, len(veh)))
        ctx.add_constraint("v2g.cumulative_energy", D @ e == P @ p)
        eps = THROUGHPUT_COST if self.throughput_cost is None else float(self.throughput_cost)
        if eps > 0:
            # the discharged part of each V2G cell, at the tie-break's cost: equal-cost plans in which
            # one vehicle discharges into another are not picked over the one that does not
            out = cp.Variable(m, bounds=[np.zeros(m), v["max_kw"].to_numpy(float)[owner]],
                              name="v2g_discharge_kw")
            ctx.add_constraint("v2g.discharge_part", out >= -p[cells])
            ctx.costs["v2g_throughput"] = (eps * dt) * cp.sum(out)

    @staticmethod
    def band(vehicles: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
        """Each vehicle's cumulative energy in the window [kWh], relative to its energy at the window's
        start: (floor, headroom), ``v2g_kwh`` below its arrival energy and ``headroom_kwh`` (default
        its demand) above it, less what it had before the window."""
        v = vehicles
        delivered = v["delivered_kwh"].to_numpy(float) if "delivered_kwh" in v else np.zeros(len(v))
        floor = -(v["v2g_kwh"].to_numpy(float) if "v2g_kwh" in v else np.zeros(len(v))) - delivered
        demand = v["energy_kwh"].to_numpy(float)
        headroom = v["headroom_kwh"].fillna(v["energy_kwh"]).to_numpy(float) if "headroom_kwh" in v else demand
        return floor, np.maximum(headroom, demand) - delivered

    def values(self, ctx: Context) -> dict[str, Any]:
        return {}


#: weight of a kWh missing at a labelled vehicle's deadline against a kWh missing at departure:
#: energy comes first, then deadlines, then cost (all in the lexicographic first phase)
LATE_WEIGHT = 0.01


@dataclass
class DeadlineLabels:
    """Labelled vehicles' demand due at their ``deadline``, earlier than departure (thesis 4.3, test 3.1).

    The fleet's own constraint already puts every demand at the vehicle's departure (the thesis
    needed labels because its LP put every demand at the end of the optimisation period). A label
    with a ``deadline`` says more: the driver wants the energy by then, though the car stays
    plugged in (and may, with V2G, still be used after it). A deadline beyond the window becomes
    a target inside it: what could not be delivered between the window's end and the deadline at
    full power (so that no window is infeasible by construction). Uses the fleet's variables; its
    energy missing at the deadline is ``late_kwh``, minimised with the shortfalls at
    `LATE_WEIGHT` (energy delivered after a missed deadline still counts at departure).
    """

    fleet: EVFleet
    name: str = "deadline"

    def build(self, ctx: Context) -> None:
        from .model import plugged_steps

        fl = self.fleet
        v = fl.vehicles
        if "deadline_step" not in v or not isinstance(fl.power, cp.Variable):
            return
        veh, step, _ = fl.cells
        due_abs = v["deadline_step"].to_numpy(int)
        labelled = v["label"].to_numpy(bool) & (due_abs < v["end_step"].to_numpy(int))
        rows = np.flatnonzero(labelled)
        if not len(rows):
            return
        due = due_abs - ctx.start
        before = labelled[veh] & (step < due[veh])
        cells = np.flatnonzero(before)
        Vd = sp.csr_matrix((np.full(len(cells), ctx.dt), (veh[cells], cells)), shape=(len(v), len(veh)))
        # what the steps between the window's end and the deadline can still deliver
        later = v["max_kw"].to_numpy(float) * ctx.dt * plugged_steps(v, ctx.stop, due_abs)
        target = np.maximum(fl.need - later, 0.0)
        energy = Vd @ fl.power
        # lateness is its own variable: energy after a missed deadline still counts at departure
        late = cp.Variable(len(rows), bounds=[np.zeros(len(rows)), target[rows]], name="late_kwh")
        self._late, self._rows = late, rows
        ctx.add_constraint("deadline.labelled", energy[rows] + late >= target[rows])
        ctx.penalties["deadline.late"] = LATE_WEIGHT * cp.sum(late)

    def values(self, ctx: Context) -> dict[str, Any]:
        late = np.zeros(len(self.fleet.vehicles))
        if getattr(self, "_late", None) is not None:
            late[self._rows] = np.clip(_value(self._late), 0.0, None)
        return {"late_kwh": late}


#: weight of a kWh of a vehicle's secured energy (the low end of its interval, by the early end of
#: its departure) missing: on top of its weight of 1 as energy, so securing comes before filling
SECURE_WEIGHT = 1.0


@dataclass
class SecuredEnergy:
    """Each vehicle's ``secure_kwh`` (total, delivered before the window included) by its
    ``secure_step``: the low end of its energy interval by the early end of its departure
    interval, which the interval-aware policy secures before filling towards the high end.

    A step beyond the window becomes a target inside it: what the steps between the window's end and
    the secure step cannot deliver at full power. Missing secured energy is ``unsecured_kwh``,
    minimised with the shortfalls at `SECURE_WEIGHT`.
    """

    fleet: EVFleet
    weight: float = SECURE_WEIGHT
    name: str = "secured"

    def build(self, ctx: Context) -> None:
        from .model import plugged_steps

        fl = self.fleet
        v = fl.vehicles
        if "secure_kwh" not in v or not isinstance(fl.power, cp.Variable):
            return
        veh, step, _ = fl.cells
        due_abs = v["secure_step"].to_numpy(int)
        delivered = v["delivered_kwh"].to_numpy(float) if "delivered_kwh" in v else np.zeros(len(v))
        owed = np.clip(v["secure_kwh"].to_numpy(float) - delivered, 0.0, None)
        later = v["max_kw"].to_numpy(float) * ctx.dt * plugged_steps(v, ctx.stop, due_abs)
        target = np.minimum(np.maximum(owed - later, 0.0), fl.need)
        rows = np.flatnonzero(target > 1e-9)
        if not len(rows):
            return
        due = due_abs - ctx.start
        cells = np.flatnonzero(step < due[veh])
        Vd = sp.csr_matrix((np.full(len(cells), ctx.dt), (veh[cells], cells)), shape=(len(v), len(veh)))
        missing = cp.Variable(len(rows), bounds=[np.zeros(len(rows)), target[rows]], name="unsecured_kwh")
        ctx.add_constraint("secured.by_early_departure", (Vd @ fl.power)[rows] + missing >= target[rows])
        ctx.penalties["secured.missing"] = self.weight * cp.sum(missing)

    def values(self, ctx: Context) -> dict[str, Any]:
        return {}


@dataclass
class ScenarioEnergy:
    """Expected energy over each vehicle's (departure, energy) scenarios: a vehicle with scenarios
    ``scenario_end`` (end steps on the day grid), ``scenario_kwh`` (total energy, delivered before the
    window included) and ``scenario_p`` (probabilities,
    [`evopt.station.unfolding.Beliefs.scenarios`][evopt.station.unfolding.Beliefs.scenarios])
    is short, in scenario s, of what it has not received by that scenario's end: ``missing_kwh``,
    at least the scenario's energy less what the window delivers by then and what the steps between the
    window's end and that end could deliver at full power. The expected missing energy,
    ``weight`` x sum_s p_s missing_s, replaces the fleet's own shortfall (the fleet's need is the highest
    scenario's): the LP serves the most energy in expectation, then at least cost.
    """

    fleet: EVFleet
    weight: float = 1.0
    name: str = "scenarios"

    def build(self, ctx: Context) -> None:
        from .model import plugged_steps

        fl = self.fleet
        v = fl.vehicles
        if "scenario_end" not in v or not isinstance(fl.power, cp.Variable):
            return
        ends = np.stack(v["scenario_end"].to_numpy()).astype(int)
        kwh = np.stack(v["scenario_kwh"].to_numpy()).astype(float)
        p = np.stack(v["scenario_p"].to_numpy()).astype(float)
        n, k = ends.shape
        delivered = v["delivered_kwh"].to_numpy(float) if "delivered_kwh" in v else np.zeros(n)
        owed = np.clip(kwh - delivered[:, None], 0.0, None)
        later = v["max_kw"].to_numpy(float)[:, None] * ctx.dt * plugged_steps(
            v.loc[v.index.repeat(k)], ctx.stop, ends.ravel()).reshape(n, k)
        target = np.maximum(owed - later, 0.0)
        use = (target > 1e-9) & (p > 0)
        veh_s, sc = np.nonzero(use)
        if not len(veh_s):
            ctx.penalties.pop("ev.shortfall", None)
            return
        veh, step, n_i = fl.cells
        offsets = np.concatenate([[0], np.cumsum(n_i)[:-1]])
        first = np.full(n, 0)
        has = n_i > 0
        first[has] = step[offsets[has]]
        # a vehicle's cells are its consecutive window steps: those before a scenario's end are a prefix
        count = np.clip(ends[veh_s, sc] - ctx.start - first[veh_s], 0, n_i[veh_s])
        row = np.repeat(np.arange(len(veh_s)), count)
        col = offsets[veh_s][row] + (np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count))
        A = sp.csr_matrix((np.full(len(row), ctx.dt), (row, col)), shape=(len(veh_s), len(veh)))
        t = target[veh_s, sc]
        missing = cp.Variable(len(veh_s), bounds=[np.zeros(len(t)), t], name="scenario_missing_kwh")
        ctx.add_constraint("scenarios.energy_by_end", A @ fl.power + missing >= t)
        # the scenarios are the vehicles' targets: the fleet's single one (the highest) is not also owed
        ctx.penalties.pop("ev.shortfall", None)
        ctx.penalties["ev.shortfall"] = self.weight * (p[veh_s, sc] @ missing)

    def values(self, ctx: Context) -> dict[str, Any]:
        return {}


# Site limits -------------------------------------------------------------------------------
@dataclass
class StationCapacity:
    """Total EV power (frozen schedules included) within +-capacity_kw (P_CS).

    ``values`` reports the capacity's shadow price per step [$/kWh]: what one more kWh of
    station capacity in that step would save (the constraint's dual / dt); zero where it does
    not bind. Where it binds, the marginal price of charging is the energy price plus it.
    """

    capacity_kw: float
    base_ev_kw: np.ndarray | None = None
    name: str = "capacity"

    def build(self, ctx: Context) -> None:
        if "ev" not in ctx.flows:
            raise InputError("StationCapacity needs an EVFleet built before it")
        ev = ctx.flows["ev"]
        base = np.zeros(ctx.steps) if self.base_ev_kw is None else self.base_ev_kw
        if isinstance(ev, np.ndarray):
            return
        ctx.add_constraint("station.capacity_max", ev + base <= self.capacity_kw)
        ctx.add_constraint("station.capacity_min", ev + base >= -self.capacity_kw)

    def values(self, ctx: Context) -> dict[str, Any]:
        con = ctx.constraints.get("station.capacity_max")
        dual = None if con is None else con.dual_value
        if dual is None:
            return {"capacity_shadow_per_kwh": np.zeros(ctx.steps)}
        return {"capacity_shadow_per_kwh": np.asarray(dual, dtype=float).reshape(-1) / ctx.dt}


@dataclass
class FrozenEV:
    """EV power already scheduled and frozen (the thesis's rolling policy), as a fixed flow."""

    base_ev_kw: np.ndarray
    name: str = "frozen_ev"

    def build(self, ctx: Context) -> None:
        ctx.add_flow("frozen_ev", self.base_ev_kw)

    def values(self, ctx: Context) -> dict[str, Any]:
        return {}


@dataclass
class Grid:
    """The grid connection: net import <= import_kw, net export <= export_kw, export price.

    The limits hold wherever a schedule can hold them; where the site's fixed flows alone pass one
    (a load above the import limit, PV that cannot be curtailed above the export limit), the excess
    is the least possible and reported (``grid_over_kw``; the schedule's notes name the steps).

    With an export price below the import price, exported energy earns less: an extra cost
    (price - export price) x export, with export >= -net, which is convex because the gap is >= 0.
    """

    import_kw: float | None = None
    export_kw: float | None = None
    export_price: np.ndarray | None = None
    name: str = "grid"
    _export: Any = None
    _over: Any = None

    def build(self, ctx: Context) -> None:
        net = ctx.net()
        if not isinstance(net, cp.Expression):
            # nothing to decide in this window (no vehicle, no storage): where the fixed flows pass
            # a limit, the schedule's notes say so (schedule._grid_notes)
            return
        # the limits are soft, at the price of unserved energy: where the site's own load (or its PV,
        # not curtailable) alone passes a limit, no schedule can hold it, and the window would be
        # infeasible; the excess [kWh] is a lexicographic-first penalty, so any schedule that keeps
        # within the limit (EVs absorbing the PV, the storage discharging) is taken before cost
        if self.import_kw is not None or self.export_kw is not None:
            self._over = cp.Variable(ctx.steps, bounds=[np.zeros(ctx.steps), None], name="grid_over_kw")
            ctx.penalties["grid.over_limit"] = ctx.dt * cp.sum(self._over)
        if self.import_kw is not None:
            ctx.add_constraint("grid.import_max", net <= self.import_kw + self._over)
        if self.export_kw is not None:
            ctx.add_constraint("grid.export_max", net >= -self.export_kw - self._over)
        if self.export_price is not None:
            gap = ctx.price - self.export_price[ctx.start:ctx.stop]
            self._export = cp.Variable(ctx.steps, bounds=[np.zeros(ctx.steps), None], name="export_kw")
            ctx.add_constraint("grid.export_part", self._export >= -net)
            ctx.costs["export_adjustment"] = ctx.dt * (gap @ self._export)

    def values(self, ctx: Context) -> dict[str, Any]:
        out = {} if self._over is None else {"grid_over_kw": _value(self._over)}
        if self._export is not None:
            out["export_kw"] = _value(self._export)
        return out


# The problem -------------------------------------------------------------------------------
_HIGHS_QUIET = False
#: slack on the least total shortfall in the cost phase of the lexicographic solve [kWh]
LEX_TOL_KWH = 1e-7
#: above this price [$/kWh] anywhere in a window the LP is solved as a price-spike day (see StationProblem.solve)
SPIKE_PRICE = 1e4


def _time_limit(options: dict) -> float | None:
    """The ``time_limit`` [s] of the solver options (HiGHS's and Clarabel's name), if any."""
    value = options.get("time_limit", options.get("highs_options", {}).get("time_limit"))
    if value is not None and not (isinstance(value, (int, float)) and value > 0):
        raise InputError(f"solver option time_limit = {value!r} must be a number of seconds > 0")
    return None if value is None else float(value)


def _quiet_highs() -> None:
    """Construct HiGHS once with stdout closed: its licence banner would corrupt ``--json`` output."""
    global _HIGHS_QUIET
    if _HIGHS_QUIET:
        return
    _HIGHS_QUIET = True
    try:
        import highspy
    except ImportError:
        return
    import os
    import sys

    sys.stdout.flush()
    saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)
class StationProblem:
    """An LP assembled from builders over one window of the day; see the module docstring.

    ``solve`` keeps every vehicle: if the penalised problem leaves any shortfall, it is solved
    lexicographically: first the largest energy that can be served (min total shortfall), then
    the cheapest schedule that serves it (min cost with the total shortfall held at its minimum).
    """

    def __init__(self, ctx: Context, builders: list[Builder]):
        names = [b.name for b in builders]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise InputError(f"builders with the same name: {sorted(dup)}")
        self.ctx, self.builders = ctx, builders
        for b in builders:
            b.build(ctx)
        for b in builders:
            if isinstance(b, EVFleet) and not b.limited:
                raise InputError("EVFleet(v2g=True) needs a V2GLimits builder: without it a vehicle could be "
                                 "discharged below what its driver allows")
        net = ctx.net()
        self.energy_cost = ctx.dt * (ctx.price @ net) if not isinstance(net, (int, float)) else 0.0
        self.cost = self.energy_cost + sum(ctx.costs.values())
        self.shortfall = sum(ctx.penalties.values()) if ctx.penalties else 0.0
        self.solves: list[dict] = []
        self._deadline: float | None = None

    def _solve(self, objective, constraints, solver: str, options: dict) -> float:
        _quiet_highs()
        problem = cp.Problem(cp.Minimize(objective), constraints)
        if not problem.is_dcp():
            raise InputError("the station problem is not DCP: a builder produced a non-convex term")
        tried = []
        limit = _time_limit(options)
        if limit is not None and self._deadline is None:
            self._deadline = time.perf_counter() + limit
        for name in [solver] + [s for s in ("HIGHS", "CLARABEL") if s != solver]:
            opts = dict(options) if name == solver else {}
            if limit is not None:
                left = self._deadline - time.perf_counter()
                if left <= 0:
                    tried.append(f"{name}: not tried, the time limit of {limit:g} s is spent")
                    break
                # the limit holds for the whole solve, fallback included
                opts = {**opts, "time_limit": left}
            try:
                with warnings.catch_warnings():
                    # an inaccurate status is handled below (fallback), not left to a warning
                    warnings.simplefilter("ignore", UserWarning)
                    problem.solve(solver=name, **opts)
            except (KeyboardInterrupt, MemoryError):
                raise
            except Exception as exc:  # a solver's own exception (ValueError on a bad option, ...) is a failed try
                tried.append(f"{name}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")
                continue
            status = problem.status
            self.solves.append({"solver": name, "status": status, "seconds": problem.solver_stats.solve_time,
                                "fallback_from": "; ".join(tried) if tried else None})
            if status == cp.OPTIMAL:
                return float(problem.value)
            tried.append(f"{name}: {status}")

        raise SolverError(f"station LP (steps {self.ctx.start}-{self.ctx.stop}) failed with every solver: "
                          + "; ".join(tried))

    def solve(self, solver: str = "HIGHS", options: dict | None = None, penalty: float | None = None) -> float:
        """Solve; returns the energy cost [$] (without any shortfall penalty).

        A ``time_limit`` [s] in ``options`` holds for the whole solve: every phase of the
        lexicographic solve and every fallback solver share it.
        """
        solver = check_solver(solver)
        self._deadline = None
        options = {} if options is None else dict(options)
        constraints = list(self.ctx.constraints.values())
        # a price spike (1e9 $/kWh) and a penalty above it leave the LP too badly scaled for HiGHS and
        # Clarabel: on such a day the penalised phase is solved in units of the largest price (which
        # does not move its optimum) and the cost phase is tried in $ first, where the ordinary prices
        # keep their precision (in units of 1e9 $ they are below the solvers' tolerances)
        scale = max(1.0, float(np.max(np.abs(self.ctx.price), initial=0.0)))
        spiky = scale > SPIKE_PRICE

        def cost_phase(objective, cons) -> None:
            if spiky:
                try:
                    self._solve(objective, cons, solver, options)
                    return
                except SolverError:
                    pass
            self._solve(objective / scale, cons, solver, options)

        if isinstance(self.shortfall, (int, float)):
            cost_phase(self.cost, constraints)
            return float(_value(self.cost))
        big = penalty if penalty is not None else 1e3 * (scale + 1.0)
        self._solve((self.cost + big * self.shortfall) / scale, constraints, solver, options)
        if float(_value(self.shortfall)) <= 1e-7 and not spiky:
            return float(_value(self.cost))
        # some demand cannot be met: serve the most energy, then at least cost. The min-shortfall LP
        # is highly degenerate (many schedules serve the same energy): HiGHS's interior point solves
        # the thesis day's in 1.2-1.7 s against 45 s for its simplex; the cost phase is faster by
        # simplex (2.5 s against 6.9 s). Measured on the thesis day at P_CS = 700 kW.
        lex = options
        if solver.upper() == "HIGHS":
            lex = {**options, "highs_options": {**options.get("highs_options", {}), "solver": "ipm"}}
        least = self._solve(self.shortfall, constraints, solver, lex)
        # the slack is the solver's precision on the LP's own energies: the least shortfall is at
        # most what dwell x power could deliver (demand beyond that is outside the LP, see EVFleet),
        # so it cannot grow with one vehicle's absurd demand and let others go short
        # the secondary shortfalls (deadlines) stay penalised in the cost phase: the slack on the
        # weighted first phase must not buy lateness (100 kWh of it per kWh of slack) for cost
        secondary = sum(v for k, v in self.ctx.penalties.items() if k != "ev.shortfall")
        cost_phase(self.cost + big * secondary,
                   constraints + [self.shortfall <= least + LEX_TOL_KWH + 1e-9 * abs(least)])
        return float(_value(self.cost))

    def values(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for b in self.builders:
            out.update(b.values(self.ctx))
        return out
