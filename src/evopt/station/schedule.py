"""Scheduling a station day: the rolling engine, the uncontrolled baseline, the result.

[`schedule_day`][evopt.station.schedule.schedule_day] runs a policy
([`evopt.station.policies`][evopt.station.policies]: ``"mpc"``, the default,
``"offline"``, ``"thesis"`` or a user's [`Policy`][evopt.station.policies.Policy]) over the day: at each
of the policy's restarts it builds the window's LP from the builders
([`evopt.station.builders`][evopt.station.builders])
and the policy's own, solves it and commits what the policy keeps. It does not branch on policy
names. Every vehicle that goes in comes out in ``result.vehicles``: served, partly served (with
its shortfall and the binding reason), carried over past the day's end, or rejected (with the
reason).
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .builders import (DeadlineLabels, EVFleet, FixedLoad, Grid, PV, StationCapacity, StationProblem,
                       StorageUnit, Context, V2GLimits)
from .model import Day, Station, plugged_steps, prepare_day
from .policies import SERVED_TOL_KWH, Policy, State, get_policy
from .unfolding import Beliefs, clamp_to_truth, first_surprise, has_known
from ..checks import check_solver
from ..errors import InputError

log = logging.getLogger("evopt")


@dataclass
class ScheduleResult:
    """A scheduled (or simulated) day.

    Attributes
    ----------
    cost
        Total energy cost of the site [$] (= the sum of ``costs``).
    costs
        Itemised [$]: load, ev, ess, pv (negative: PV avoids purchases), export_adjustment.
    vehicles
        Per vehicle: arrival, departure, energy_kwh (demand; with known values, the true one), delivered_kwh,
        shortfall_kwh (against the true demand), with known values known_energy_kwh, known_departure and
        shortfall_vs_known_kwh (against what was known),
        carried_kwh (still owed to a vehicle carried over past the day's end), late_kwh (missing at
        a labelled vehicle's deadline, of what its stay can hold), start and finish (first and last
        step it charged), cost (its energy at each step's price, in the tariff's currency), status (served / partly served
        / carried over / rejected) and reason.
    power
        Time-indexed flows [kW]: price_per_kwh, load_kw, pv_kw (used), ev_kw, ess_kw (+ charging),
        net_kw (grid import, - export), ess_energy_kwh, and for optimised days
        capacity_shadow_per_kwh (what a kWh more of station capacity would save, where P_CS binds).
    ev_power
        Time x vehicle_id power [kW].
    solves
        One row per LP solved.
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
    #: the tariff's currency (ISO 4217), in which every cost is; None if the tariff did not say
    currency: str | None = None

    @property
    def summary(self) -> dict:
        """Headline figures (plain Python): cost_ev is the EV charging's own, apart from the site's."""
        v = self.vehicles
        return {"policy": self.policy, "v2g": self.v2g, "currency": self.currency, "cost": self.cost, **{f"cost_{k}": float(x) for k, x in self.costs.items()},
                "vehicles": len(v), "served": int((v.status == "served").sum()),
                "partly_served": int((v.status == "partly served").sum()), "rejected": int((v.status == "rejected").sum()),
                "energy_delivered_kwh": float(v.delivered_kwh.sum()), "shortfall_kwh": float(v.shortfall_kwh.sum()),
                "peak_ev_kw": float(self.power.ev_kw.max()), "solves": len(self.solves),
                "solve_seconds": float(self.solves.seconds.sum()) if len(self.solves) else 0.0,
                **({"known_energy_kwh": float(v.known_energy_kwh.sum()),
                    "shortfall_vs_known_kwh": float(v.shortfall_vs_known_kwh.sum())}
                   if "known_energy_kwh" in v else {})}

    @property
    def path(self) -> str:
        """How the day was solved, e.g. ``"MCF-V2G + HIGHS (site)"``: the solvers of its windows (``MCF``
        the plain flow, ``MCF-V2G`` the V2G flow, ``HIGHS``/``CLARABEL`` the LP), the site's own LP
        (storage, curtailable PV) marked, where the flow solved the vehicles apart from it."""
        if not len(self.solves) or "solver" not in self.solves:
            return "none"
        site = self.solves["part"].eq("site") if "part" in self.solves else pd.Series(False, index=self.solves.index)
        ev = list(dict.fromkeys(self.solves.loc[~site, "solver"].astype(str)))
        own = list(dict.fromkeys(self.solves.loc[site, "solver"].astype(str)))
        return " + ".join(ev + [f"{name} (site)" for name in own]) or "none"

    def __repr__(self) -> str:
        s = self.summary
        return (f"ScheduleResult(policy={s['policy']!r}, v2g={s['v2g']}, vehicles={s['vehicles']} "
                f"(served {s['served']}, partly {s['partly_served']}, rejected {s['rejected']}), "
                f"delivered={s['energy_delivered_kwh']:.2f} kWh, shortfall={s['shortfall_kwh']:.2f} kWh, "
                f"cost_ev={s.get('cost_ev', float('nan')):.2f}, cost={s['cost']:.2f}{' ' + self.currency if self.currency else ''}, "
                f"solves={s['solves']})")

    def power_long(self) -> pd.DataFrame:
        """The EV power as a tidy long table: time, vehicle_id, power_kw (cells with power only)."""
        m = self.ev_power.to_numpy()
        t, j = np.nonzero(np.abs(m) > 1e-9)
        return pd.DataFrame({"time": self.ev_power.index[t], "vehicle_id": np.asarray(self.ev_power.columns)[j],
                             "power_kw": m[t, j]})

    def carry_over(self) -> pd.DataFrame:
        """The vehicles still plugged in at the day's end, as the next day's input (``energy_kwh``:
        what each still needs), for ``schedule_day(..., before_start="carry")``."""
        v = self.vehicles
        rows = v[v.status == "carried over"]
        return rows[["vehicle_id", "arrival", "departure"]].assign(energy_kwh=rows.carried_kwh.to_numpy())

    def export(self, folder: str | Path, fmt: str = "csv") -> list[Path]:
        """Write vehicles, power and the long EV power table to ``folder`` as CSV or Parquet files.

        Parquet needs pyarrow (``pip install pyarrow``); returns the paths written.
        """
        from ..checks import check_output_dir, write_table

        if fmt not in ("csv", "parquet"):
            raise InputError(f"export format {fmt!r} must be 'csv' or 'parquet'")
        if fmt == "parquet":
            try:
                import pyarrow  # noqa: F401
            except ImportError:
                raise InputError("Parquet export needs pyarrow: pip install pyarrow") from None
        folder = check_output_dir(folder, "export folder")
        tables = {"vehicles": self.vehicles, "power": self.power.rename_axis("time").reset_index(),
                  "ev_power_long": self.power_long()}
        paths = []
        for name, table in tables.items():
            paths.append(write_table(table, folder / f"{name}.{fmt}", index=False))
        return paths

    def plot(self, path: str | None = None, title: str | None = None):
        """The day in panels on a local-time axis (thesis Figs. 4.11-4.14): EV charging and, with V2G,
        discharging as such, with site load and PV [kW]; the energy still owed to the vehicles
        plugged in [kWh]; the storage's energy [kWh] if there is one; the price [per kWh]."""
        import matplotlib.dates as mdates
        import matplotlib.pyplot as plt

        p = self.power
        ev = self.ev_power.to_numpy()
        has_ess = p.ess_kw.abs().max() > 0 or p.ess_energy_kwh.max() > 0
        rows = 4 if has_ess else 3
        fig, axes = plt.subplots(rows, 1, figsize=(10, 2.2 * rows + 1), sharex=True,
                                 height_ratios=[2.2] + [1] * (rows - 1))
        ax = axes[0]
        charge, discharge = np.clip(ev, 0, None).sum(axis=1), np.clip(ev, None, 0).sum(axis=1)
        ax.fill_between(p.index, 0, charge, step="post", color="C0", alpha=0.6, label="EV charging")
        if (discharge < -1e-9).any():
            ax.fill_between(p.index, 0, discharge, step="post", color="C4", alpha=0.6, label="EV discharging (V2G)")
        ax.step(p.index, p.load_kw, where="post", color="C7", lw=0.8, label="site load")
        if p.pv_kw.max() > 0:
            ax.step(p.index, p.pv_kw, where="post", color="C1", lw=0.8, label="PV")
        if has_ess:
            ax.step(p.index, p.ess_kw, where="post", color="C2", lw=0.8, label="storage (+ charging)")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel("power [kW]")
        ax.legend(loc="upper left", fontsize=8, ncol=3)
        s = self.summary
        cur = f" {self.currency}" if self.currency else ""
        ax.set_title(title or f"{self.policy} schedule{' with V2G' if self.v2g else ''}: EV charging cost "
                              f"{s['cost_ev']:,.2f}{cur}, {s['energy_delivered_kwh']:,.1f} kWh delivered, "
                              f"{s['shortfall_kwh']:,.1f} kWh short")
        # what the plugged-in vehicles are still owed, step by step
        v = self.vehicles
        dt_h = (p.index[1] - p.index[0]) / pd.Timedelta(hours=1) if len(p) > 1 else 1.0
        owed = v.energy_kwh.to_numpy()[None, :] - np.cumsum(ev, axis=0) * dt_h
        present = (p.index.to_numpy()[:, None] >= v.arrival.to_numpy()[None, :]) & \
                  (p.index.to_numpy()[:, None] < v.departure.to_numpy()[None, :]) & (v.status != "rejected").to_numpy()
        axes[1].fill_between(p.index, 0, np.where(present, np.clip(owed, 0, None), 0).sum(axis=1), step="post",
                             color="C3", alpha=0.4)
        axes[1].set_ylabel("owed to plugged-in\nvehicles [kWh]")
        if has_ess:
            axes[2].plot(p.index, p.ess_energy_kwh, color="C2")
            axes[2].set_ylabel("storage energy [kWh]")
        axes[-1].step(p.index, p.price_per_kwh, where="post", color="C3")
        axes[-1].set_ylabel(f"price [{self.currency or 'per'}{'/' if self.currency else ' '}kWh]")
        zone = p.index.tz
        axes[-1].xaxis.set_major_formatter(mdates.DateFormatter("%H:%M", tz=zone))
        axes[-1].set_xlabel(f"local time ({zone})" if zone is not None else "time")
        fig.tight_layout()
        if path:
            fig.savefig(path, dpi=120)
        return fig


