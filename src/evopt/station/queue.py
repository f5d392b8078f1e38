"""Rule-based charging queue with waiting-time priority (thesis 2.5, 4.4, 4.6.3, Fig. 4.1).

When the plugged-in vehicles together ask for more power than the station's capacity P_CS, the
queue decides who charges. The rule, exactly, at every step k (length dt):

1. Each vehicle plugged in (arrived, not departed) with energy still owed *requests* power:
   r_i = min(max_kw_i, remaining_i / dt) standing alone, or, beside an LP schedule, its scheduled
   power plus any backlog it was denied earlier, within the same limits.
2. The *charging list* keeps its members from the previous step (a vehicle admitted charges until
   it is served or leaves: the thesis's "after a vehicle is charged at the desired amount, it is
   removed from the charging list"). Should their requests together exceed P_CS (a capacity that
   drops, or an LP schedule that rises), members are returned to the queue, lowest priority first,
   until they fit.
3. The *queue* is every other requesting vehicle, ordered by its priority key, lowest first:
       key_i = base_i - aging x waited_i
   with base_i the remaining energy [kWh] (``order="energy"``, the thesis's: small demands first),
   the arrival time [min] (``"fifo"``) or the departure time [min] (``"deadline"``), waited_i the
   minutes it has spent queued so far, and ``aging`` the rate [kWh/min for "energy", min/min
   otherwise] at which waiting lifts a vehicle (the thesis's waiting counter). Ties go to the
   earlier arrival, then the vehicle id.
4. Queued vehicles are admitted in that order while their request fits in the power left; the
   first that does not fit stops admission (``backfill=False``, strict order: no vehicle is
   overtaken by a later one in the order), or is skipped (``backfill=True``, first fit).
5. Admitted vehicles receive their request; queued ones wait (waited_i += dt); a vehicle that
   departs leaves with what it has, its shortfall reported.

Promise of the aging rule (``order="energy"``, strict order): a vehicle whose key has fallen below
every newcomer's (after waiting remaining / aging minutes, since a newcomer's key is at least 0)
is overtaken by no vehicle arriving later. The tests check it.

A vehicle whose request alone exceeds P_CS (max_kw > P_CS) is treated as asking P_CS: it is named
in ``result.notes``. Vehicles that find every slot taken are rejected, as in the LP.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..errors import InputError
from ..checks import as_float, parse_timedelta, parse_timestamp, shown
from .model import Station, check_vehicles, reject_without_slot

ORDERS = ("energy", "fifo", "deadline")


@dataclass
class QueueResult:
    """A simulated queue day.

    Attributes
    ----------
    steps
        Per step: time, queue_length, charging_count, power_kw, capacity_kw.
    vehicles
        Per vehicle: arrival, departure, energy_kwh, start (first step charging), finish (served),
        waiting_min (minutes queued), delivered_kwh, shortfall_kwh, status, reason.
    summary
        Mean / P95 / max waiting [min], served share, energy owed [kWh].
    power, states
        Time x vehicle_id power [kW] and state (``keep_power=True``).
    """

    steps: pd.DataFrame
    vehicles: pd.DataFrame
    summary: dict
    power: pd.DataFrame | None = None
    states: pd.DataFrame | None = None  #: time x vehicle_id: 0 idle, 1 queued, 2 charging (keep_power=True)
    notes: list[str] = field(default_factory=list)

    def plot(self, path: str | None = None):
        """Queue length over the day (thesis Fig. 4.15) and the distribution of waiting times."""
        import matplotlib.pyplot as plt

        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4), width_ratios=[2, 1])
        ax1.step(self.steps.time, self.steps.queue_length, where="post", label="queued")
        ax1.step(self.steps.time, self.steps.charging_count, where="post", label="charging", lw=0.8)
        ax1.set_ylabel("vehicles")
        ax1.set_title("vehicles in the queue (thesis Fig. 4.15)")
        ax1.legend()
        waited = self.vehicles.loc[self.vehicles.status != "rejected", "waiting_min"]
        ax2.hist(waited, bins=30)
        ax2.set_xlabel("waiting time [min]")
        ax2.set_ylabel("vehicles")
        ax2.set_title(f"mean {self.summary['mean_wait_min']:.1f}, P95 {self.summary['p95_wait_min']:.1f} min")
        fig.tight_layout()
        if path:
            fig.savefig(path, dpi=120)
        return fig


def _grid(vehicles: pd.DataFrame, resolution, start, end, capacity_kw):
    res = parse_timedelta(resolution, "resolution")
    if res <= pd.Timedelta(0):
        raise InputError(f"resolution = {resolution!r} must be positive")
    if len(vehicles) == 0 and (start is None or end is None):
        times = pd.DatetimeIndex([])  # an empty fleet is an empty day, not an error
    else:
        start = vehicles["arrival"].min().floor(res) if start is None else parse_timestamp(start, "start")
        end = vehicles["departure"].max().ceil(res) if end is None else parse_timestamp(end, "end")
        times = pd.date_range(start, end, freq=res, inclusive="left")
    if isinstance(capacity_kw, pd.Series):
        given = pd.to_numeric(capacity_kw, errors="coerce").to_numpy(float)
        bad = ~(np.isfinite(given) & (given >= 0))
        if bad.any():
            # a gap in the series is refused where it is, not filled from the value before it
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"capacity_kw is {shown(capacity_kw.iat[k])} at {capacity_kw.index[k]}: "
                             "not a number >= 0 (fill gaps explicitly)")
        cap = capacity_kw.reindex(capacity_kw.index.union(times)).ffill().loc[times].to_numpy(float)
        if not np.isfinite(cap).all() or (cap < 0).any():
            k = int(np.flatnonzero(~(np.isfinite(cap) & (cap >= 0)))[0])
            raise InputError(f"capacity_kw is missing or negative at {times[k]}")
    else:
        if not (np.isfinite(capacity_kw) and capacity_kw > 0):
            raise InputError(f"capacity_kw = {capacity_kw!r} must be a positive number")
        cap = np.full(len(times), float(capacity_kw))
    return times, res, cap


def run_queue(station: Station | float, vehicles: pd.DataFrame, *, order: str = "energy", aging: float = 0.1,
              backfill: bool = False, schedule: pd.DataFrame | None = None, capacity_kw: float | pd.Series | None = None,
              resolution: str | pd.Timedelta = "1min", start=None, end=None, keep_power: bool = False) -> QueueResult:
    """Simulate the rule-based queue over a day (the module docstring states the rule).

    Parameters
    ----------
    station
        A [`Station`][evopt.station.model.Station] (its slots, slot_kw and capacity_kw = P_CS), or P_CS
        alone [kW] (then slots are unlimited and ``max_kw`` must be in the table).
    vehicles
        ``vehicle_id``, ``arrival``, ``departure``, ``energy_kwh``, optional ``max_kw``.
    order
        The priority key's base: ``"energy"`` (remaining energy [kWh], small demands first: the
        thesis's rule), ``"fifo"`` (arrival time) or ``"deadline"`` (departure time).
    aging
        The rate at which waiting lifts a queued vehicle [kWh/min for "energy", min/min otherwise;
        default 0.1]: key = base - aging x minutes waited.
    backfill
        ``False`` (default): admission stops at the first vehicle that does not fit (strict order);
        ``True``: that vehicle is skipped and later ones may fit (first fit).
    schedule
        An LP's ``ev_power`` (time x vehicle_id, kW) for the combined mode: vehicles request their
        scheduled power (plus backlog) and the queue decides who charges where the capacity binds.
    capacity_kw
        P_CS [kW], or a time series of it (e.g. less PV than forecast); default the station's.
    resolution, start, end
        The step grid, as for [`evopt.schedule_day`][evopt.schedule_day].
    keep_power
        Keep the time x vehicle power and state tables (memory: two floats per vehicle and step).

    Returns
    -------
    QueueResult
        Per-vehicle rows (waiting, delivered, shortfall, status and reason), the queue per step, the summary and notes.
    """
    if order not in ORDERS:
        raise InputError(f"order must be one of {ORDERS}, got {order!r}")
    if not (np.isfinite(aging) and aging >= 0):
        raise InputError(f"aging = {aging!r} must be a number >= 0")
    v, slots, slot_kw, cap0 = _queue_vehicles(station, vehicles)
    times, res, cap = _grid(v, resolution, start, end, cap0 if capacity_kw is None else capacity_kw)
    first, last = _queue_steps(v, times, res)
    notes = []
    max_kw = v["max_kw"].to_numpy(float)
    too_big = max_kw > cap.min(initial=np.inf)
    if too_big.any():
        ids = v.vehicle_id[too_big].tolist()
        notes.append(f"vehicles {ids[:5]}{'...' if len(ids) > 5 else ''} ask more than P_CS alone: they are given at most P_CS")
    n = len(v)
    status = np.array([""] * n, dtype=object)
    reason = np.array([""] * n, dtype=object)
    status[last <= first] = "rejected"
    reason[last <= first] = "plugged in for less than one step"
    if slots is not None:
        reject_without_slot(first, last, slots, status, reason)
    sched = _schedule_requests(schedule, v, times)
    sim = _QueueRun(v, first, last, max_kw, cap, res / pd.Timedelta(hours=1), status, sched, order, aging, backfill,
                    keep_power)
    for k in range(len(times)):
        sim.step(k)
    return _queue_result(sim, v, times, res, status, reason, schedule, notes)


def _queue_vehicles(station: Station | float, vehicles: pd.DataFrame):
    """The checked vehicles with their ``max_kw`` (the charger's where not given, never above it), the
    station's slots, slot power and P_CS."""
    v = check_vehicles(vehicles)
    if isinstance(station, Station):
        slots, slot_kw, cap0 = station.slots, station.slot_kw, station.capacity_kw
    else:
        slots, slot_kw, cap0 = None, None, as_float(station, "capacity_kw (the station)", positive=True)
    if "max_kw" not in v:
        v["max_kw"] = np.nan
    if len(v) and v["max_kw"].isna().any():
        if slot_kw is None:
            missing = v.vehicle_id[v["max_kw"].isna()].iloc[0]
            raise InputError(f"vehicles: max_kw of vehicle {missing!r} is missing and no station gives slot_kw")
        v["max_kw"] = v["max_kw"].fillna(slot_kw)
    if slot_kw is not None:
        v["max_kw"] = v["max_kw"].clip(upper=slot_kw)
    return v, slots, slot_kw, cap0


def _queue_steps(v: pd.DataFrame, times: pd.DatetimeIndex, res: pd.Timedelta) -> tuple[np.ndarray, np.ndarray]:
    """Each vehicle's first step and the step after its last (its whole steps inside the stay)."""
    from ..checks import align_zone

    T, n = len(times), len(v)
    t0 = times[0] if T else pd.Timestamp(0)
    for col in ("arrival", "departure"):
        if not n:  # no vehicle: empty times in the grid's zone
            v[col] = align_zone(v[col], times.tz, f"vehicles: {col}")
    first = np.ceil(((v["arrival"] - t0) / res).to_numpy(float) - 1e-9).astype(int)
    last = np.floor(((v["departure"] - t0) / res).to_numpy(float) + 1e-9).astype(int)
    # outside the grid is an error; inside its last step but for less than a whole step is a vehicle
    # rejected for its short stay (first = T, no whole step), not an error
    outside = ((v["arrival"] < t0) | (v["arrival"] >= t0 + T * res)).to_numpy() if T else np.zeros(n, bool)
    if outside.any():
        k = int(np.flatnonzero(outside)[0])
        raise InputError(f"vehicles: arrival ({v.arrival[k]}) of vehicle {v.vehicle_id[k]!r} is outside [{t0}, {times[-1] + res})")
    first = np.minimum(first, T)
    return first, np.clip(last, first, T)


def _schedule_requests(schedule: pd.DataFrame | None, v: pd.DataFrame, times: pd.DatetimeIndex) -> np.ndarray | None:
    """An LP's ``ev_power`` as each vehicle's requested power per step (vehicle x step, kW, charging only)."""
    if schedule is None:
        return None
    if not isinstance(schedule, pd.DataFrame):
        raise InputError("schedule: expected a DataFrame (time x vehicle_id, kW), e.g. ScheduleResult.ev_power")
    unknown = sorted(set(map(str, schedule.columns)) - set(v.vehicle_id))
    if unknown:
        raise InputError(f"schedule: vehicles {unknown[:5]} are not in the vehicles table")
    sched = schedule.rename(columns=str).reindex(columns=v.vehicle_id).reindex(times).fillna(0.0).to_numpy(float).T
    return np.clip(sched, 0.0, None)  # discharging (V2G) is never queued


class _QueueRun:
    """The queue's state over the day, advanced by one `step` per time step."""

    def __init__(self, v, first, last, max_kw, cap, dt, status, sched, order, aging, backfill, keep_power):
        n, T = len(v), len(cap)
        self.first, self.last, self.max_kw, self.cap, self.dt, self.sched = first, last, max_kw, cap, dt, sched
        self.order, self.aging, self.backfill, self.status = order, aging, backfill, status
        self.energy = v["energy_kwh"].to_numpy(float)
        self.remaining = np.where(status == "rejected", 0.0, self.energy)
        self.base_rank = {"energy": None, "fifo": first * dt * 60.0, "deadline": last * dt * 60.0}[order]
        tiebreak = np.lexsort((v.vehicle_id.to_numpy(), first))  # arrival, then id
        self.tie_pos = np.empty(n, dtype=float)
        self.tie_pos[tiebreak] = np.arange(n)
        self.waited, self.delivered, self.scheduled_so_far = np.zeros(n), np.zeros(n), np.zeros(n)
        self.start_step, self.finish_step = np.full(n, -1), np.full(n, -1)
        self.charging = np.zeros(n, dtype=bool)
        self.power = np.zeros((n, T)) if keep_power else None
        self.state = np.zeros((n, T), dtype=np.int8) if keep_power else None  # 0 idle, 1 queued, 2 charging
        self.q_len, self.c_cnt, self.p_tot = np.zeros(T, int), np.zeros(T, int), np.zeros(T)
        self.by_arrival = np.argsort(first, kind="stable")
        self.ptr = 0
        self.active = np.zeros(0, dtype=int)

    def _present(self, k: int) -> np.ndarray:
        """The vehicles plugged in at step k that still need energy."""
        n = len(self.first)
        while self.ptr < n and self.first[self.by_arrival[self.ptr]] <= k:
            i = self.by_arrival[self.ptr]
            if self.status[i] != "rejected":
                self.active = np.append(self.active, i)
            self.ptr += 1
        if len(self.active):
            self.active = self.active[(self.last[self.active] > k) & (self.remaining[self.active] > 1e-12)]
        return self.active

    def _admit(self, a: np.ndarray, ask: np.ndarray, wants: np.ndarray, k: int) -> np.ndarray:
        """Who charges at step k (the rule's steps 2-4): incumbents that no longer fit leave, lowest
        priority first; then admission in priority order while the request fits."""
        base = self.remaining[a] if self.order == "energy" else self.base_rank[a]
        key = base - self.aging * self.waited[a]
        prio = np.lexsort((self.tie_pos[a], key))  # positions in a, highest priority first
        member = self.charging[a] & wants
        used = float(ask[member].sum())
        if used > self.cap[k] + 1e-9:
            for j in prio[::-1]:
                if member[j]:
                    member[j] = False
                    used -= ask[j]
                    if used <= self.cap[k] + 1e-9:
                        break
        free = self.cap[k] - used
        for j in prio:
            if member[j] or not wants[j]:
                continue
            if ask[j] <= free + 1e-9:
                member[j] = True
                free -= ask[j]
            elif not self.backfill:
                break
        return member

    def step(self, k: int) -> None:
        a = self._present(k)
        if not len(a):
            return
        dt = self.dt
        ask = np.minimum(np.minimum(self.max_kw[a], self.cap[k]), self.remaining[a] / dt)
        if self.sched is not None:
            backlog = np.clip(self.scheduled_so_far[a] - self.delivered[a], 0.0, None) / dt
            ask = np.minimum(ask, self.sched[a, k] + backlog)
        wants = ask > 1e-12
        member = self._admit(a, ask, wants, k)
        given = np.where(member, ask, 0.0)
        queued = wants & ~member
        self.charging[a] = member | (self.charging[a] & ~wants)  # a member asking 0 (LP pause) keeps its place
        self.delivered[a] += given * dt
        self.remaining[a] -= given * dt
        if self.sched is not None:
            self.scheduled_so_far[a] += self.sched[a, k] * dt
        self.waited[a[queued]] += dt * 60.0
        newly = member & (self.start_step[a] < 0)
        self.start_step[a[newly]] = k
        done = member & (self.remaining[a] <= 1e-9)
        self.finish_step[a[done]] = k + 1
        self.charging[a[done]] = False
        if self.power is not None:
            self.power[a, k] = given
            self.state[a, k] = np.where(member, 2, np.where(queued, 1, 0))
        self.q_len[k], self.c_cnt[k], self.p_tot[k] = int(queued.sum()), int(member.sum()), float(given.sum())


def _queue_result(sim: _QueueRun, v: pd.DataFrame, times: pd.DatetimeIndex, res: pd.Timedelta, status: np.ndarray,
                  reason: np.ndarray, schedule: pd.DataFrame | None, notes: list[str]) -> QueueResult:
    """Every vehicle out with its status and a true reason; the per-step table and the summary."""
    n, dt, energy, delivered, waited = len(v), sim.dt, sim.energy, sim.delivered, sim.waited
    short = np.clip(energy - delivered, 0.0, None)
    short[short < 1e-9] = 0.0
    rejected = status == "rejected"
    status = np.where(rejected, "rejected", np.where(short == 0.0, "served", "partly served"))
    planned = sim.sched.sum(axis=1) * dt if sim.sched is not None else None
    listed = set(map(str, schedule.columns)) if schedule is not None else set()
    for i in np.flatnonzero(status == "partly served"):
        own = sim.max_kw[i] * (sim.last[i] - sim.first[i]) * dt
        if own + 1e-9 < energy[i]:
            reason[i] = "dwell x power below demand"
        elif planned is not None and str(v.vehicle_id.iat[i]) not in listed:
            # beside a schedule, the queue gives what the schedule plans: a vehicle it leaves out gets nothing
            reason[i] = "not in the schedule"
        elif planned is not None and planned[i] + 1e-9 < energy[i]:
            reason[i] = f"the schedule planned {planned[i]:.3f} of its {energy[i]:.3f} kWh"
        else:
            reason[i] = f"left after {waited[i]:.0f} min in the queue"
    table = pd.DataFrame({
        "vehicle_id": v.vehicle_id, "arrival": v.arrival, "departure": v.departure, "energy_kwh": energy,
        "start": [times[s] if s >= 0 else pd.NaT for s in sim.start_step],
        "finish": [times[f - 1] + res if f > 0 else pd.NaT for f in sim.finish_step],
        "waiting_min": waited, "delivered_kwh": delivered, "shortfall_kwh": np.where(rejected, energy, short),
        "status": status, "reason": np.where(status == "served", "", reason)})
    w = table.loc[~rejected, "waiting_min"]
    summary = {"vehicles": n, "served": int((status == "served").sum()),
               "served_share": float(np.mean(status == "served")) if n else float("nan"),
               "rejected": int(rejected.sum()), "mean_wait_min": float(w.mean()) if len(w) else 0.0,
               "p95_wait_min": float(np.percentile(w, 95)) if len(w) else 0.0,
               "max_wait_min": float(w.max()) if len(w) else 0.0, "energy_delivered_kwh": float(delivered.sum()),
               "energy_owed_kwh": float(table.shortfall_kwh.sum()), "max_queue": int(sim.q_len.max(initial=0)),
               "peak_power_kw": float(sim.p_tot.max(initial=0))}
    steps = pd.DataFrame({"time": times, "queue_length": sim.q_len, "charging_count": sim.c_cnt,
                          "power_kw": sim.p_tot, "capacity_kw": sim.cap})
    cols = v.vehicle_id.to_list()
    pw = pd.DataFrame(sim.power.T, index=times, columns=cols) if sim.power is not None else None
    st = pd.DataFrame(sim.state.T, index=times, columns=cols) if sim.state is not None else None
    return QueueResult(steps=steps, vehicles=table, summary=summary, power=pw, states=st, notes=notes)
