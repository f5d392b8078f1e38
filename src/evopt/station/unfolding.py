"""Sessions as they unfold: a plan made on what is known, a day that runs on what is true.

A vehicles table may carry, beside the truth (``departure``, ``energy_kwh``), what the operator
knows at arrival: ``known_departure`` and ``known_energy_kwh`` (a driver's stated inputs, or a
prediction from [`evopt.demand.sessions`][evopt.demand.sessions]), optionally with an interval
(``known_departure_early``/``known_departure_late``, ``known_energy_low_kwh``/``known_energy_high_kwh``).
Then [`evopt.station.schedule_day`][evopt.station.schedule.schedule_day] runs the day in two layers:

- the policy plans on a [`Beliefs`][evopt.station.unfolding.Beliefs] view of the day, refreshed at every restart: a
vehicle
  that has left is gone, a vehicle whose battery is full needs nothing more, a vehicle still there
  past its known departure is expected to stay until the late end of its interval (else another
  ``overstay``), and one that still draws after its known energy is expected to take up to the high end
  of its interval (else another ``overstay`` at full power);
- the committed power is what the cars really take: nothing after a car truly leaves, nothing
  after its battery is full (its true ``energy_kwh``; ACN's ``doneChargingTime`` bounds it in
  `session_vehicles`).

A policy that re-plans (``Policy.replans``) restarts at once when the plan meets the truth: a car
leaves, fills up, or outstays what was known. The result's per-vehicle table reports the known
values beside the truth, so delivered energy can be judged against both.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from ..errors import InputError
from .model import Day

KNOWN = ("known_departure", "known_energy_kwh")
INTERVAL = ("known_departure_early", "known_departure_late", "known_energy_low_kwh", "known_energy_high_kwh")
#: the nominal coverage of the known intervals that scenarios read them at (the predictors' default)
INTERVAL_LEVEL = 0.8
#: a vehicle whose battery is within this of full is full [kWh]
FULL_TOL_KWH = 1e-6


def has_known(vehicles: pd.DataFrame) -> bool:
    """Whether a vehicles table says what is known apart from what is true."""
    present = [c for c in KNOWN if c in vehicles.columns]
    if present and len(present) < len(KNOWN):
        raise InputError(f"vehicles: {present[0]} without {[c for c in KNOWN if c not in present][0]}: what is "
                         "known needs both the departure and the energy")
    return bool(present)


@dataclass
class Beliefs:
    """The known view of a day that the policy plans on (module docstring).

    Built once per day from the prepared (true) day; [`at`][evopt.station.unfolding.Beliefs.at] gives the day as known
    at a step.
    """

    day: Day
    overstay_steps: int
    known_end: np.ndarray
    late_end: np.ndarray
    known_energy: np.ndarray
    high_energy: np.ndarray
    early_end: np.ndarray
    low_energy: np.ndarray
    known_last_frac: np.ndarray
    #: (levels, values per vehicle and level): the known departure's quantiles [steps], energy's [kWh]
    departure_knots: tuple = ()
    energy_knots: tuple = ()

    @classmethod
    def of(cls, day: Day, overstay: str | pd.Timedelta = "1h") -> "Beliefs":
        from ..checks import parse_timedelta

        v = day.vehicles
        res = pd.Timedelta(hours=day.dt_h)
        t0 = day.times[0]
        first = v["first_step"].to_numpy(int)

        def step_of(col: str, fallback: np.ndarray) -> np.ndarray:
            if col not in v:
                return fallback
            t = pd.to_datetime(v[col])
            if t.dt.tz is None and day.times.tz is not None:
                t = t.dt.tz_localize(day.times.tz)
            elif day.times.tz is not None:
                t = t.dt.tz_convert(day.times.tz)
            raw = ((t - t0) / res).to_numpy(dtype=float)
            out = np.where(np.isfinite(raw), np.ceil(raw - 1e-9), fallback)
            return np.clip(out, first + 1, day.steps).astype(int)

        def energy_of(col: str, fallback: np.ndarray) -> np.ndarray:
            if col not in v:
                return fallback
            x = pd.to_numeric(v[col], errors="coerce").to_numpy(float)
            return np.where(np.isfinite(x), np.clip(x, 0.0, None), fallback)

        known_energy = pd.to_numeric(v["known_energy_kwh"], errors="coerce").to_numpy(float)
        bad = ~np.isfinite(known_energy) | (known_energy < 0)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"vehicles: known_energy_kwh of vehicle {v.vehicle_id.iat[k]!r} is "
                             f"{v.known_energy_kwh.iat[k]!r}; it must be a number >= 0")
        known_end = step_of("known_departure", np.full(len(v), np.nan))
        if "known_departure" in v and pd.to_datetime(v["known_departure"]).isna().any():
            k = int(np.flatnonzero(pd.to_datetime(v["known_departure"]).isna().to_numpy())[0])
            raise InputError(f"vehicles: known_departure of vehicle {v.vehicle_id.iat[k]!r} is missing")
        # the share of its last step the car is there if it leaves when known (1 for a one-step stay:
        # its first step's share holds there)
        kd = pd.to_datetime(v["known_departure"])
        raw = ((kd - t0) / res).to_numpy(dtype=float)
        known_last_frac = np.where(known_end - 1 > first, np.clip(raw - (known_end - 1), 0.0, 1.0), 1.0)
        steps = parse_timedelta(overstay, "overstay") / res
        if steps < 1:
            raise InputError(f"overstay = {overstay!r} must be at least one step ({res})")
        late_end = np.maximum(step_of("known_departure_late", known_end), known_end)
        early_end = np.minimum(step_of("known_departure_early", known_end), known_end)
        high = np.maximum(energy_of("known_energy_high_kwh", known_energy), known_energy)
        low = np.minimum(energy_of("known_energy_low_kwh", known_energy), known_energy)
        a = (1 - INTERVAL_LEVEL) / 2
        dq = sorted(c for c in v.columns if c.startswith("known_departure_q"))
        if dq:
            d_knots = (np.array([int(c[len("known_departure_q"):]) / 100 for c in dq]),
                       np.maximum.accumulate(np.column_stack([step_of(c, known_end) for c in dq]), axis=1))
        else:
            d_knots = (np.array([a, 0.5, 1 - a]), np.column_stack([early_end, known_end, late_end]))
        eq = sorted(c for c in v.columns if c.startswith("known_energy_q") and c.endswith("_kwh"))
        if eq:
            e_knots = (np.array([int(c[len("known_energy_q"):-len("_kwh")]) / 100 for c in eq]),
                       np.maximum.accumulate(np.column_stack([energy_of(c, known_energy) for c in eq]), axis=1))
        else:
            e_knots = (np.array([a, 0.5, 1 - a]), np.column_stack([low, known_energy, high]))
        return cls(day=day, overstay_steps=int(round(steps)), known_end=known_end, late_end=late_end,
                   known_energy=known_energy, high_energy=high, early_end=early_end, low_energy=low,
                   known_last_frac=known_last_frac, departure_knots=d_knots, energy_knots=e_knots)

    def scenarios(self, w0: int, delivered: np.ndarray, departure_levels: np.ndarray,
                  energy_levels: np.ndarray, uniform_share: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each vehicle's (departure, energy) scenarios as known at step ``w0``: end steps, energies
        [kWh] and probabilities, each (vehicles, scenarios), the departure and energy quantiles at
        their levels paired independently.

        A quantile is interpolated between the known ones: the ``known_departure_qNN`` and
        ``known_energy_qNN_kwh`` columns where the table has them (a predictor's calibrated quantiles,
        ``predict(..., quantiles=True)``), else the known interval's ends (read as the
        ``(1 -+ INTERVAL_LEVEL) / 2`` quantiles) and the point (the median). What the operator has seen conditions them: a car still there
        at ``w0`` leaves after it (earlier scenarios drop out, the rest share their probability;
        if none is left, it stays another ``overstay``), a car still drawing needs more than it has
        (likewise, else another ``overstay`` at full power).

        With ``uniform_share`` the departure is a mixture: that share of its probability is spread
        evenly from the next step to the latest scenario's end (at ends 1, 2, 4, ... steps ahead), a defence
        against a predictor whose calibration does not hold for this car (a kind of port it has
        few sessions of, a driver who says 12 h and stays 1 h)."""
        v = self.day.vehicles

        def quantiles(knots, values, levels):
            # linear in the level between the known quantiles, the outer ones held beyond them
            pos = np.interp(np.asarray(levels, float), knots, np.arange(len(knots)))
            j = np.minimum(np.floor(pos).astype(int), len(knots) - 2) if len(knots) > 1 else np.zeros(len(pos), int)
            w = pos - j
            if len(knots) == 1:
                return np.repeat(values, len(pos), axis=1)
            return values[:, j] * (1 - w) + values[:, j + 1] * w

        end_q = np.ceil(quantiles(*self.departure_knots, departure_levels) - 1e-9)
        ok_end = end_q > w0
        end_q = np.where(ok_end, end_q, w0 + self.overstay_steps)
        none = ~ok_end.any(axis=1)
        ok_end[none, -1] = True
        p_end = ok_end / ok_end.sum(axis=1, keepdims=True)
        kwh_q = quantiles(*self.energy_knots, energy_levels)
        ok_kwh = kwh_q > delivered[:, None] + FULL_TOL_KWH
        more = delivered + v["max_kw"].to_numpy(float) * self.day.dt_h * self.overstay_steps
        kwh_q = np.where(ok_kwh, kwh_q, more[:, None])
        none = ~ok_kwh.any(axis=1)
        ok_kwh[none, -1] = True
        p_kwh = ok_kwh / ok_kwh.sum(axis=1, keepdims=True)
        if uniform_share > 0:
            # ends 1, 2, 4, 8, ... steps ahead and the latest scenario's, each with the uniform mass of the
            # span since the one before: dense where a wrong plan costs most, a few LP rows per vehicle
            latest = np.maximum(np.where(p_end > 0, end_q, 0).max(axis=1) - w0, 1)
            span = int(latest.max())
            offsets = 2.0 ** np.arange(int(np.ceil(np.log2(span))) + 1) if span > 1 else np.ones(1)
            off = np.minimum(offsets[None, :], latest[:, None])
            mass = np.diff(np.c_[np.zeros(len(v)), off], axis=1) / latest[:, None]
            end_q = np.c_[end_q, w0 + off]
            p_end = np.c_[(1 - uniform_share) * p_end, uniform_share * mass]
        n, kd, ke = len(v), end_q.shape[1], kwh_q.shape[1]
        ends = np.minimum(np.repeat(end_q, ke, axis=1), self.day.steps).astype(int)
        kwh = np.tile(kwh_q, (1, kd))
        p = (np.repeat(p_end, ke, axis=1) * np.tile(p_kwh, (1, kd))).reshape(n, kd * ke)
        return ends, kwh, p

    def at(self, w0: int, delivered: np.ndarray, interval: bool | str = False,
           levels: tuple | None = None) -> Day:
        """The day as known at step ``w0``, with ``delivered`` [kWh] so far per vehicle.

        With ``interval`` the plan's energy is the interval's high end and its departure the early
        end (a car still there after it is expected to stay until its known departure, then until
        the late end), and ``secure_kwh`` by ``secure_step`` is the low end by the early end. With
        ``interval="scenarios"`` and ``levels`` (departure levels, energy levels, uniform share) the view carries
        [`scenarios`][evopt.station.unfolding.Beliefs.scenarios] per vehicle (``scenario_end``, ``scenario_kwh``,
        ``scenario_p``, arrays) and
        plans to the latest end and the highest energy among them."""
        if interval == "scenarios":
            return self._at_scenarios(w0, delivered, *levels)
        v = self.day.vehicles
        true_end = v["end_step"].to_numpy(int)
        energy = v["energy_kwh"].to_numpy(float)
        gone = true_end <= w0
        full = delivered >= energy - FULL_TOL_KWH
        later = np.where(self.late_end > w0, self.late_end, w0 + self.overstay_steps)
        end = np.where(self.known_end > w0, self.known_end, later)
        if interval and interval != "point":
            # plan as if the car leaves at the early end of its interval, then at its known departure
            end = np.where(self.early_end > w0, self.early_end, end)
        end = np.where(gone, true_end, np.minimum(end, self.day.steps))
        more = delivered + v["max_kw"].to_numpy(float) * self.day.dt_h * self.overstay_steps
        higher = np.where(self.high_energy > delivered + FULL_TOL_KWH, self.high_energy, more)
        want = np.where(self.known_energy > delivered + FULL_TOL_KWH, self.known_energy, higher) \
            if not interval else higher
        b = v.copy()
        b["energy_kwh"] = np.where(full, delivered, want)
        if interval:
            early = np.where(self.early_end > w0, self.early_end, np.where(self.known_end > w0, self.known_end, end))
            b["secure_step"] = np.minimum(early, end)
            b["secure_kwh"] = np.where(full, delivered, np.minimum(self.low_energy, b["energy_kwh"].to_numpy()))
        return self._view(b, end, gone)

    def _view(self, b: pd.DataFrame, end: np.ndarray, gone: np.ndarray) -> Day:
        """The day with the belief table ``b`` planned to ``end`` (no labels, nothing cut at the end)."""
        v = self.day.vehicles
        b["end_step"] = end
        b["unplug_step"] = end
        # the true partial last step is known once the car has left; before, the known departure's
        b["last_frac"] = np.where(gone, v["last_frac"].to_numpy(float),
                                  np.where(end == self.known_end, self.known_last_frac, 1.0))
        b["label"] = False
        if "deadline_step" in b:
            b["deadline_step"] = end
        b["cut_at_end"] = False
        b["carried_out"] = v["carried_out"].to_numpy(bool) & (end >= self.day.steps)
        return replace(self.day, vehicles=b)

    def _at_scenarios(self, w0: int, delivered: np.ndarray, departure_levels, energy_levels,
                      uniform_share: float = 0.0) -> Day:
        v = self.day.vehicles
        true_end = v["end_step"].to_numpy(int)
        gone = true_end <= w0
        full = delivered >= v["energy_kwh"].to_numpy(float) - FULL_TOL_KWH
        ends, kwh, p = self.scenarios(w0, delivered, departure_levels, energy_levels, uniform_share)
        ends = np.where(gone[:, None], true_end[:, None], ends)
        kwh = np.where(full[:, None], delivered[:, None], kwh)
        # the plan runs to the latest possible end, for the most the car may need
        end = np.where(p > 0, ends, 0).max(axis=1)
        b = v.copy()
        b["energy_kwh"] = np.where(p > 0, kwh, 0.0).max(axis=1)
        b["scenario_end"] = list(ends)
        b["scenario_kwh"] = list(kwh)
        b["scenario_p"] = list(p)
        return self._view(b, end, gone)