# Shared accounting -------------------------------------------------------------------------
def _reasons(day: Day, policy: str, ev: np.ndarray, status: np.ndarray, considered_from: np.ndarray | None,
             net: np.ndarray) -> np.ndarray:
    """The binding cause of each partly served vehicle's shortfall, in the order that explains it.

    Own limits first (dwell x power, a stay cut at the day's end), then a late start (a restart
    it waited for), then what the station ran into during the stay (its capacity full, the grid
    import limit reached), and otherwise the policy's own choice: the station had room.
    """
    v = day.vehicles
    dt = day.dt_h
    reason = v["reason"].to_numpy(dtype=object).copy()
    energy = v["energy_kwh"].to_numpy(float)
    max_kw = v["max_kw"].to_numpy(float)
    own_max = max_kw * dt * plugged_steps(v, 0, day.steps)
    cut = v["cut_at_end"].to_numpy(bool) if "cut_at_end" in v else np.zeros(len(v), bool)
    first, end = v["first_step"].to_numpy(int), v["end_step"].to_numpy(int)
    total = ev.sum(axis=0)
    full = total >= day.station.capacity_kw * (1 - 1e-6) - 1e-6
    gi = day.station.grid_import_kw
    grid_full = net >= gi * (1 - 1e-6) - 1e-6 if gi is not None else np.zeros(day.steps, bool)
    for i in np.flatnonzero(status == "partly served"):
        stay = slice(first[i], end[i])
        steps = end[i] - first[i]
        if own_max[i] + 1e-9 < energy[i]:
            reason[i] = (f"departs after the day's end ({v['departure'].iat[i]}): at most {own_max[i]:.3f} kWh fit in "
                         "its stay inside the day" if cut[i] else
                         f"dwell x power below demand: at most {own_max[i]:.3f} kWh in its stay "
                         f"({plugged_steps(v.iloc[[i]], 0, day.steps)[0]:.3g} steps at {max_kw[i]:g} kW)")
        elif considered_from is not None and considered_from[i] > first[i] and \
                max_kw[i] * dt * plugged_steps(v.iloc[[i]], considered_from[i], day.steps)[0] + 1e-9 < energy[i]:
            reason[i] = (f"waited for the next restart ({considered_from[i] - first[i]} steps): too little time "
                         "left after it")
        elif full[stay].any():
            reason[i] = (f"station capacity ({day.station.capacity_kw:g} kW) full at {int(full[stay].sum())} of the "
                         f"{steps} steps of its stay, shared with other vehicles")
        elif grid_full[stay].any():
            reason[i] = (f"grid import limit ({gi:g} kW) reached at {int(grid_full[stay].sum())} of the {steps} "
                         "steps of its stay")
        else:
            reason[i] = (f"not delivered by the {policy} policy although the station had room (a rolling window "
                         "deferred it and ran out of time)")
    return reason


