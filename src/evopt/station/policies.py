"""Scheduling policies: objects that own their windows (thesis 4.3).

A policy says, for the rolling engine of [`evopt.station.schedule.schedule_day`][evopt.station.schedule.schedule_day]:

- ``restarts(day)``: the steps where a window starts;
- ``horizon_steps(day)``: how far a window looks ahead;
- ``select(day, state, w0)``: which vehicles enter the window starting at ``w0``;
- ``window_fleet(day, state, rows, w0, w1)``: the vehicles as the window sees them (its cuts);
- ``builders(day, state, fleet, w0, w1)``: what ties the window's end to the rest of the day
  (terminal values, frozen schedules);
- ``commit(day, state, rows, values, w0, w1, next_start)``: what of the window's plan is kept.

Three are built in. [`Offline`][evopt.station.policies.Offline] is one LP over the whole day with every arrival known
(the
optimum online policies are judged against). [`MPC`][evopt.station.policies.MPC] (the default) re-optimises every
vehicle present at each restart and commits until the next; it restarts at every arrival as
well as every ``restart`` period, prices energy deferred past its window at the cheapest steps
left in each vehicle's stay and bounds it by the capacity left, and values a storage's energy
at the window's end at what buying it back will cost. [`ThesisPolicy`][evopt.station.policies.ThesisPolicy] is the
thesis's:
vehicles are scheduled once, at the first restart after they arrive, within one optimisation
period, and frozen. A user's policy is a class with the same methods (subclass
[`Policy`][evopt.station.policies.Policy]).

Prices are the day's series: a time-of-use tariff or a day-ahead price is known in advance, so
the terminal values use it as the forecast. Future arrivals are not known to the rolling policies.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ..checks import parse_timedelta
from ..errors import InputError
from .builders import DeferredEnergy, EarlyCharging, FrozenEV, cheapest_segments
from .model import Day

#: a vehicle whose remaining need is below this is served [kWh]
SERVED_TOL_KWH = 1e-6


@dataclass
class State:
    """What a rolling run knows between windows (the engine's, read and written by the policies).

    Attributes
    ----------
    ev
        Committed EV power per vehicle and step [kW]
    scheduled
        Vehicles frozen by a policy
    considered_from
        The first step each vehicle was in a window
    ess_state
        Storage energy at the current step [kWh]
    active
        Vehicles not rejected.
    """

    ev: np.ndarray
    scheduled: np.ndarray
    considered_from: np.ndarray
    active: np.ndarray
    ess_state: float = 0.0
    v2g: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    def delivered_kwh(self, dt: float, rows: np.ndarray | None = None) -> np.ndarray:
        ev = self.ev if rows is None else self.ev[rows]
        return ev.sum(axis=1) * dt


def duration_steps(value, day: Day, name: str) -> int:
    """A policy's duration (``value``, e.g. ``"3h"``) in steps of ``day``; it must be a whole number of them."""
    steps = parse_timedelta(value, name) / pd.Timedelta(hours=day.dt_h)
    if steps < 1 or abs(steps - round(steps)) > 1e-9:
        raise InputError(f"{name} = {value!r} must be a positive multiple of the resolution "
                         f"({pd.Timedelta(hours=day.dt_h)})")
    return int(round(steps))


class Policy(ABC):
    """Base of the scheduling policies (module docstring). A policy must say where its windows
    start and how long they are; the other methods default to re-optimising every vehicle present
    and committing until the next restart (MPC's)."""

    name = "policy"
    #: with known values apart from the truth (evopt.station.unfolding): restart at once when the
    #: plan meets the truth (a car leaves, fills up or outstays what was known)
    replans = False

    @abstractmethod
    def restarts(self, day: Day) -> np.ndarray:
        """The steps where windows start, increasing, the first 0."""

    @abstractmethod
    def horizon_steps(self, day: Day) -> int:
        """The length of a window [steps]."""

    def select(self, day: Day, state: State, w0: int) -> np.ndarray:
        v = day.vehicles
        owed = v["energy_kwh"].to_numpy() - state.delivered_kwh(day.dt_h) > SERVED_TOL_KWH
        # a served vehicle stays in the LP while V2G can still use it (discharge, recharge)
        present = (v["first_step"].to_numpy() <= w0) & (v["end_step"].to_numpy() > w0)
        return np.flatnonzero(state.active & (owed | state.v2g) & present)

    def window_fleet(self, day: Day, state: State, rows: np.ndarray, w0: int, w1: int) -> pd.DataFrame:
        sub = day.vehicles.iloc[rows].copy()
        delivered = state.delivered_kwh(day.dt_h, rows)
        sub["delivered_kwh"] = delivered
        sub["need_kwh"] = np.clip(sub["energy_kwh"].to_numpy() - delivered, 0.0, None)
        sub["first_step"] = np.maximum(sub["first_step"].to_numpy(), w0)
        return sub

    def builders(self, day: Day, state: State, fleet, w0: int, w1: int) -> list:
        return []

    def plan(self, day: Day, state: State, fleet: pd.DataFrame, w0: int, w1: int) -> np.ndarray | None:
        """The window's EV power [kW] (vehicles x steps) from a rule, or None (default) for the
        station LP built from the builders. A policy that plans itself leaves storage idle."""
        return None

    def storage_terminal(self, day: Day, w1: int) -> tuple[np.ndarray, np.ndarray] | None:
        return None

    def base_ev_kw(self, day: Day, state: State, w0: int, w1: int) -> np.ndarray | None:
        """EV power already frozen in the window (counted against the station's capacity)."""
        return None

    def commit(self, day: Day, state: State, rows: np.ndarray, ev_power: np.ndarray, w0: int, w1: int,
               next_start: int) -> None:
        keep = next_start - w0
        state.ev[rows, w0:next_start] = ev_power[:, :keep]


class Offline(Policy):
    """One LP over the whole day with every arrival known in advance: the offline optimum.

    It takes no parameters; it is the reference the rolling policies are measured against.
    """

    name = "offline"

    def restarts(self, day: Day) -> np.ndarray:
        return np.array([0])

    def horizon_steps(self, day: Day) -> int:
        return day.steps

    def select(self, day: Day, state: State, w0: int) -> np.ndarray:
        return np.flatnonzero(state.active)


@dataclass
class MPC(Policy):
    """Model predictive control over a rolling window (module docstring).

    Attributes
    ----------
    horizon
        The window's length (default 3 h).
    restart
        The period between regular restarts (default 30 min).
    admit
        What a vehicle arriving between restarts does until the next one: ``"auto"`` (default:
        "arrival" while the day's arrival steps are at most ``arrivals_per_restart`` per regular
        restart, else "immediate"), ``"arrival"`` (a window also starts at every step where a
        vehicle arrives, so that every arrival is planned with everyone present; an LP per arrival
        step), ``"immediate"`` (it charges at once, at its full power within the capacity the
        committed plan leaves, and is re-optimised at the next restart: no extra LP, for sites with
        an arrival every minute, where "arrival" would solve one LP a minute) or ``"restart"`` (it
        waits, as in the thesis). Measured on the bundled real days (evopt.station.real_days):
        "arrival" delivers 99.9-100 % of the offline optimum's energy, "immediate" 95-99 %; on the
        thesis day (1000 arrivals) "arrival" takes 529 LPs and 78 s, "immediate" 26 LPs and 2.6 s,
        which is what "auto" chooses there.
    terminal
        Price and bound the energy deferred past the window
        ([`DeferredEnergy`][evopt.station.builders.DeferredEnergy]) and value the
        storage's end energy; ``False`` reproduces the plain window LP (deferred energy free).
    arrivals_per_restart
        With ``admit="auto"``: restart at arrivals while the day's arrival steps are at most this
        many per regular restart (default 4).
    segments
        Pieces of each terminal price curve (default 6).
    early_share
        Scale of the early-charging hedge ([`EarlyCharging`][evopt.station.builders.EarlyCharging]; default 1: up to
        the day's price
        spread per kWh, scaled by how tight the station is); 0 turns it off.
    name
        The policy's name in results (default ``"mpc"``).
    """

    horizon: str | pd.Timedelta = "3h"
    restart: str | pd.Timedelta = "30min"
    admit: str = "auto"
    #: with admit="auto": restart at arrivals while they are at most this many per regular restart
    arrivals_per_restart: float = 4.0
    terminal: bool = True
    segments: int = 6
    early_share: float = 1.0
    name: str = "mpc"
    replans = True

    def __post_init__(self) -> None:
        if self.admit not in ("auto", "immediate", "arrival", "restart"):
            raise InputError(f"MPC: admit = {self.admit!r} must be 'auto', 'arrival', 'immediate' or 'restart'")
        self._mode = self.admit

    def admission(self, day: Day) -> str:
        """The admission rule for ``day``: ``admit``, with ``"auto"`` resolved (see the class docstring)."""
        if self.admit != "auto":
            return self.admit
        v = day.vehicles
        arrivals = np.unique(v["first_step"].to_numpy(int)[(v["status"] != "rejected").to_numpy()])
        regular = len(range(0, day.steps, duration_steps(self.restart, day, "restart")))
        return "arrival" if len(arrivals) <= self.arrivals_per_restart * regular else "immediate"

    def horizon_steps(self, day: Day) -> int:
        return duration_steps(self.horizon, day, "horizon")

    def restarts(self, day: Day) -> np.ndarray:
        grid = np.arange(0, day.steps, duration_steps(self.restart, day, "restart"))
        self._mode = self.admission(day)
        if self._mode != "arrival":
            return grid
        v = day.vehicles
        arrivals = v["first_step"].to_numpy(int)[(v["status"] != "rejected").to_numpy()]
        return np.union1d(grid, arrivals[arrivals < day.steps])

    def builders(self, day: Day, state: State, fleet, w0: int, w1: int) -> list:
        # hedge against arrivals the window does not know in proportion to how tight the station
        # is for the vehicles already present: their need against the capacity until they leave
        v = fleet.vehicles
        until = np.minimum(v["end_step"].to_numpy(int), w1).max(initial=w0 + 1) - w0
        tightness = float(v["need_kwh"].sum()) / (day.station.capacity_kw * day.dt_h * max(until, 1))
        spread = float(np.ptp(day.price)) if day.steps else 0.0
        weight = max(self.early_share * spread * min(1.0, tightness), 1e-4)
        out = [EarlyCharging(fleet, weight=weight)] if self.terminal else []
        if self.terminal and w1 < day.steps:
            out.append(DeferredEnergy(fleet, day.station.capacity_kw, segments=self.segments))
        return out

    def commit(self, day: Day, state: State, rows: np.ndarray, ev_power: np.ndarray, w0: int, w1: int,
               next_start: int) -> None:
        super().commit(day, state, rows, ev_power, w0, w1, next_start)
        if self._mode == "immediate":
            admit_immediately(day, state, w0 + 1, next_start)

    def storage_terminal(self, day: Day, w1: int) -> tuple[np.ndarray, np.ndarray] | None:
        s = day.station.storage
        if not self.terminal or s is None or w1 >= day.steps:
            return None
        rest = day.price[w1:]
        # a stored kWh costs price / charge efficiency; a step stores at most power x dt x efficiency
        kwh = np.full(len(rest), s.power_kw * day.dt_h * s.charge_efficiency)
        price, seg = cheapest_segments(rest / s.charge_efficiency, kwh, self.segments)
        return price, seg


@dataclass
class IntervalMPC(MPC):
    """MPC on intervals: secure the low end of each vehicle's energy interval by the early end of its
    departure interval ([`SecuredEnergy`][evopt.station.builders.SecuredEnergy], first), then fill towards the
    high end by the late end as capacity and price allow. Needs the ``known_*`` interval columns
    ([`evopt.station.unfolding`][evopt.station.unfolding]); with the truth alone it is MPC. Attributes as
    [`MPC`][evopt.station.policies.MPC],
    but ``early_share`` defaults to 10: with departures known only as intervals, energy deferred is
    energy a car may leave without (``benchmarks/value_of_prediction.py --early-share`` prints the
    measurement that chose it on the bundled ACN days)."""

    early_share: float = 10.0
    #: the departure the plan fills by: "early" (default, the interval's early end, then the known
    #: departure once it has passed) or "point" (the known departure; the low end is still secured
    #: by the early end)
    departure: str = "early"
    name: str = "interval-mpc"
    plans_on = "interval"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.departure not in ("early", "point"):
            raise InputError(f"IntervalMPC: departure = {self.departure!r} must be 'early' or 'point'")

    def builders(self, day: Day, state: State, fleet, w0: int, w1: int) -> list:
        from .builders import SecuredEnergy

        return super().builders(day, state, fleet, w0, w1) + [SecuredEnergy(fleet)]


@dataclass
class ScenarioMPC(MPC):
    """MPC on scenarios: serve the most energy in expectation over each vehicle's departure and energy
    scenarios, then at least cost ([`ScenarioEnergy`][evopt.station.builders.ScenarioEnergy]).

    The scenarios are quantiles of what is known (a predictor's point and interval; see
    [`evopt.station.unfolding.Beliefs.scenarios`][evopt.station.unfolding.Beliefs.scenarios]), conditioned on what the
    operator has seen
    by each restart. A kWh given now counts in every scenario where the car is still there; one left
    for later counts only in those where it stays: the plan front-loads the cars likely to leave
    soon and defers the ones that surely stay. Attributes as [`MPC`][evopt.station.policies.MPC], plus the quantile
    levels
    and the uniform share; the window is the rest of the day by default (every scenario's end is
    inside it). With a predictor's calibrated quantiles (``predict(..., quantiles=True)``, which
    [`evopt.station.value.session_day`][evopt.station.value.session_day] uses) the scenarios follow the predictor's
    real errors;
    with only an interval they are interpolated from its ends and the point.
    """

    horizon: str | pd.Timedelta = "48h"
    #: the departure quantiles' levels (equally likely scenarios)
    departure_levels: tuple[float, ...] = tuple(np.round(np.arange(0.05, 0.951, 0.05), 2))
    #: the energy quantiles' levels
    energy_levels: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 0.9)
    #: the share of each departure's probability spread evenly over its possible ends (a defence
    #: against a miscalibrated prediction; see Beliefs.scenarios). 0.1 was chosen on the bundled ACN
    #: May and June weekdays among 0.02, 0.1 and 0.3 (within 0.05 points of each other there; 0 loses up
    #: to 24 points on a day where a DC car, stating 12 h, leaves after 1 h); ``bench_value_of_prediction.py
    #: --uniform-share`` prints the comparison
    uniform_share: float = 0.1
    name: str = "scenario-mpc"
    plans_on = "scenarios"

    def __post_init__(self) -> None:
        super().__post_init__()
        for what, lv in (("departure_levels", self.departure_levels), ("energy_levels", self.energy_levels)):
            a = np.asarray(lv, float)
            if not len(a) or not np.all((a > 0) & (a < 1)) or np.any(np.diff(a) <= 0):
                raise InputError(f"ScenarioMPC: {what} = {lv!r} must be increasing levels in (0, 1)")
        if not 0 <= self.uniform_share < 1:
            raise InputError(f"ScenarioMPC: uniform_share = {self.uniform_share!r} must be in [0, 1)")

    def horizon_steps(self, day: Day) -> int:
        return min(duration_steps(self.horizon, day, "horizon"), day.steps)

    def builders(self, day: Day, state: State, fleet, w0: int, w1: int) -> list:
        from .builders import ScenarioEnergy

        return super().builders(day, state, fleet, w0, w1) + [ScenarioEnergy(fleet)]