def clamp_to_truth(day: Day, ev: np.ndarray, a: int, b: int) -> None:
    """What the cars really take of the committed power in steps [a, b), in place: nothing outside a
    car's true stay (its true partial last step by its share), nothing once its battery is full."""
    if b <= a:
        return
    v = day.vehicles
    first, end = v["first_step"].to_numpy(int), v["end_step"].to_numpy(int)
    steps = np.arange(a, b)
    inside = (steps[None, :] >= first[:, None]) & (steps[None, :] < end[:, None])
    seg = np.where(inside, ev[:, a:b], 0.0)
    last = end - 1
    on_last = (steps[None, :] == last[:, None]) & (last > first)[:, None]
    cap = (v["max_kw"].to_numpy(float) * v["last_frac"].to_numpy(float))[:, None]
    seg = np.where(on_last, np.minimum(seg, cap), seg)
    dt = day.dt_h
    before = ev[:, :a].sum(axis=1) * dt
    energy = v["energy_kwh"].to_numpy(float)
    cum = before[:, None] + np.cumsum(seg, axis=1) * dt
    capped = np.minimum(cum, np.maximum(energy, before)[:, None])
    seg = np.diff(np.c_[before, capped], axis=1) / dt
    ev[:, a:b] = seg


def first_surprise(day: Day, beliefs: Day, ev_plan: np.ndarray, rows: np.ndarray, delivered: np.ndarray,
                   w0: int, stop: int) -> int:
    """The first step in (w0, stop) where the plan for ``rows`` meets the truth: a car fills up or
    leaves while the plan still gives it power, a car outstays the end the plan assumed while it
    still draws, or the plan has given a car the energy it assumed while the car still draws. ``stop`` if none (the operator sees each of these when it happens)."""
    if stop - w0 <= 1 or not len(rows):
        return stop
    v, b = day.vehicles, beliefs.vehicles
    span = stop - w0
    plan = ev_plan[:, :span]
    dt = day.dt_h
    energy = v["energy_kwh"].to_numpy(float)[rows]
    cum = delivered[rows][:, None] + np.cumsum(plan, axis=1) * dt
    # full at the start of step s (s = 1..span-1) while the plan still gives power at s
    full_before = cum[:, :-1] >= energy[:, None] - FULL_TOL_KWH
    events = full_before & (plan[:, 1:] > 1e-9)
    true_end = v["end_step"].to_numpy(int)[rows]
    known_end = b["end_step"].to_numpy(int)[rows]
    s = np.arange(w0 + 1, stop)
    leaves_early = (s[None, :] == true_end[:, None]) & (true_end < known_end)[:, None]
    outstays = (s[None, :] == known_end[:, None]) & (known_end < true_end)[:, None] & ~full_before
    # the plan's energy for a car reached while it still draws: it needs more than was known
    planned = b["energy_kwh"].to_numpy(float)[rows]
    there = (s[None, :] < true_end[:, None])
    overdraws = (cum[:, :-1] >= planned[:, None] - FULL_TOL_KWH) & ~full_before & there \
        & (delivered[rows] < planned - FULL_TOL_KWH)[:, None]
    hit = (events | leaves_early | outstays | overdraws).any(axis=0)
    return int(s[np.argmax(hit)]) if hit.any() else stop