def _finish(day: Day, policy: str, ev: np.ndarray, ess_kw: np.ndarray, ess_energy: np.ndarray, pv_used: np.ndarray,
            solves: list[dict], v2g: bool, considered_from: np.ndarray | None = None) -> ScheduleResult:
    v = day.vehicles
    dt = day.dt_h
    delivered = ev.sum(axis=1) * dt
    energy = v["energy_kwh"].to_numpy(float)
    short = np.clip(energy - delivered, 0.0, None)
    short[np.abs(short) < SERVED_TOL_KWH] = 0.0
    status = np.where(short <= SERVED_TOL_KWH * np.maximum(1.0, energy), "served", "partly served").astype(object)
    rejected = (v["status"] == "rejected").to_numpy()
    carried = (v["carried_out"].to_numpy(bool) if "carried_out" in v else np.zeros(len(v), bool)) & ~rejected
    status[carried & (status == "partly served")] = "carried over"
    status[rejected] = "rejected"
    ev_total = ev.sum(axis=0)
    net = day.load_kw + ev_total + ess_kw - pv_used
    reason = _reasons(day, policy, ev, status, considered_from, net)
    reason[status == "carried over"] = "still plugged in at the day's end: the rest is carried over"
    late = np.zeros(len(v))
    if "deadline_step" in v:
        # a labelled vehicle's energy missing at its deadline (of what its stay can hold)
        due = v["deadline_step"].to_numpy(int)
        labelled = v["label"].to_numpy(bool) & (due < v["end_step"].to_numpy(int)) & ~rejected
        before = np.cumsum(np.c_[np.zeros(len(v)), ev], axis=1)[np.arange(len(v)), np.clip(due, 0, ev.shape[1])] * dt
        holdable = np.minimum(energy, v["max_kw"].to_numpy(float) * dt * plugged_steps(v, 0, day.steps))
        late = np.where(labelled, np.clip(holdable - before, 0.0, None), 0.0)
        late[late < SERVED_TOL_KWH] = 0.0
    charging = np.abs(ev) > 1e-9
    any_power = charging.any(axis=1)
    first_on = np.where(any_power, charging.argmax(axis=1), 0)
    last_on = np.where(any_power, ev.shape[1] - 1 - charging[:, ::-1].argmax(axis=1), 0)
    times = day.times
    step = pd.Timedelta(hours=dt)
    table = pd.DataFrame({
        "vehicle_id": v["vehicle_id"], "arrival": v["arrival"], "departure": v["departure"],
        "energy_kwh": v["energy_kwh"], "delivered_kwh": delivered,
        "shortfall_kwh": np.where(rejected, energy, np.where(status == "carried over", 0.0, short)),
        "carried_kwh": np.where(status == "carried over", short, 0.0), "late_kwh": late,
        "start": pd.Series(times[first_on], index=v.index).where(any_power),
        "finish": pd.Series(times[last_on] + step, index=v.index).where(any_power),
        "cost": ev @ day.price * dt,
        "status": status, "reason": np.where(status == "served", "", reason), "label": v["label"],
    })
    if day.station.ports is not None:
        table.insert(3, "port", v["port"].to_numpy())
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
                          solves=pd.DataFrame(solves), v2g=v2g, notes=list(day.notes) + _grid_notes(day, net))


