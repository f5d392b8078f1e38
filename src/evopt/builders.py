"""Constraint builders: the station LP assembled from small, reusable units (SPEC 5, thesis 4.3).

Each builder owns its variables, returns named cvxpy constraints, and contributes a flow to the
site's net power [kW per step] and, if it has one, a cost term [$]. The station problem is

    minimise  sum_t price[t] * net[t] * dt  +  sum of the builders' cost terms
    net[t]  = sum of the builders' flows (load + EV + ESS - PV)                    (thesis 4.1)

assembled from a list of builders by :class:`StationProblem`. A new builder is a class with a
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

from .checks import check_solver
from .errors import InputError
from .station import Day, Storage


@dataclass
class Context:
    """What the builders of one LP share: its window of the day and what they have built.

    start, stop : the window's first and end step (exclusive) on the day's grid.
    flows : name -> cvxpy expression or array of shape (steps,), kW, adding up to net power.
    constraints : name -> cvxpy constraint (names must be unique).
    costs : name -> scalar cvxpy expression [$], added to the energy cost.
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

    initial_kwh : energy at the window's start; final_kwh : lower bound on the energy at its end
    (None: no end condition, as in the windows of a rolling horizon that are not the last).
    With efficiencies below 1 the power is split into charge and discharge parts; at negative
    prices the LP may then charge and discharge at once to burn energy through the losses, which
    is reported (``ess_simultaneous_kwh``) rather than hidden.
    """

    storage: Storage
    initial_kwh: float
    final_kwh: float | None = None
    name: str = "ess"
    _vars: dict = field(default_factory=dict)

    def build(self, ctx: Context) -> None:
        s, T, dt = self.storage, ctx.steps, ctx.dt
        lo = np.full(T + 1, s.min_kwh)
        hi = np.full(T + 1, s.max_kwh)
        lo[0] = hi[0] = self.initial_kwh
        if self.final_kwh is not None:
            lo[-1] = max(lo[-1], self.final_kwh)
        energy = cp.Variable(T + 1, bounds=[lo, hi], name="ess_energy_kwh")
        if s.lossless:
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


# EV fleet ----------------------------------------------------------------------------------
@dataclass
class EVFleet:
    """The vehicles scheduled in this window: power while plugged in, energy by departure.

    vehicles : rows with ``first_step``, ``end_step`` (day grid), ``max_kw``, ``need_kwh`` (energy
    still to deliver), ``delivered_kwh`` (delivered before this window) and ``v2g`` (bool).
    v2g : let the vehicles marked ``v2g`` discharge (power down to -max_kw); their energy limits
    are the :class:`V2GLimits` builder's, which must then be built too (the problem checks).
    A vehicle that leaves inside the window gets exactly its need (less a shortfall); one that
    leaves after it must get at least what it could not receive later at full power (so the next
    window can still serve it) and at most its need. Shortfalls are variables, so every window is
    feasible by construction; the station problem minimises them first (see StationProblem).
    """

    vehicles: pd.DataFrame
    v2g: bool = False
    name: str = "ev"
    _p: Any = None
    _short: Any = None
    _cells: tuple = ()
    _v2g_cells: Any = None
    _limited: bool = True
    structural_kwh: Any = None  #: per vehicle: demand beyond dwell x power, short before any LP [kWh]

    def build(self, ctx: Context) -> None:
        v, dt = self.vehicles, ctx.dt
        first = np.clip(v["first_step"].to_numpy(int), ctx.start, ctx.stop) - ctx.start
        end = np.clip(v["end_step"].to_numpy(int), ctx.start, ctx.stop) - ctx.start
        n_i = np.maximum(end - first, 0)
        n = int(n_i.sum())
        veh = np.repeat(np.arange(len(v)), n_i)
        offsets = np.concatenate([[0], np.cumsum(n_i)[:-1]])
        step = first[veh] + (np.arange(n) - offsets[veh])
        max_kw = v["max_kw"].to_numpy(float)
        v2g = (v["v2g"].to_numpy(bool) if "v2g" in v else np.zeros(len(v), bool)) & self.v2g
        lower = np.where(v2g[veh], -max_kw[veh], 0.0)
        self._cells = (veh, step, n_i)
        need = v["need_kwh"].to_numpy(float)
        self.structural_kwh = np.zeros(len(v))
        if n == 0:
            self._p = np.zeros(0)
            self._short = need
            ctx.add_flow("ev", np.zeros(ctx.steps))
            return
        p = cp.Variable(n, bounds=[lower, max_kw[veh]], name="ev_kw")
        self._p = p
        S = sp.csr_matrix((np.ones(n), (step, np.arange(n))), shape=(ctx.steps, n))
        V = sp.csr_matrix((np.full(n, dt), (veh, np.arange(n))), shape=(len(v), n))
        ctx.add_flow("ev", S @ p)
        rest = np.maximum(v["end_step"].to_numpy(int) - ctx.stop, 0)  # steps after this window
        leaves_inside = rest == 0
        # what no schedule can deliver (dwell x power) is shortfall before any LP: kept out of the
        # LP, it cannot skew its scaling or its tolerances for the other vehicles
        self.structural_kwh = np.maximum(need - max_kw * dt * (n_i + rest), 0.0)
        need = need - self.structural_kwh
        target = np.where(leaves_inside, need, np.maximum(need - max_kw * dt * rest, 0.0))
        short = cp.Variable(len(v), bounds=[np.zeros(len(v)), np.maximum(target, 0.0)], name="shortfall_kwh")
        self._short = short
        energy = V @ p
        inside, outside = np.flatnonzero(leaves_inside), np.flatnonzero(~leaves_inside)
        if len(inside):
            ctx.add_constraint("ev.energy_by_departure", energy[inside] + short[inside] == need[inside])
        if len(outside):
            ctx.add_constraint("ev.energy_deliverable_later", energy[outside] + short[outside] >= target[outside])
            ctx.add_constraint("ev.energy_at_most_need", energy[outside] <= need[outside])
        ctx.penalties["ev.shortfall"] = cp.sum(short)
        self._v2g_cells = v2g[veh]
        self._limited = not v2g.any()  # a V2GLimits builder must bound what discharges

    def values(self, ctx: Context) -> dict[str, Any]:
        veh, step, n_i = self._cells
        power = np.zeros((len(self.vehicles), ctx.steps))
        if len(veh):
            power[veh, step] = _value(self._p)
        return {"ev_power_kw": power, "shortfall_kwh": np.clip(_value(self._short), 0.0, None) + self.structural_kwh}


@dataclass
class V2GLimits:
    """V2G energy limits of a fleet: cumulative energy e_c = e_(c-1) + p_c dt of each discharging
    vehicle, bounded below by its floor (``v2g_kwh`` below its arrival energy) and above by its
    headroom (``headroom_kwh`` above it, default its demand). Uses the fleet's power variables."""

    fleet: EVFleet
    name: str = "v2g"

    def build(self, ctx: Context) -> None:
        fl = self.fleet
        fl._limited = True
        if fl._v2g_cells is None or not np.any(fl._v2g_cells):
            return
        v, dt, p = fl.vehicles, ctx.dt, fl._p
        veh = fl._cells[0]
        cells = np.flatnonzero(fl._v2g_cells)
        m = len(cells)
        owner = veh[cells]
        delivered = v["delivered_kwh"].to_numpy(float) if "delivered_kwh" in v else np.zeros(len(v))
        floor = -(v["v2g_kwh"].to_numpy(float) if "v2g_kwh" in v else np.zeros(len(v))) - delivered
        demand = v["energy_kwh"].to_numpy(float)
        headroom = v["headroom_kwh"].fillna(v["energy_kwh"]).to_numpy(float) if "headroom_kwh" in v else demand
        headroom = np.maximum(headroom, demand) - delivered
        e = cp.Variable(m, bounds=[floor[owner], headroom[owner]], name="ev_cumulative_kwh")
        same = np.r_[False, owner[1:] == owner[:-1]]  # cells are grouped by vehicle, in step order
        rows = np.concatenate([np.arange(m), np.flatnonzero(same)])
        cols = np.concatenate([np.arange(m), np.flatnonzero(same) - 1])
        vals = np.concatenate([np.ones(m), -np.ones(int(same.sum()))])
        D = sp.csr_matrix((vals, (rows, cols)), shape=(m, m))
        P = sp.csr_matrix((np.full(m, dt), (np.arange(m), cells)), shape=(m, len(veh)))
        ctx.add_constraint("v2g.cumulative_energy", D @ e == P @ p)

    def values(self, ctx: Context) -> dict[str, Any]:
        return {}


