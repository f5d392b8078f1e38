"""Replay a day of sessions through a live station, with simulated chargers that draw what they are allowed.

[`replay_day`][evopt.service.replay.replay_day] is the operator's dress rehearsal and the live station's test: each
step it sends
what a station management system would (a car plugs in with what its driver said, the meters
advance, a full car stops drawing, a car leaves), lets the station re-plan, and has every car draw
its set-point as a real one does: nothing outside its true stay, its partial first and last steps
by their shares, nothing once its battery is full (its true energy). The result is the energy each
car really took per step, so it can be put beside [`schedule_day`][evopt.station.schedule.schedule_day] with the
same information.

``send(events)`` is how a step's events reach the station, as one batch (the station re-plans once,
after all of them, as [`schedule_day`][evopt.station.schedule.schedule_day] does at a step):
[`LiveStation.handle_many`][evopt.service.live.LiveStation.handle_many]
directly, or a client of the REST service's ``POST /events``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..station.model import Station, prepare_day
from ..station.unfolding import FULL_TOL_KWH, clamp_to_truth


@dataclass
class ReplayResult:
    """What the cars took: ``ev_kw`` (vehicles x steps, the day's rows), the day (the truth), the cost
    at the series' prices and the number of events sent."""

    ev_kw: np.ndarray
    times: pd.DatetimeIndex
    vehicle_ids: list[str]
    delivered_kwh: float
    cost: float
    events: int

    def per_vehicle(self) -> pd.Series:
        """Energy delivered per vehicle [kWh]."""
        dt = (self.times[1] - self.times[0]) / pd.Timedelta(hours=1) if len(self.times) > 1 else 0.0
        return pd.Series(self.ev_kw.sum(axis=1) * dt, index=self.vehicle_ids, name="delivered_kwh")


def res_of(day) -> pd.Timedelta:
    return pd.Timedelta(hours=day.dt_h)


class DayReplay:
    """A day of sessions replayed step by step through a live station (module docstring).

    ``vehicles`` holds the truth (``arrival``, ``departure``, ``energy_kwh``) and what is known
    (``known_departure``, ``known_energy_kwh`` and optionally their intervals, as
    [`with_known`][evopt.station.unfolding.with_known] gives them); ``series`` (``price_per_kwh`` [$/kWh],
    ``load_kw``, ``pv_kw``) is sent as the day's forecast before its first step. Meters report
    every ``meter_every`` steps (and at each stop). ``send`` can be replaced between steps (a
    restarted service, a new client)."""

    def __init__(self, send: Callable[[list[dict]], dict], station: Station, vehicles: pd.DataFrame,
                 series: pd.DataFrame, *, resolution: str = "5min", start=None, end=None, meter_every: int = 1) -> None:
        self.send = send
        self.station = station
        self.day = day = prepare_day(station, vehicles, series, resolution=resolution, start=start, end=end,
                                     past_end="cut")
        v = day.vehicles
        self.ids = v["vehicle_id"].astype(str).tolist()
        self.first, self.end_step = v["first_step"].to_numpy(int), v["end_step"].to_numpy(int)
        self.truth = v["energy_kwh"].to_numpy(float)
        self.ev = np.zeros((len(v), day.steps))
        self.full_told = np.zeros(len(v), bool)
        self.cum = np.zeros(len(v))
        res = pd.Timedelta(hours=day.dt_h)
        self.iso = [t.isoformat() for t in day.times] + [(day.times[-1] + res).isoformat()]
        self.meter_every = int(meter_every)
        self.events = 0
        self.k = 0
        self._meters: list[dict] = []
        self._post([{"kind": "prices", "points": [
            {"time": t, "price_per_kwh": float(p), "load_kw": float(lk), "pv_kw": float(pk)}
            for t, p, lk, pk in zip(self.iso, day.price, day.load_kw, day.pv_kw)]}])

    def _post(self, batch: list[dict]) -> dict:
        self.events += len(batch)
        return self.send(batch)

    def _start_body(self, i: int) -> dict:
        v = self.day.vehicles
        body = {"kind": "session_start", "session_id": self.ids[i], "time": self.iso[self.k],
                "arrival": pd.Timestamp(v.arrival.iat[i]).isoformat(), "max_kw": float(v.max_kw.iat[i])}
        if "known_departure" in v:
            body["departure"] = pd.Timestamp(v.known_departure.iat[i]).isoformat()
            body["energy_kwh"] = float(v.known_energy_kwh.iat[i])
            for col in ("departure_early", "departure_late"):
                if "known_" + col in v and pd.notna(v["known_" + col].iat[i]):
                    body[col] = pd.Timestamp(v["known_" + col].iat[i]).isoformat()
            for col in ("energy_low_kwh", "energy_high_kwh"):
                if "known_" + col in v and pd.notna(v["known_" + col].iat[i]):
                    body[col] = float(v["known_" + col].iat[i])
        if self.station.ports is not None:
            body["port"] = str(v.port.iat[i])
        return body

    def step(self) -> dict:
        """One step: the step's events and a tick as one batch, then every car draws its set-point."""
        k, dt = self.k, self.day.dt_h
        t = self.iso[k]
        batch = self._meters
        v = self.day.vehicles
        here = (self.first <= k) & (self.end_step > k)
        # a car full at the step's start says so first (it stopped drawing before anything else)
        done = np.flatnonzero(here & ~self.full_told & (self.cum >= self.truth - FULL_TOL_KWH))
        batch += [{"kind": "charging_state", "session_id": self.ids[i], "time": t, "state": "SuspendedEV"}
                  for i in done]
        self.full_told[done] = True
        # the step's arrivals and departures in the order they happened, each at its own time (a car
        # that left at 07:20:05 frees its port for one that plugs in at 07:20:13)
        moves = [(pd.Timestamp(v.arrival.iat[i]), 1, self._start_body(i)) for i in np.flatnonzero(self.first == k)]
        # a car leaving in this step draws its share of it first (the set-point it had): its meter
        # at the stop is what it had at the step's start plus that, sent with the next step's meters
        moves += [(pd.Timestamp(v.departure.iat[i]), 0,
                   {"kind": "session_stop", "session_id": self.ids[i], "time": pd.Timestamp(v.departure.iat[i]).isoformat()})
                  for i in np.flatnonzero(self.end_step == k + 1) if v.departure.iat[i] < self.day.times[-1] + res_of(self.day)]
        batch += [m[2] for m in sorted(moves, key=lambda m: (m[0], m[1]))]
        batch.append({"kind": "tick", "time": t})
        out = self._post(batch)
        self._meters = []
        sp = out["setpoints_kw"]
        self.ev[:, k] = [float(sp.get(sid, 0.0)) if here[i] else 0.0 for i, sid in enumerate(self.ids)]
        clamp_to_truth(self.day, self.ev, k, k + 1)
        self.cum += self.ev[:, k] * dt
        if (k + 1) % self.meter_every == 0:
            self._meters = [{"kind": "meter", "session_id": self.ids[i], "time": self.iso[k + 1],
                             "delivered_kwh": float(self.cum[i])}
                            for i in np.flatnonzero(here & (self.end_step > k + 1))]
        # the final reading of the cars that left in this step, at the time they left
        self._meters += [{"kind": "meter", "session_id": self.ids[i],
                          "time": pd.Timestamp(self.day.vehicles.departure.iat[i]).isoformat(),
                          "delivered_kwh": float(self.cum[i])} for i in np.flatnonzero(here & (self.end_step == k + 1))]
        self.k += 1
        return out

    def run(self, steps: int | None = None) -> "ReplayResult":
        """Run ``steps`` more steps (default to the day's end); the result so far."""
        stop = self.day.steps if steps is None else min(self.k + int(steps), self.day.steps)
        while self.k < stop:
            self.step()
        return self.result()

    def result(self) -> "ReplayResult":
        dt = self.day.dt_h
        return ReplayResult(ev_kw=self.ev.copy(), times=self.day.times, vehicle_ids=list(self.ids),
                            delivered_kwh=float(self.ev.sum() * dt),
                            cost=float((self.ev.sum(axis=0) @ self.day.price) * dt), events=self.events)


def replay_day(send: Callable[[list[dict]], dict], station: Station, vehicles: pd.DataFrame, series: pd.DataFrame, *,
               resolution: str = "5min", start=None, end=None, meter_every: int = 1) -> ReplayResult:
    """The whole day of [`DayReplay`][evopt.service.replay.DayReplay] at once: what the cars took."""
    return DayReplay(send, station, vehicles, series, resolution=resolution, start=start, end=end,
                     meter_every=meter_every).run()