def _grid_notes(day: Day, net: np.ndarray) -> list[str]:
    """A line per grid limit the schedule passes (only where the site's fixed flows leave no choice)."""
    st, out = day.station, []
    for limit, over, what in ((st.grid_import_kw, net, "import"), (st.grid_export_kw, -net, "export")):
        if limit is None:
            continue
        excess = over - limit
        bad = np.flatnonzero(excess > 1e-6)
        if bad.size:
            out.append(f"the site's net {what} passes grid_{what}_kw = {limit:g} kW at {bad.size} steps (first "
                       f"{day.times[bad[0]]}), by up to {excess.max():.3g} kW: its load and PV alone pass it there "
                       "and no schedule could hold it")
    return out


class _Progress:
    """A progress bar naming its work (tqdm) on a terminal; elsewhere a log line every 10 s (``-v``)."""

    def __init__(self, total: int, enabled: bool | None, label: str):
        self.total, self.label = total, label
        self.enabled = total > 8 if enabled is None else bool(enabled)
        self.start = self.last = time.perf_counter()
        self.bar = None
        if self.enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=label, unit="window", file=sys.stderr, leave=False)

    def update(self, k: int) -> None:
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(1)
            if k == self.total:
                self.bar.close()
            return
        now = time.perf_counter()
        if now - self.last >= 10.0 or k == self.total:
            self.last = now
            log.info("%s: window %d/%d, %.1f s", self.label, k, self.total, now - self.start)