def with_known(vehicles: pd.DataFrame, prediction: pd.DataFrame) -> pd.DataFrame:
    """``vehicles`` with a predictor's output
    ([`evopt.demand.SessionPredictor.predict`][evopt.demand.sessions.SessionPredictor.predict], same
    index) as what is known: ``known_energy_kwh``, ``known_departure`` and their intervals."""
    missing = [c for c in ("energy_kwh", "departure") if c not in prediction.columns]
    if missing:
        raise InputError(f"with_known: the prediction has no column(s) {missing}")
    if not prediction.index.equals(vehicles.index):
        raise InputError("with_known: the prediction is not indexed like the vehicles (predict on the same table)")
    out = vehicles.copy()
    names = {"energy_kwh": "known_energy_kwh", "departure": "known_departure",
             "energy_low_kwh": "known_energy_low_kwh", "energy_high_kwh": "known_energy_high_kwh",
             "departure_early": "known_departure_early", "departure_late": "known_departure_late"}
    for src, dst in names.items():
        if src in prediction.columns:
            out[dst] = prediction[src]
    for c in prediction.columns:
        if c.startswith(("energy_q", "departure_q")):
            out["known_" + c] = prediction[c]
    if "basis" in prediction.columns:
        out["known_basis"] = prediction["basis"]
    return out