@dataclass
class ThesisPolicy(Policy):
    """The thesis's rolling policy (section 4.3), kept for the reproduction of Table 4.3.

    At each restart the vehicles that arrived since the last one are scheduled within the
    optimisation period and frozen; what does not fit in the period (horizon x power) is not
    delivered.

    Attributes
    ----------
    horizon
        The optimisation period (default 3 h).
    restart
        The period between restarts (default 30 min).
    name
        The policy's name in results (default ``"thesis"``).
    """

    horizon: str | pd.Timedelta = "3h"
    restart: str | pd.Timedelta = "30min"
    name: str = "thesis"

    def horizon_steps(self, day: Day) -> int:
        return duration_steps(self.horizon, day, "horizon")

    def restarts(self, day: Day) -> np.ndarray:
        return np.arange(0, day.steps, duration_steps(self.restart, day, "restart"))

    def select(self, day: Day, state: State, w0: int) -> np.ndarray:
        v = day.vehicles
        present = (v["first_step"].to_numpy() <= w0) & (v["end_step"].to_numpy() > w0)
        return np.flatnonzero(state.active & ~state.scheduled & present)

    def window_fleet(self, day: Day, state: State, rows: np.ndarray, w0: int, w1: int) -> pd.DataFrame:
        sub = super().window_fleet(day, state, rows, w0, w1)
        # scheduled once: all of its demand within this optimisation period
        sub["end_step"] = np.minimum(sub["end_step"].to_numpy(), w1)
        if "carried_out" in sub:
            sub["carried_out"] = False
        return sub

    def base_ev_kw(self, day: Day, state: State, w0: int, w1: int) -> np.ndarray | None:
        base = state.ev[:, w0:w1].sum(axis=0)
        return base if base.any() else None

    def builders(self, day: Day, state: State, fleet, w0: int, w1: int) -> list:
        base = self.base_ev_kw(day, state, w0, w1)
        return [] if base is None else [FrozenEV(base)]

    def commit(self, day: Day, state: State, rows: np.ndarray, ev_power: np.ndarray, w0: int, w1: int,
               next_start: int) -> None:
        state.ev[rows, w0:w1] = ev_power
        state.scheduled[rows] = True