# The optimised day ---------------------------------------------------------------------------
def schedule_day(station: Station, vehicles: pd.DataFrame, series: pd.DataFrame, *, v2g: bool = False,
                 policy: "str | Policy" = "mpc", horizon: str | pd.Timedelta = "3h",
                 restart: str | pd.Timedelta = "30min", solver: str | None = None, solver_options: dict | None = None,
                 resolution: str | pd.Timedelta = "1min", start=None, end=None, progress: bool | None = None,
                 builders: list | None = None, past_end: str = "error", before_start: str = "error",
                 dayfirst: bool = False, date_format: str | None = None,
                 progress_label: str | None = None, overstay: str | pd.Timedelta = "1h",
                 currency: str | None = None) -> ScheduleResult:
    """Minimum-cost schedule of a station day (thesis 4.3).

    Parameters
    ----------
    station
        The [`Station`][evopt.station.model.Station] (slots or port groups, capacity_kw, storage, grid limits).
    vehicles
        ``vehicle_id``, ``arrival``, ``departure``, ``energy_kwh``; optional ``max_kw``, ``port``
        (the station's port group), ``v2g_kwh`` (how far below its arrival energy a vehicle may be
        discharged, default 0), ``headroom_kwh`` (how far above it may be charged in between, default
        its demand), ``label`` and ``deadline`` (a labelled vehicle's demand is due then, though it
        stays until departure). With ``known_departure`` and ``known_energy_kwh`` (and optionally their
        intervals) the policy plans on those and the day runs on the truth
        ([`evopt.station.unfolding`][evopt.station.unfolding]).
    series
        Time-indexed ``price_per_kwh`` [$/kWh], ``load_kw``, ``pv_kw``, at any resolution.
    v2g
        Allow vehicles to discharge (bidirectional power within their floors and headroom).
    policy
        ``"mpc"`` (default), ``"offline"`` (alias ``"single"``), ``"thesis"``, or a
        [`Policy`][evopt.station.policies.Policy] object.
    horizon, restart
        The window length and the period between restarts of the named rolling policies
        (default 3 h and 30 min; ignored for a policy object, which carries its own).
    solver
        None (default): the fastest exact path, which ``result.path`` names. Each window's vehicles
        are a minimum-cost flow where the day allows it ([`evopt.station.flow`][evopt.station.flow]: no
        grid limits, export price, deadline labels or extra builders, and a policy whose builders have a
        flow form: the offline day, MPC, the thesis policy): the plain day by OR-tools (``"MCF"``), a
        V2G day by evopt's network simplex (``"MCF-V2G"``), both the LP's optimum to 1e-6 and 20-50x
        faster on large stations, without capacity shadow prices; the storage and curtailable PV,
        which share nothing with the vehicles there, by their own small LP (HiGHS). Anything else is
        the station LP by HiGHS. ``"MCF"`` asks for the flow (an error where it does not apply); a
        cvxpy solver name (``"HIGHS"``, ``"CLARABEL"``) for the LP, with Clarabel the fallback, tried
        automatically if the first solver fails or is not optimal, which ``result.solves`` records.
    solver_options
        Passed to the solver (default for HiGHS: presolve off, measured 2-9x faster on this layout).
    resolution
        The step length (default 1 min).
    start, end
        The day's first step and its end (default: the series' first timestamp and its last one plus
        one series step).
    progress, progress_label
        A progress bar (default: on a terminal, for more than 8 windows) and the work it names
        (default the policy's name).
    builders
        Extra constraint builders ([`evopt.station.builders`][evopt.station.builders]), built after the standard ones
        in
        every LP, e.g. a demand charge; their cost terms are minimised with the energy cost.
    past_end, before_start
        Vehicles that depart after the day's end or are plugged in before its start
        ([`evopt.station.model.prepare_day`][evopt.station.model.prepare_day]); both default to an error naming the
        vehicle.
    dayfirst, date_format
        How time strings are read: day-first dates are read only when asked.
    overstay
        With known values: how much longer a car still there past its known (late) departure, or
        still drawing past its known (high) energy, is expected to stay or draw (default 1 h).
    currency
        The tariff's currency (ISO 4217, e.g. ``"USD"``); default ``series.attrs["currency"]`` if the
        series carries one (the bundled tariffs do), else None. Carried to the result, its JSON and plots.

    Returns
    -------
    ScheduleResult
        Costs, per-vehicle rows, power flows; ``summary``, ``plot()``, ``export()``.
    """
    pol = get_policy(policy, horizon=horizon, restart=restart)
    cur = _currency(currency, series)
    want_flow = isinstance(solver, str) and solver.upper() == "MCF"
    # LP options (a time limit, HiGHS settings) ask for the LP
    auto = solver is None and solver_options is None
    solver = "HIGHS" if want_flow else check_solver(solver, default="HIGHS")
    if solver_options is not None and not isinstance(solver_options, dict):
        raise InputError(f"solver_options must be a dict, got {type(solver_options).__name__}")
    day = prepare_day(station, vehicles, series, resolution=resolution, start=start, end=end, past_end=past_end,
                      before_start=before_start, dayfirst=dayfirst, date_format=date_format)
    if solver_options is None:
        solver_options = {"presolve": "off"} if solver.upper() == "HIGHS" else {}
    extra = list(builders or [])
    run = _DayRun(day, v2g, overstay)
    use_flow = _flow_applies(day, station, v2g, extra, auto, want_flow)
    restarts = [int(r) for r in np.asarray(pol.restarts(day), dtype=int)]
    H, T = pol.horizon_steps(day), day.steps
    bar = _Progress(len(restarts), progress, progress_label or f"policy {pol.name}{' V2G' if v2g else ''}")
    replans = run.unfold and getattr(pol, "replans", False)
    k = -1
    while k + 1 < len(restarts):
        k += 1
        w0 = restarts[k]
        w1 = min(int(w0) + H, T)
        next_start = int(restarts[k + 1]) if k + 1 < len(restarts) else T
        if next_start > w1:
            raise InputError(f"policy {pol.name}: the window from step {w0} ends at {w1}, before the next restart "
                             f"at {next_start}: the horizon must be at least the restart period")
        # the policy plans on what is known at w0; the engine keeps what is true
        state = run.state
        view = (run.beliefs.at(int(w0), state.delivered_kwh(day.dt_h), _interval_mode(pol), _levels(pol))
                if run.unfold else day)
        win = solve_window(view, state, pol, int(w0), w1, seen=run.seen, v2g=v2g, solver=solver,
                           solver_options=solver_options, use_flow=use_flow, extra=extra)
        next_start = _replan_at(day, view, win.ev, win.rows, state, int(w0), next_start, restarts, k, replans)
        pol.commit(view, state, win.rows, win.ev, int(w0), w1, next_start)
        if run.unfold:
            clamp_to_truth(day, state.ev, int(w0), next_start)
        run.record(win, int(w0), next_start)
        bar.update(k + 1)
    result = run.result(policy if isinstance(policy, str) else pol.name, len(restarts))
    result.currency = cur
    return result


def _flow_applies(day: Day, station: Station, v2g: bool, extra: list, auto: bool, want_flow: bool) -> bool:
    """Whether the day's windows are solved as min-cost flows (`flow.applicable`, OR-tools installed);
    ``solver="MCF"`` on a day that is not one is an error."""
    from . import flow

    if not (auto or want_flow):
        return False
    why = flow.applicable(day, station, v2g=v2g, extra=extra)
    if want_flow and (why or not flow.available()):
        raise InputError(f"solver='MCF': {why or 'OR-tools is not installed (pip install ortools)'}: "
                         "the day is not a flow; use the LP (solver=None or 'HIGHS')")
    return why is None and flow.available()


