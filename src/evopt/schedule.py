"""Scheduling a station day: rolling-horizon LPs, the uncontrolled baseline, the result (SPEC 5).

Policies (thesis 4.3, steps 1-5: list the vehicles, determine their demand, solve for the
optimisation period, save the solution as load, repeat after the restart period):

- ``"thesis"``: at each restart the vehicles that have arrived since the last one are scheduled
  over the optimisation period and their schedule is frozen into the base load of later solves;
  the storage is re-planned at every restart from its current energy.
- ``"mpc"``: at each restart every vehicle present with energy still owed is re-optimised over the
  optimisation period; only the restart period's part is committed (model predictive control).
- ``"single"``: one LP over the whole day with every arrival known in advance: the offline
  optimum that online schedules are judged against.

In the rolling policies a vehicle that arrives between restarts waits for the next one (the
station learns of it then), as in the thesis. Every vehicle that goes in comes out in
``result.vehicles``: served, partly served (with its shortfall and the binding reason) or
rejected (with the reason).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .builders import (DeadlineLabels, EVFleet, FixedLoad, FrozenEV, Grid, PV, StationCapacity, StationProblem,
                       StorageUnit, Context, V2GLimits)
from .checks import check_solver, parse_timedelta
from .errors import InputError
from .station import Day, Station, prepare_day

POLICIES = ("thesis", "mpc", "single")
#: a vehicle whose shortfall is below this is served [kWh]
SERVED_TOL_KWH = 1e-6


@dataclass
class ScheduleResult:
    """A scheduled (or simulated) day.

    cost : total energy cost of the site [$] (= the sum of ``costs``).
    costs : itemised [$]: load, ev, ess, pv (negative: PV avoids purchases), export_adjustment.
    vehicles : per vehicle: arrival, departure, energy_kwh (demand), delivered_kwh, shortfall_kwh,
        status (served / partly served / rejected) and reason.
    power : time-indexed flows [kW]: price_per_kwh, load_kw, pv_kw (used), ev_kw, ess_kw
        (+ charging), net_kw (grid import, - export), ess_energy_kwh, and for optimised days
        capacity_shadow_per_kwh (what a kWh more of station capacity would save, where P_CS binds).
    ev_power : time x vehicle_id power [kW]. solves : one row per LP solved.
    """

    policy: str
    cost: float
    costs: pd.Series
    vehicles: pd.DataFrame
    power: pd.DataFrame
    ev_power: pd.DataFrame
    solves: pd.DataFrame
    v2g: bool = False
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        """Headline figures (plain Python)."""
        v = self.vehicles
        return {"policy": self.policy, "v2g": self.v2g, "cost": self.cost, **{f"cost_{k}": float(x) for k, x in self.costs.items()},
                "vehicles": len(v), "served": int((v.status == "served").sum()),
                "partly_served": int((v.status == "partly served").sum()), "rejected": int((v.status == "rejected").sum()),
                "energy_delivered_kwh": float(v.delivered_kwh.sum()), "shortfall_kwh": float(v.shortfall_kwh.sum()),
                "peak_ev_kw": float(self.power.ev_kw.max()), "solves": len(self.solves),
                "solve_seconds": float(self.solves.seconds.sum()) if len(self.solves) else 0.0}

    def plot(self, path: str | None = None, title: str | None = None):
        """EV charging power over the day (thesis Figs. 4.11-4.14), with price, PV, load and storage."""
        import matplotlib.pyplot as plt

        p = self.power
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, height_ratios=[2, 1])
        ax1.plot(p.index, p.ev_kw, label="EV charging power", color="C0")
        ax1.plot(p.index, p.load_kw, label="site load", color="C7", lw=0.8)
        ax1.plot(p.index, p.pv_kw, label="PV", color="C1", lw=0.8)
        if p.ess_kw.abs().max() > 0:
            ax1.plot(p.index, p.ess_kw, label="storage (+ charging)", color="C2", lw=0.8)
        ax1.set_ylabel("power [kW]")
        ax1.legend(loc="upper left", fontsize=8)
        ax1.set_title(title or f"{self.policy} schedule{' with V2G' if self.v2g else ''}: cost {self.cost:,.2f} $")
        ax2.step(p.index, p.price_per_kwh, where="post", color="C3")
        ax2.set_ylabel("price [$/kWh]")
        fig.tight_layout()
        if path:
            fig.savefig(path, dpi=120)
        return fig


# Shared accounting -------------------------------------------------------------------------
def _finish(day: Day, policy: str, ev: np.ndarray, ess_kw: np.ndarray, ess_energy: np.ndarray, pv_used: np.ndarray,
            solves: list[dict], v2g: bool, considered_from: np.ndarray | None = None) -> ScheduleResult:
    v = day.vehicles
    dt = day.dt_h
    delivered = ev.sum(axis=1) * dt
    short = np.clip(v["energy_kwh"].to_numpy() - delivered, 0.0, None)
    short[np.abs(short) < SERVED_TOL_KWH] = 0.0
    status = np.where(short <= SERVED_TOL_KWH * np.maximum(1.0, v["energy_kwh"].to_numpy()), "served", "partly served")
    rejected = (v["status"] == "rejected").to_numpy()
    status = np.where(rejected, "rejected", status)
    reason = v["reason"].to_numpy(dtype=object).copy()
    own_max = v["max_kw"].to_numpy() * (v["end_step"] - v["first_step"]).to_numpy() * dt
    cut = v["cut_at_end"].to_numpy(bool) if "cut_at_end" in v else np.zeros(len(v), bool)
    for i in np.flatnonzero(status == "partly served"):
        if cut[i] and own_max[i] + 1e-9 < v["energy_kwh"].iat[i]:
            reason[i] = (f"departs after the day's end ({v['departure'].iat[i]}): at most {own_max[i]:.3f} kWh fit in "
                         "its stay inside the day")
        elif own_max[i] + 1e-9 < v["energy_kwh"].iat[i]:
            reason[i] = f"dwell x power below demand: at most {own_max[i]:.3f} kWh in {int(v['end_step'].iat[i] - v['first_step'].iat[i])} steps"
        elif considered_from is not None and v["max_kw"].iat[i] * (v["end_step"].iat[i] - considered_from[i]) * dt + 1e-9 < v["energy_kwh"].iat[i]:
            reason[i] = "waited for the next restart: too little time left after it"
        else:
            reason[i] = "station capacity (or grid limit) shared with other vehicles"
    table = pd.DataFrame({
        "vehicle_id": v["vehicle_id"], "arrival": v["arrival"], "departure": v["departure"],
        "energy_kwh": v["energy_kwh"], "delivered_kwh": delivered, "shortfall_kwh": np.where(rejected, v["energy_kwh"], short),
        "status": status, "reason": np.where(status == "served", "", reason), "label": v["label"],
    })
    ev_total = ev.sum(axis=0)
    net = day.load_kw + ev_total + ess_kw - pv_used
    price = day.price
    costs = {"load": dt * float(price @ day.load_kw), "ev": dt * float(price @ ev_total),
             "ess": dt * float(price @ ess_kw), "pv": -dt * float(price @ pv_used)}
    if day.export_price is not None:
        costs["export_adjustment"] = dt * float((price - day.export_price) @ np.maximum(-net, 0.0))
    power = pd.DataFrame({"price_per_kwh": price, "load_kw": day.load_kw, "pv_kw": pv_used, "ev_kw": ev_total,
                          "ess_kw": ess_kw, "net_kw": net, "ess_energy_kwh": ess_energy}, index=day.times)
    costs_s = pd.Series(costs, name="cost")
    return ScheduleResult(policy=policy, cost=float(costs_s.sum()), costs=costs_s, vehicles=table, power=power,
                          ev_power=pd.DataFrame(ev.T, index=day.times, columns=v["vehicle_id"].to_list()),
                          solves=pd.DataFrame(solves), v2g=v2g, notes=list(day.notes))


def _steps(value, day: Day, name: str) -> int:
    steps = parse_timedelta(value, name) / pd.Timedelta(hours=day.dt_h)
    if steps < 1 or abs(steps - round(steps)) > 1e-9:
        raise InputError(f"{name} = {value!r} must be a positive multiple of the resolution ({pd.Timedelta(hours=day.dt_h)})")
    return int(round(steps))


class _Progress:
    def __init__(self, total: int, enabled: bool | None):
        self.total = total
        self.enabled = (total > 8 and sys.stderr.isatty()) if enabled is None else enabled
        self.start = time.perf_counter()

    def update(self, k: int) -> None:
        if self.enabled:
            done = int(30 * k / self.total)
            sys.stderr.write(f"\r[{'#' * done}{'.' * (30 - done)}] window {k}/{self.total} "
                             f"{time.perf_counter() - self.start:.1f} s")
            if k == self.total:
                sys.stderr.write("\n")
            sys.stderr.flush()


# The optimised day ---------------------------------------------------------------------------
def schedule_day(station: Station, vehicles: pd.DataFrame, series: pd.DataFrame, *, v2g: bool = False,
                 policy: str = "mpc", horizon: str | pd.Timedelta = "3h", restart: str | pd.Timedelta = "30min",
                 solver: str = "HIGHS", solver_options: dict | None = None, resolution: str | pd.Timedelta = "1min",
                 start=None, end=None, progress: bool | None = None, builders: list | None = None,
                 past_end: str = "error", dayfirst: bool = False, date_format: str | None = None) -> ScheduleResult:
    """Minimum-cost schedule of a station day (thesis 4.3; SPEC 5).

    station : :class:`~evopt.station.Station` (slots, slot_kw, capacity_kw, storage, grid limits).
    vehicles : ``vehicle_id``, ``arrival``, ``departure``, ``energy_kwh``; optional ``max_kw``,
        ``v2g_kwh`` (how far below its arrival energy a vehicle may be discharged, default 0),
        ``headroom_kwh`` (how far above it may be charged in between, default its demand), ``label``
        and ``deadline`` (a labelled vehicle's demand is due then, though it stays until departure).
    series : time-indexed ``price_per_kwh`` [$/kWh], ``load_kw``, ``pv_kw`` at any resolution
        (forward-filled onto the ``resolution`` grid).
    v2g : allow vehicles to discharge (bidirectional power within their floors and headroom).
    policy : ``"thesis"``, ``"mpc"`` or ``"single"`` (module docstring); ``horizon`` is the
        optimisation period and ``restart`` the restart period of the rolling policies.
    solver : cvxpy solver for the LPs (HiGHS by default; Clarabel is the fallback, and is tried
        automatically if the first solver fails or is not optimal, which ``result.solves`` records).
    solver_options : passed to the solver (default for HiGHS: presolve off, measured 2-9x faster
        on this layout).
    builders : extra constraint builders (see :mod:`evopt.builders`), built after the standard
        ones in every LP, e.g. a demand charge; their cost terms are minimised with the energy cost.
    past_end, dayfirst, date_format : how vehicles departing after the day and their time
        strings are read (:func:`evopt.station.prepare_day`, :mod:`evopt.checks`).
    """
    if policy not in POLICIES:
        raise InputError(f"policy must be one of {POLICIES}, got {policy!r}")
    solver = check_solver(solver)
    if solver_options is not None and not isinstance(solver_options, dict):
        raise InputError(f"solver_options must be a dict, got {type(solver_options).__name__}")
    day = prepare_day(station, vehicles, series, resolution=resolution, start=start, end=end, past_end=past_end,
                      dayfirst=dayfirst, date_format=date_format)
    if solver_options is None:
        solver_options = {"presolve": "off"} if solver.upper() == "HIGHS" else {}
    v = day.vehicles
    T, dt, nv = day.steps, day.dt_h, len(v)
    active = (v["status"] != "rejected").to_numpy()
    v = v.assign(v2g=v2g, need_kwh=v["energy_kwh"].to_numpy(float), delivered_kwh=0.0)
    ev = np.zeros((nv, T))
    ess_kw, ess_energy, pv_used = np.zeros(T), np.zeros(T), day.pv_kw.copy()
    shadow = np.zeros(T)
    storage = station.storage
    ess_state = storage.initial_kwh if storage is not None else 0.0
    solves: list[dict] = []
    considered_from = v["first_step"].to_numpy(int).copy()

    if policy == "single":
        windows = [(0, T, T)]
    else:
        H, R = _steps(horizon, day, "horizon"), _steps(restart, day, "restart")
        windows = [(r, min(r + H, T), min(r + R, T)) for r in range(0, T, R)]
    scheduled = np.zeros(nv, dtype=bool)
    extra = list(builders or [])
    extra_costs: dict[str, float] = {}
    bar = _Progress(len(windows), progress)
    for k, (w0, w1, commit) in enumerate(windows):
        if policy == "single":
            pick = active.copy()
        elif policy == "thesis":
            pick = active & ~scheduled & (v["first_step"].to_numpy() <= w0) & (v["end_step"].to_numpy() > w0)
        else:
            # a served vehicle stays in the LP while V2G can still use it (discharge, recharge)
            owed = v["energy_kwh"].to_numpy() - ev.sum(axis=1) * dt > SERVED_TOL_KWH
            pick = active & (owed | v2g) & (v["first_step"].to_numpy() <= w0) & (v["end_step"].to_numpy() > w0)
        idx = np.flatnonzero(pick)
        considered_from[idx] = np.maximum(considered_from[idx], w0) if policy != "single" else considered_from[idx]
        sub = v.iloc[idx].copy()
        delivered = ev[idx].sum(axis=1) * dt
        sub["delivered_kwh"] = delivered
        sub["need_kwh"] = np.clip(sub["energy_kwh"].to_numpy() - delivered, 0.0, None)
        sub["first_step"] = np.maximum(sub["first_step"].to_numpy(), w0)
        if policy == "thesis":
            # scheduled once: all of its demand within this optimisation period
            sub["end_step"] = np.minimum(sub["end_step"].to_numpy(), w1)
            base = ev[:, w0:w1].sum(axis=0)
        else:
            base = np.zeros(w1 - w0)  # mpc: nothing is committed beyond the current step
        ctx = Context(day=day, start=w0, stop=w1)
        fleet = EVFleet(sub, v2g=v2g)
        parts = [FixedLoad(), PV(curtailable=station.pv_curtailable), fleet]
        if v2g:
            parts.append(V2GLimits(fleet))
        if "deadline_step" in sub and sub["label"].any():
            parts.append(DeadlineLabels(fleet))
        if policy == "thesis" and base.any():
            parts.append(FrozenEV(base))
        if storage is not None:
            # the day's final energy must stay reachable: charging at full power after this window
            reachable = storage.final_kwh - storage.power_kw * storage.charge_efficiency * dt * (T - w1)
            parts.append(StorageUnit(storage, initial_kwh=ess_state, final_kwh=max(reachable, storage.min_kwh)))
        parts.append(StationCapacity(station.capacity_kw, base_ev_kw=base if policy == "thesis" else None))
        if station.grid_import_kw is not None or station.grid_export_kw is not None or day.export_price is not None:
            parts.append(Grid(station.grid_import_kw, station.grid_export_kw, day.export_price))
        parts.extend(extra)
        problem = StationProblem(ctx, parts)
        problem.solve(solver=solver, options=solver_options)
        vals = problem.values()
        for name, term in ctx.costs.items():
            if name != "export_adjustment":  # recomputed from the committed flows in _finish
                extra_costs[name] = extra_costs.get(name, 0.0) + float(term.value)
        keep = (w1 if policy == "thesis" else commit) - w0
        if policy == "thesis":
            ev[idx, w0:w1] = vals["ev_power_kw"]
            scheduled[idx] = True
        else:
            ev[idx, w0:w0 + keep] = vals["ev_power_kw"][:, :keep]
        if storage is not None:
            span = commit - w0
            ess_kw[w0:commit] = vals["ess_kw"][:span]
            ess_energy[w0:commit] = vals["ess_energy_kwh"][:span]
            ess_state = float(vals["ess_energy_kwh"][span - 1])
        pv_used[w0:commit] = vals["pv_kw"][:commit - w0]
        shadow[w0:commit] = vals.get("capacity_shadow_per_kwh", np.zeros(w1 - w0))[:commit - w0]
        for s in problem.solves:
            solves.append({"window_start": day.times[w0], "window_steps": w1 - w0, "vehicles": len(idx), **s})
        bar.update(k + 1)
    result = _finish(day, policy, ev, ess_kw, ess_energy, pv_used, solves, v2g,
                     considered_from if policy != "single" else None)
    result.power["capacity_shadow_per_kwh"] = shadow
    if extra_costs:
        # cost terms of extra builders: exact for "single"; for rolling policies the sum over the
        # windows' plans, which is what the windows minimised, not a committed-day figure
        result.costs = pd.concat([result.costs, pd.Series(extra_costs, name="cost")])
        result.cost = float(result.costs.sum())
        if policy != "single":
            result.notes.append(f"extra builder costs {sorted(extra_costs)} are summed over the windows' plans")
    return result


def uncontrolled_day(station: Station, vehicles: pd.DataFrame, series: pd.DataFrame, *,
                     resolution: str | pd.Timedelta = "1min", start=None, end=None, past_end: str = "error",
                     dayfirst: bool = False, date_format: str | None = None) -> ScheduleResult:
    """The baseline (thesis test 1.1): every vehicle charges at full power from arrival until served.

    If the plugged-in vehicles together ask for more than the station's capacity at a step, each
    gets the same share of what it asks (the rule-based queue of :func:`evopt.run_queue` is the
    alternative). The storage stays idle and PV is used as it comes.
    """
    day = prepare_day(station, vehicles, series, resolution=resolution, start=start, end=end, past_end=past_end,
                      dayfirst=dayfirst, date_format=date_format)
    v = day.vehicles
    dt = day.dt_h
    active = (v["status"] != "rejected").to_numpy()
    first, end_ = v["first_step"].to_numpy(), v["end_step"].to_numpy()
    remaining = np.where(active, v["energy_kwh"].to_numpy(float), 0.0)
    max_kw = v["max_kw"].to_numpy(float)
    ev = np.zeros((len(v), day.steps))
    for k in range(day.steps):
        present = (first <= k) & (k < end_) & (remaining > 0)
        ask = np.where(present, np.minimum(max_kw, remaining / dt), 0.0)
        total = ask.sum()
        share = min(1.0, station.capacity_kw / total) if total > 0 else 0.0
        ev[:, k] = ask * share
        remaining -= ev[:, k] * dt
    storage = station.storage
    ess_energy = np.full(day.steps, storage.initial_kwh if storage is not None else 0.0)
    result = _finish(day, "uncontrolled", ev, np.zeros(day.steps), ess_energy, day.pv_kw.copy(), [], False)
    if station.storage is not None and station.storage.final_kwh > station.storage.initial_kwh + 1e-9:
        result.notes.append("the idle storage ends below its required final energy")
    return result