def admit_immediately(day: Day, state: State, a: int, b: int) -> None:
    """Vehicles arriving in steps [a, b) charge at once at full power, within the capacity left.

    The committed plan keeps its power; an arrival takes what capacity is left at each step, in
    arrival order (then by row), up to its power in that step (its share of a partial first
    step) and what it still needs. Its state is then re-optimised at the next restart.
    """
    from .model import cell_fractions

    v = day.vehicles
    first = v["first_step"].to_numpy(int)
    new = np.flatnonzero(state.active & (first >= a) & (first < b))
    if not len(new) or b <= a:
        return
    new = new[np.argsort(first[new], kind="stable")]
    dt = day.dt_h
    need = v["energy_kwh"].to_numpy(float)[new] - state.delivered_kwh(dt, new)
    max_kw = v["max_kw"].to_numpy(float)[new]
    end = v["end_step"].to_numpy(int)[new]
    cap = day.station.capacity_kw
    for k in range(a, b):
        present = (first[new] <= k) & (end > k) & (need > 1e-12)
        if not present.any():
            continue
        free = cap - state.ev[:, k].sum()
        share = cell_fractions(v, new, np.full(len(new), k))
        ask = np.where(present, np.minimum(max_kw * share, need / dt), 0.0)
        # the earliest arrivals first: each takes what is left after those before it
        take = np.clip(np.minimum(ask, free - (np.cumsum(ask) - ask)), 0.0, None)
        state.ev[new, k] = take
        need -= take * dt
    state.considered_from[new] = first[new]


def get_policy(policy: "str | Policy", horizon: str | pd.Timedelta = "3h",
               restart: str | pd.Timedelta = "30min") -> Policy:
    """A policy object from a name (``"mpc"``, ``"offline"`` or its alias ``"single"``, ``"thesis"``)."""
    if isinstance(policy, Policy):
        return policy
    if policy == "mpc":
        return MPC(horizon=horizon, restart=restart)
    if policy in ("offline", "single"):
        return Offline()
    if policy == "thesis":
        return ThesisPolicy(horizon=horizon, restart=restart)
    raise InputError(f"policy must be one of ('mpc', 'offline', 'single', 'thesis') or an evopt.station.Policy, "
                     f"got {policy!r}")