class _DayRun:
    """What the rolling day has committed so far: the engine's state, the storage, PV and shadow prices
    per step, the solves and the extra builders' costs."""

    def __init__(self, day: Day, v2g: bool, overstay):
        v = day.vehicles
        T, nv = day.steps, len(v)
        day.vehicles = v = v.assign(v2g=v2g, need_kwh=v["energy_kwh"].to_numpy(float), delivered_kwh=0.0)
        self.day, self.v2g = day, v2g
        self.unfold = has_known(v)
        self.beliefs = Beliefs.of(day, overstay) if self.unfold else None
        self.state = State(ev=np.zeros((nv, T)), scheduled=np.zeros(nv, bool),
                           considered_from=v["first_step"].to_numpy(int).copy(),
                           active=(v["status"] != "rejected").to_numpy(), v2g=v2g)
        self.ess_kw, self.ess_energy, self.pv_used = np.zeros(T), np.zeros(T), day.pv_kw.copy()
        self.shadow = np.zeros(T)
        storage = day.station.storage
        self.state.ess_state = storage.initial_kwh if storage is not None else 0.0
        self.solves: list[dict] = []
        self.seen = np.zeros(nv, bool)
        self.extra_costs: dict[str, float] = {}

    def record(self, win: "WindowPlan", w0: int, next_start: int) -> None:
        """Keep a window's plan from its start to the next restart."""
        span = next_start - w0
        if win.ess_kw is not None:
            self.ess_kw[w0:next_start] = win.ess_kw[:span]
            self.ess_energy[w0:next_start] = win.ess_energy_kwh[:span]
            self.state.ess_state = float(win.ess_energy_kwh[span - 1])
        if win.pv_kw is not None:
            self.pv_used[w0:next_start] = win.pv_kw[:span]
        self.shadow[w0:next_start] = win.shadow[:span]
        for name, value in win.extra_costs.items():
            self.extra_costs[name] = self.extra_costs.get(name, 0.0) + value
        self.solves.extend(win.solves)

    def result(self, name: str, windows: int) -> "ScheduleResult":
        """The day's schedule from what was committed over ``windows`` windows."""
        day, solves, rolling = self.day, self.solves, windows > 1
        log.info("%s: %d windows, %d LPs, %.2f s solver", name, windows, len(solves),
                 sum(s.get("seconds") or 0.0 for s in solves))
        result = _finish(day, name, self.state.ev, self.ess_kw, self.ess_energy, self.pv_used, solves, self.v2g,
                         self.state.considered_from if rolling else None)
        if self.unfold:
            _report_known(result, day)
        result.power["capacity_shadow_per_kwh"] = self.shadow
        if self.extra_costs:
            # cost terms of extra builders: exact for one window; for rolling policies the sum over the
            # windows' plans, which is what the windows minimised, not a committed-day figure
            result.costs = pd.concat([result.costs, pd.Series(self.extra_costs, name="cost")])
            result.cost = float(result.costs.sum())
            if rolling:
                result.notes.append(f"extra builder costs {sorted(self.extra_costs)} are summed over the windows' plans")
        return result


@dataclass
class WindowPlan:
    """One window's plan ([`solve_window`][evopt.station.schedule.solve_window]): rows are the vehicles in it (day
    rows), each array
    from the window's first step; storage and PV are None where the window did not plan them."""

    rows: np.ndarray
    ev: np.ndarray
    shadow: np.ndarray
    solves: list[dict]
    ess_kw: np.ndarray | None = None
    ess_energy_kwh: np.ndarray | None = None
    pv_kw: np.ndarray | None = None
    extra_costs: dict[str, float] = field(default_factory=dict)


def solve_window(view: Day, state: State, pol: Policy, w0: int, w1: int, *, seen: np.ndarray | None = None,
                 v2g: bool = False, solver: str = "HIGHS", solver_options: dict | None = None, use_flow: bool = False,
                 extra: list | None = None) -> WindowPlan:
    """The plan of ``pol`` for steps [w0, w1) of the day as known (``view``) from ``state``: the
    vehicles it selects, planned by the policy's rule, the minimum-cost flow or the station LP.

    The one window of [`schedule_day`][evopt.station.schedule.schedule_day]'s loop, and of a live station's re-plan
    ([`evopt.service.live`][evopt.service.live]). ``seen`` (vehicles already in a window) is updated in place."""
    station = view.station
    rows = pol.select(view, state, w0)
    if seen is not None:
        new = rows[~seen[rows]]
        state.considered_from[new] = np.maximum(state.considered_from[new], w0)
        seen[rows] = True
    sub = pol.window_fleet(view, state, rows, w0, w1)
    ctx = Context(day=view, start=w0, stop=w1)
    fleet = EVFleet(sub, v2g=v2g)
    info = {"window_start": view.times[w0], "window_steps": w1 - w0, "vehicles": len(rows)}
    t_plan = time.perf_counter()
    planned = pol.plan(view, state, sub, w0, w1)
    if planned is not None:
        return WindowPlan(rows, planned, np.full(w1 - w0, np.nan),
                          [{**info, "solver": pol.name, "status": "planned by the policy",
                            "seconds": time.perf_counter() - t_plan}])
    if use_flow:
        plan = _flow_window(view, state, pol, fleet, ctx, w0, w1, v2g, solver, solver_options, info)
        if plan is not None:
            plan.rows = rows
            return plan
    storage = station.storage
    parts = [FixedLoad(), PV(curtailable=station.pv_curtailable), fleet]
    if v2g:
        parts.append(V2GLimits(fleet))
    if "deadline_step" in sub and sub["label"].any():
        parts.append(DeadlineLabels(fleet))
    if storage is not None:
        parts.append(_storage_unit(view, state, pol, w1))
    parts.extend(pol.builders(view, state, fleet, w0, w1))
    parts.append(StationCapacity(station.capacity_kw, base_ev_kw=pol.base_ev_kw(view, state, w0, w1)))
    if station.grid_import_kw is not None or station.grid_export_kw is not None or view.export_price is not None:
        parts.append(Grid(station.grid_import_kw, station.grid_export_kw, view.export_price))
    extra = list(extra or [])
    parts.extend(extra)
    problem = StationProblem(ctx, parts)
    problem.solve(solver=solver, options=solver_options or {})
    vals = problem.values()
    names = extra_names(extra, ctx)
    extra_costs = {name: float(term.value) for name, term in ctx.costs.items() if name in names}
    return WindowPlan(rows, vals["ev_power_kw"], vals.get("capacity_shadow_per_kwh", np.zeros(w1 - w0)),
                      [{**info, **sv} for sv in problem.solves],
                      ess_kw=vals["ess_kw"] if storage is not None else None,
                      ess_energy_kwh=vals["ess_energy_kwh"] if storage is not None else None,
                      pv_kw=vals["pv_kw"], extra_costs=extra_costs)