@dataclass
class DeadlineLabels:
    """Labelled vehicles' demand due at their ``deadline``, earlier than departure (thesis 4.3, test 3.1).

    The fleet's own constraint already puts every demand at the vehicle's departure (the thesis
    needed labels because its LP put every demand at the end of the optimisation period). A label
    with a ``deadline`` says more: the driver wants the energy by then, though the car stays
    plugged in (and may, with V2G, still be used after it). Uses the fleet's variables; its
    shortfall is the fleet's, so a vehicle short at the deadline is short by as much at departure.
    """

    fleet: EVFleet
    name: str = "deadline"

    def build(self, ctx: Context) -> None:
        v = self.fleet.vehicles
        if "deadline_step" not in v or not isinstance(self.fleet._p, cp.Variable):
            return
        veh, step, _ = self.fleet._cells
        due = v["deadline_step"].to_numpy(int) - ctx.start
        labelled = v["label"].to_numpy(bool) & (v["deadline_step"].to_numpy(int) < v["end_step"].to_numpy(int))
        before = labelled[veh] & (step < due[veh])
        rows = np.flatnonzero(labelled)
        if not len(rows):
            return
        cells = np.flatnonzero(before)
        Vd = sp.csr_matrix((np.full(len(cells), ctx.dt), (veh[cells], cells)), shape=(len(v), len(veh)))
        need = v["need_kwh"].to_numpy(float) - self.fleet.structural_kwh
        energy = Vd @ self.fleet._p
        ctx.add_constraint("deadline.labelled", energy[rows] + self.fleet._short[rows] >= need[rows])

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

    With an export price below the import price, exported energy earns less: an extra cost
    (price - export price) x export, with export >= -net, which is convex because the gap is >= 0.
    """

    import_kw: float | None = None
    export_kw: float | None = None
    export_price: np.ndarray | None = None
    name: str = "grid"
    _export: Any = None

    def build(self, ctx: Context) -> None:
        net = ctx.net()
        if self.import_kw is not None:
            ctx.add_constraint("grid.import_max", net <= self.import_kw)
        if self.export_kw is not None:
            ctx.add_constraint("grid.export_max", net >= -self.export_kw)
        if self.export_price is not None:
            gap = ctx.price - self.export_price[ctx.start:ctx.stop]
            self._export = cp.Variable(ctx.steps, bounds=[np.zeros(ctx.steps), None], name="export_kw")
            ctx.add_constraint("grid.export_part", self._export >= -net)
            ctx.costs["export_adjustment"] = ctx.dt * (gap @ self._export)

    def values(self, ctx: Context) -> dict[str, Any]:
        if self._export is None:
            return {}
        return {"export_kw": _value(self._export)}


# The problem -------------------------------------------------------------------------------
_HIGHS_QUIET = False
#: slack on the least total shortfall in the cost phase of the lexicographic solve [kWh]
LEX_TOL_KWH = 1e-7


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
            if isinstance(b, EVFleet) and not b._limited:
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
        from .errors import SolverError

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
        if isinstance(self.shortfall, (int, float)):
            self._solve(self.cost, constraints, solver, options)
            return float(_value(self.cost))
        big = penalty if penalty is not None else 1e3 * (float(np.max(np.abs(self.ctx.price))) + 1.0)
        self._solve(self.cost + big * self.shortfall, constraints, solver, options)
        if float(_value(self.shortfall)) <= 1e-7:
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
        self._solve(self.cost, constraints + [self.shortfall <= least + LEX_TOL_KWH + 1e-9 * abs(least)],
                    solver, options)
        return float(_value(self.cost))

    def values(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for b in self.builders:
            out.update(b.values(self.ctx))
        return out