def _storage_unit(view: Day, state: State, pol: Policy, w1: int) -> StorageUnit:
    """The storage of a window ending at ``w1``, from the state's energy."""
    storage = view.station.storage
    # the day's final energy must stay reachable: charging at full power after this window
    reachable = storage.final_kwh - storage.power_kw * storage.charge_efficiency * view.dt_h * (view.steps - w1)
    return StorageUnit(storage, initial_kwh=state.ess_state, final_kwh=max(reachable, storage.min_kwh),
                       terminal=pol.storage_terminal(view, w1), target_kwh=storage.final_kwh)


def _flow_window(view: Day, state: State, pol: Policy, fleet: EVFleet, ctx: Context, w0: int, w1: int, v2g: bool,
                 solver: str, solver_options: dict | None, info: dict) -> "WindowPlan | None":
    """A window by the flows (`evopt.station.flow`), or None if its policy's builders have no flow form.

    The site's own part (storage, curtailable PV) does not share anything with the vehicles when the
    grid has no limits and no export price (the caller's `flow.applicable`): the cost is linear in the
    net power and the station's capacity binds EV power only, so it is its own small LP, solved apart.
    """
    from . import flow

    station, dt = view.station, view.dt_h
    lay = fleet.layout(ctx)
    terms = flow.window_terms(pol.builders(view, state, fleet, w0, w1), ctx, lay)
    if terms is None:
        return None
    base = pol.base_ev_kw(view, state, w0, w1)
    price = np.asarray(view.price[w0:w1], float)
    if v2g and lay["v2g"].any():
        floor, head = flow.v2g_limits(fleet.vehicles, lay)
        cells, _, record = flow.solve_v2g_flow(lay, floor, head, price, station.capacity_kw, dt, w1 - w0,
                                               base_kw=base, cell_cost=terms[0], deferred=terms[1])
    else:
        cap = station.capacity_kw - (0.0 if base is None else base)
        cells, _, record = flow.solve_flow(lay, price, cap, dt, w1 - w0, cell_cost=terms[0], deferred=terms[1])
    ev_window = np.zeros((len(fleet.vehicles), w1 - w0))
    ev_window[lay["veh"], lay["step"]] = cells
    # the flow gives no duals (solver="HIGHS" does)
    plan = WindowPlan(np.zeros(0, int), ev_window, np.full(w1 - w0, np.nan), [{**info, **record}])
    if station.storage is None and not station.pv_curtailable:
        return plan
    site = [FixedLoad(), PV(curtailable=station.pv_curtailable)]
    if station.storage is not None:
        site.append(_storage_unit(view, state, pol, w1))
    problem = StationProblem(Context(day=view, start=w0, stop=w1), site)
    problem.solve(solver=solver, options=solver_options or {})
    vals = problem.values()
    plan.solves += [{**info, **sv, "part": "site"} for sv in problem.solves]
    plan.pv_kw = vals["pv_kw"]
    if station.storage is not None:
        plan.ess_kw, plan.ess_energy_kwh = vals["ess_kw"], vals["ess_energy_kwh"]
    return plan


def _interval_mode(pol) -> bool | str:
    """How a policy plans on known intervals: False (on the points), True (the early departure), "point"
    or "scenarios"."""
    on = getattr(pol, "plans_on", "point")
    if on == "scenarios":
        return on
    if on != "interval":
        return False
    return "point" if getattr(pol, "departure", "early") == "point" else True


def _levels(pol) -> tuple | None:
    if getattr(pol, "plans_on", "point") != "scenarios":
        return None
    return (np.asarray(pol.departure_levels, float), np.asarray(pol.energy_levels, float),
            float(getattr(pol, "uniform_share", 0.0)))


def _currency(currency, series) -> str | None:
    from ..checks import check_currency

    given = currency if currency is not None else getattr(series, "attrs", {}).get("currency")
    return check_currency(given, "currency" if currency is not None else "series.attrs['currency']")


def _replan_at(day: Day, view: Day, plan: np.ndarray, rows: np.ndarray, state: State, w0: int, next_start: int,
               restarts: list[int], k: int, replans: bool) -> int:
    """Where the committed part of a plan ends: ``next_start``, or earlier where the plan meets the
    truth (a restart is inserted there) for a policy that re-plans."""
    if not replans:
        return next_start
    s = first_surprise(day, view, plan, rows, state.delivered_kwh(day.dt_h), w0, next_start)
    if s < next_start:
        restarts.insert(k + 1, s)
    return s


def _report_known(result: ScheduleResult, day: Day) -> None:
    """The known values beside the truth in the per-vehicle table, and why a car was short of them."""
    v = day.vehicles
    t = result.vehicles
    t["known_energy_kwh"] = v["known_energy_kwh"].to_numpy(float)
    t["known_departure"] = pd.Series(v["known_departure"].array, index=t.index)
    # what it got of what was known: min(delivered, known) / known
    known = t.known_energy_kwh.to_numpy(float)
    t["shortfall_vs_known_kwh"] = np.clip(known - t.delivered_kwh.to_numpy(float), 0.0, None) \
        * (t.status != "rejected").to_numpy() + np.where(t.status == "rejected", known, 0.0)
    short = (t.status == "partly served").to_numpy()
    early = short & (v["departure"] < v["known_departure"]).to_numpy()
    more = short & (known + 1e-9 < v["energy_kwh"].to_numpy(float))
    why = np.where(early, "left before its known departure " + t.known_departure.astype(str) + "; ",
                   "") + np.where(more, "needed more than the known " + pd.Series(known).map("{:.3f}".format)
                                  + " kWh; ", "")
    t["reason"] = np.where(short, why + t.reason.astype(str), t.reason)


def extra_names(extra: list, ctx: Context) -> set[str]:
    """Cost terms that the user's extra builders added (the standard ones are recomputed from the flows)."""
    standard = {"export_adjustment", "deferred_energy", "ess_terminal", "early_charging", "ess_throughput",
                "v2g_throughput"}
    return {n for n in ctx.costs if n not in standard} if extra else set()


def uncontrolled_day(station: Station, vehicles: pd.DataFrame, series: pd.DataFrame, *,
                     resolution: str | pd.Timedelta = "1min", start=None, end=None, past_end: str = "error",
                     before_start: str = "error", dayfirst: bool = False,
                     date_format: str | None = None, currency: str | None = None) -> ScheduleResult:
    """The baseline (thesis test 1.1): every vehicle charges at full power from arrival until served.

    If the plugged-in vehicles together ask for more than the station's capacity at a step, each
    gets the same share of what it asks (the rule-based queue of [`evopt.run_queue`][evopt.run_queue] is the
    alternative). The storage stays idle and PV is used as it comes.

    Parameters
    ----------
    station, vehicles, series
        As for [`schedule_day`][evopt.station.schedule.schedule_day].
    resolution, start, end
        The step grid, as for [`schedule_day`][evopt.station.schedule.schedule_day].
    past_end, before_start, dayfirst, date_format, currency
        As for [`schedule_day`][evopt.station.schedule.schedule_day].

    Returns
    -------
    ScheduleResult
        Costs, per-vehicle rows, power flows of the uncontrolled baseline.
    """
    cur = _currency(currency, series)
    day = prepare_day(station, vehicles, series, resolution=resolution, start=start, end=end, past_end=past_end,
                      before_start=before_start, dayfirst=dayfirst, date_format=date_format)
    v = day.vehicles
    dt = day.dt_h
    active = (v["status"] != "rejected").to_numpy()
    first, end_ = v["first_step"].to_numpy(), v["end_step"].to_numpy()
    remaining = np.where(active, v["energy_kwh"].to_numpy(float), 0.0)
    max_kw = v["max_kw"].to_numpy(float)
    ev = np.zeros((len(v), day.steps))
    ff = v["first_frac"].to_numpy(float)
    lf = v["last_frac"].to_numpy(float)
    # the partial steps are the vehicle's own first and last (no window moves them here)
    for k in range(day.steps):
        present = (first <= k) & (k < end_) & (remaining > 0)
        # a partial first or last step: the vehicle is there for that share of it
        share_k = np.where(k == first, ff, np.where((k == end_ - 1) & (end_ - 1 > first), lf, 1.0))
        ask = np.where(present, np.minimum(max_kw * share_k, remaining / dt), 0.0)
        total = ask.sum()
        share = min(1.0, station.capacity_kw / total) if total > 0 else 0.0
        ev[:, k] = ask * share
        remaining -= ev[:, k] * dt
    storage = station.storage
    ess_energy = np.full(day.steps, storage.initial_kwh if storage is not None else 0.0)
    result = _finish(day, "uncontrolled", ev, np.zeros(day.steps), ess_energy, day.pv_kw.copy(), [], False)
    result.currency = cur
    if station.storage is not None and station.storage.final_kwh > station.storage.initial_kwh + 1e-9:
        result.notes.append("the idle storage ends below its required final energy")
    return result
