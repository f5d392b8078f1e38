"""What an arriving vehicle will need and when it will leave: session predictors.

A charging operator knows, when a car plugs in, at most what the driver said (ACN-Data's
``userInputs``: kWhRequested, requestedDeparture, milesRequested) and the site's past sessions. The
predictors here turn that into a point value and an interval for each session's energy [kWh] and
departure, with a common interface (like the policies):

- [`StatedInputs`][evopt.demand.sessions.StatedInputs]: what the driver said (a session without inputs falls back to
the site);
- [`SiteHistory`][evopt.demand.sessions.SiteHistory]: the site's past sessions arriving at a similar hour on the same
kind of port
  (the only one for a log without driver accounts, such as Dundee's);
- [`UserHistory`][evopt.demand.sessions.UserHistory]: each user's own past sessions (median energy; the departure as
the median
  stay or the median clock time, whichever the user keeps more regularly), the site for new users;
- [`RangeBased`][evopt.demand.sessions.RangeBased]: the driver's milesRequested at a consumption evopt estimates (the
EPA
  population's measured wall consumption by default, a known car's own if given) instead of the
  driver's WhPerMile; the stated departure;
- [`Blend`][evopt.demand.sessions.Blend]: a convex combination of predictors, its weights chosen on the history.

``fit(history)`` learns from sessions that have ended (their truth known); ``predict(sessions)``
returns, per session, ``energy_kwh``, ``energy_low_kwh``, ``energy_high_kwh``, ``departure``,
``departure_early``, ``departure_late`` and ``basis`` (what the prediction rests on). Every interval is
calibrated the same way, by time (split-conformal): the predictor is refitted on the history before
each of the history's last ``calibration_days`` days and its out-of-sample errors on that day are
collected; the interval is the point moved by their quantiles (energy as a ratio, departure as a
shift in hours), per kind of port where it has `GROUP_MIN` of them, so it says how far this
predictor has really been off at this site.
[`rolling_predictions`][evopt.demand.sessions.rolling_predictions] runs a predictor day by day, each day fitted only
on the sessions that
ended before it; [`prediction_errors`][evopt.demand.sessions.prediction_errors] gives the errors and coverages by
month.
"""

from __future__ import annotations

import itertools
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..errors import InputError

#: metres in a mile (the ACN's milesRequested)
M_PER_MILE = 1609.344
#: the shortest stay a prediction gives [h] (one 5-minute step)
MIN_STAY_H = 5 / 60
#: the calibration sessions a kind of port needs for its own interval (else the pooled one)
GROUP_MIN = 30
#: energy is compared as log((x + E0) / (y + E0)) so that a 0 kWh session stays finite [kWh]
ENERGY_OFFSET_KWH = 1.0
#: the levels of the quantile columns ``predict(..., quantiles=True)`` adds (energy_q10_kwh, departure_q10, ...)
QUANTILE_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
OUT_COLUMNS = ("energy_kwh", "energy_low_kwh", "energy_high_kwh", "departure", "departure_early", "departure_late",
               "basis")


def _hours(x: pd.Series | pd.Timedelta) -> pd.Series:
    return x / pd.Timedelta(hours=1)


def _need(t: pd.DataFrame, cols: Sequence[str], who: str) -> None:
    missing = [c for c in cols if c not in t.columns]
    if missing:
        raise InputError(f"{who}: sessions have no column(s) {missing}")


def _epoch_h(t: pd.Series) -> np.ndarray:
    """Times as hours since the Unix epoch (NaT as NaN): the predictors' arithmetic is on floats."""
    ns = pd.DatetimeIndex(t).as_unit("ns").asi8.astype(float)
    out = ns / 3.6e12
    out[pd.isna(t).to_numpy()] = np.nan
    return out


@dataclass
class _Sessions:
    """A sessions table as arrays (times in hours since the epoch), built once and sliced cheaply."""

    arrival: np.ndarray
    day: np.ndarray          # the local day's midnight [h since the epoch]
    clock: np.ndarray        # local clock time of arrival [h]
    departure: np.ndarray    # NaN where not known (sessions to predict)
    energy: np.ndarray
    user: np.ndarray         # object: user id or None
    user_key: np.ndarray     # str: the user id ("" for none), sortable
    ucode: np.ndarray        # int: index into users (-1 for none)
    users: np.ndarray        # str: the sorted distinct user ids of the table it was built from
    group: np.ndarray        # object: site|port
    stated_energy: np.ndarray
    stated_departure: np.ndarray
    miles: np.ndarray

    @classmethod
    def of(cls, t: pd.DataFrame) -> "_Sessions":
        n = len(t)
        nan = np.full(n, np.nan)
        arrival = t["arrival"]
        day = arrival.dt.normalize()

        def col(name):
            return t[name].to_numpy(float) if name in t else nan

        user = (t["user_id"].astype(object).where(t["user_id"].notna(), None).to_numpy(dtype=object)
                if "user_id" in t else np.full(n, None, dtype=object))
        key = np.array(["" if u is None else str(u) for u in user], dtype=str) if n else np.array([], dtype=str)
        users, inv = np.unique(key, return_inverse=True)
        has = key != ""
        ucode = np.where(has, inv, -1)
        if len(users) and users[0] == "":
            users, ucode = users[1:], np.where(has, inv - 1, -1)
        return cls(user=user, user_key=key, ucode=ucode.astype(int), users=users,
                   arrival=_epoch_h(arrival), day=_epoch_h(day),
                   clock=_hours(arrival - day).to_numpy(float),
                   departure=_epoch_h(t["departure"]) if "departure" in t else nan,
                   energy=col("energy_kwh"),
                   group=_group(t), stated_energy=col("requested_kwh"),
                   stated_departure=_epoch_h(t["requested_departure"]) if "requested_departure" in t else nan,
                   miles=col("miles_requested"))

    def __len__(self) -> int:
        return len(self.arrival)

    def take(self, mask: np.ndarray) -> "_Sessions":
        # the users table stays whole: codes keep indexing it
        return _Sessions(**{k: (v if k == "users" else v[mask]) for k, v in self.__dict__.items()})


def _group(t: pd.DataFrame) -> np.ndarray:
    parts = [t[c].astype(str).to_numpy() for c in ("site", "port") if c in t.columns]
    if not parts:
        return np.full(len(t), "", dtype=object)
    return np.array(["|".join(x) for x in zip(*parts)], dtype=object)


@dataclass
class _Point:
    energy: np.ndarray      # [kWh]
    departure: np.ndarray   # [h since the epoch]
    basis: np.ndarray       # object


@dataclass
class SessionPredictor(ABC):
    """Base of the session predictors (module docstring).

    Attributes
    ----------
    level
        The intervals' nominal coverage (default 0.8: the 10 % and 90 % quantiles of the errors).
    calibration_days
        How many of the history's last days calibrate the interval (default 20).
    """

    level: float = 0.8
    calibration_days: int = 20
    name: str = "predictor"
    _energy_q: tuple[float, float] = field(default=(0.0, 0.0), init=False, repr=False)
    _departure_q: tuple[float, float] = field(default=(0.0, 0.0), init=False, repr=False)
    #: per kind of port (site|port) with enough calibration sessions: (energy q, departure q)
    _group_q: dict = field(default_factory=dict, init=False, repr=False)
    #: the errors' quantiles at QUANTILE_LEVELS: pooled (energy, departure) and per kind of port
    _qs: tuple = field(default=(np.zeros(len(QUANTILE_LEVELS)), np.zeros(len(QUANTILE_LEVELS))), init=False,
                       repr=False)
    _group_qs: dict = field(default_factory=dict, init=False, repr=False)
    fitted_on: dict = field(default_factory=dict, init=False, repr=False)

    # what each predictor implements, on arrays ------------------------------------------------
    @abstractmethod
    def _fit_point(self, history: _Sessions) -> None:
        """Learn the point model from ended sessions."""

    @abstractmethod
    def _predict_point(self, sessions: _Sessions) -> _Point:
        """Point energy [kWh], departure [h since the epoch] and basis per session."""

    # shared ---------------------------------------------------------------------------------
    def fit(self, history: pd.DataFrame) -> "SessionPredictor":
        """Learn from ``history`` (ended sessions: arrival, departure, energy_kwh and the predictor's
        own columns); calibrate the interval on its last days (module docstring)."""
        _need(history, ("arrival", "departure", "energy_kwh"), self.name)
        return self._fit(_Sessions.of(history))

    def _fit(self, h: _Sessions) -> "SessionPredictor":
        if not 0 < self.level < 1:
            raise InputError(f"{self.name}: level = {self.level!r} must be in (0, 1)")
        e_err, d_err, groups = self._calibration_errors(h)
        self._set_quantiles(e_err, d_err, groups)
        self._fit_point(h)
        self.fitted_on = {"sessions": len(h), "calibration_sessions": len(e_err)}
        return self

    def _set_quantiles(self, e_err: np.ndarray, d_err: np.ndarray, groups: np.ndarray | None = None) -> None:
        """The errors' quantiles, pooled, and per kind of port where it has `GROUP_MIN` calibration
        sessions: a DC session's stay is mispredicted differently from a workplace Level 2 one's."""
        a = (1 - self.level) / 2
        self._energy_q = tuple(np.quantile(e_err, [a, 1 - a])) if len(e_err) else (0.0, 0.0)
        self._departure_q = tuple(np.quantile(d_err, [a, 1 - a])) if len(d_err) else (0.0, 0.0)
        levels = list(QUANTILE_LEVELS)
        zero = np.zeros(len(levels))
        self._qs = (np.quantile(e_err, levels) if len(e_err) else zero, np.quantile(d_err, levels) if len(d_err) else zero)
        self._group_q, self._group_qs = {}, {}
        if groups is not None and len(np.unique(groups)) > 1:
            for g in np.unique(groups):
                k = groups == g
                if k.sum() >= GROUP_MIN:
                    self._group_q[g] = (tuple(np.quantile(e_err[k], [a, 1 - a])),
                                        tuple(np.quantile(d_err[k], [a, 1 - a])))
                    self._group_qs[g] = (np.quantile(e_err[k], levels), np.quantile(d_err[k], levels))

    def _quantiles(self, groups: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per session: energy (lo, hi) and departure (lo, hi) error quantiles, by its kind of port."""
        n = len(groups)
        out = [np.full(n, self._energy_q[0]), np.full(n, self._energy_q[1]),
               np.full(n, self._departure_q[0]), np.full(n, self._departure_q[1])]
        for g, (eq, dq) in self._group_q.items():
            k = groups == g
            for arr, val in zip(out, (*eq, *dq)):
                arr[k] = val
        return tuple(out)

    def _calibration_days(self, h: _Sessions):
        """(history before the day, the day's sessions) for the history's last calibration days."""
        for d in np.unique(h.day)[-self.calibration_days:]:
            past = h.departure <= d
            if past.sum() >= 10:
                yield h.take(past), h.take(h.day == d)

    def _calibration_errors(self, h: _Sessions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e_err, d_err, groups = [], [], []
        for past, today in self._calibration_days(h):
            self._fit_point(past)
            p = self._predict_point(today)
            e_err.append(_log_ratio(today.energy, p.energy))
            d_err.append(today.departure - _floor_departure(today, p.departure))
            groups.append(today.group)
        if not e_err:
            return np.array([]), np.array([]), np.array([], dtype=object)
        return np.concatenate(e_err), np.concatenate(d_err), np.concatenate(groups)

    def predict(self, sessions: pd.DataFrame, quantiles: bool = False) -> pd.DataFrame:
        """Point and interval per session (module docstring), indexed like ``sessions``; with
        ``quantiles`` also the calibrated quantiles at `QUANTILE_LEVELS` (``energy_q10_kwh``, ...,
        ``departure_q10``, ...: the point moved by the errors' quantiles, as the interval's ends are),
        which scenario planning reads ([`evopt.station.ScenarioMPC`][evopt.station.policies.ScenarioMPC])."""
        if not self.fitted_on:
            raise InputError(f"{self.name}: call fit(history) before predict")
        _need(sessions, ("arrival",), self.name)
        s = _Sessions.of(sessions)
        p = self._predict_point(s)
        e = np.clip(p.energy, 0.0, None)
        e_lo, e_hi, d_lo, d_hi = self._quantiles(s.group)
        lo, hi = np.exp(e_lo), np.exp(e_hi)
        dep = _floor_departure(s, p.departure)
        floor = s.arrival + MIN_STAY_H
        zone = sessions["arrival"].dt.tz

        def stamp(h):
            # to the second: a prediction is not finer than that
            return pd.Series(pd.to_datetime(np.round(h * 3600).astype("int64"), unit="s", utc=True).tz_convert(zone),
                             index=sessions.index)

        out = pd.DataFrame(index=sessions.index)
        out["energy_kwh"] = e
        out["energy_low_kwh"] = np.clip((e + ENERGY_OFFSET_KWH) * lo - ENERGY_OFFSET_KWH, 0.0, e)
        out["energy_high_kwh"] = np.maximum((e + ENERGY_OFFSET_KWH) * hi - ENERGY_OFFSET_KWH, e)
        out["departure"] = stamp(dep)
        out["departure_early"] = stamp(np.maximum(dep + np.minimum(d_lo, 0.0), floor))
        out["departure_late"] = stamp(dep + np.maximum(d_hi, 0.0))
        out["basis"] = p.basis
        if quantiles:
            eq = np.tile(self._qs[0], (len(s), 1))
            dq = np.tile(self._qs[1], (len(s), 1))
            for g, (ge, gd) in self._group_qs.items():
                k = s.group == g
                eq[k], dq[k] = ge, gd
            for j, lv in enumerate(QUANTILE_LEVELS):
                tag = f"q{round(100 * lv):02d}"
                out[f"energy_{tag}_kwh"] = np.clip((e + ENERGY_OFFSET_KWH) * np.exp(eq[:, j]) - ENERGY_OFFSET_KWH, 0.0, None)
                out[f"departure_{tag}"] = stamp(np.maximum(dep + dq[:, j], floor))
        return out


def _log_ratio(truth: np.ndarray, point: np.ndarray) -> np.ndarray:
    return np.log((truth + ENERGY_OFFSET_KWH) / (np.clip(point, 0.0, None) + ENERGY_OFFSET_KWH))


def _floor_departure(s: _Sessions, dep: np.ndarray) -> np.ndarray:
    return np.maximum(dep, s.arrival + MIN_STAY_H)


@dataclass
class SiteHistory(SessionPredictor):
    """The site's past sessions that arrived within ``hours`` of the same clock time on the same
    kind of port (and the same ``site`` where the log has one): their median energy and stay.

    At least ``min_sessions`` neighbours are used (the window widens to reach them); a kind of port
    with fewer sessions than that uses the whole site.
    """

    hours: float = 1.5
    min_sessions: int = 30
    name: str = "site history"
    _h: _Sessions | None = field(default=None, init=False, repr=False)

    def _fit_point(self, history: _Sessions) -> None:
        self._h = history

    def _predict_point(self, s: _Sessions) -> _Point:
        h = self._h
        energy = np.zeros(len(s))
        stay = np.full(len(s), MIN_STAY_H)
        basis = np.full(len(s), "no history", dtype=object)
        h_stay = h.departure - h.arrival
        for g in np.unique(s.group):
            rows = np.flatnonzero(s.group == g)
            pool = h.group == g
            scope = "this kind of port"
            if pool.sum() < self.min_sessions:
                pool, scope = np.ones(len(h), bool), "the whole site"
            if not pool.any():
                continue
            # circular distance in hours between arrival clock times, sessions x pool
            dist = np.abs(s.clock[rows, None] - h.clock[pool][None, :])
            dist = np.minimum(dist, 24 - dist)
            k = min(self.min_sessions, int(pool.sum()))
            radius = np.maximum(np.partition(dist, k - 1, axis=1)[:, k - 1], self.hours)
            near = dist <= radius[:, None] + 1e-9
            energy[rows] = np.nanmedian(np.where(near, h.energy[pool][None, :], np.nan), axis=1)
            stay[rows] = np.nanmedian(np.where(near, h_stay[pool][None, :], np.nan), axis=1)
            basis[rows] = [f"site: {int(n)} sessions of {scope} arriving within {r:.1f} h"
                           for n, r in zip(near.sum(axis=1), radius)]
        return _Point(energy, s.arrival + stay, basis)


@dataclass
class UserHistory(SessionPredictor):
    """Each user's own past sessions (``user_id``): the median energy, and the departure as the
    user's median stay after arrival or the user's median clock time of departure, whichever has the
    smaller median absolute deviation in the user's past (commuters leave at a time, others after a
    stay). A user with fewer than ``min_sessions`` ended sessions, or a session without a user,
    gets ``fallback`` (default [`SiteHistory`][evopt.demand.sessions.SiteHistory])."""

    min_sessions: int = 3
    fallback: SessionPredictor | None = None
    name: str = "user history"
    _users: pd.DataFrame | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.fallback is None:
            self.fallback = SiteHistory()

    def _fit_point(self, h: _Sessions) -> None:
        self.fallback._fit_point(h)
        has = h.ucode >= 0
        code = h.ucode[has]
        # a departure clock time after the arrival day's midnight counts on: 25 h, not 1 h
        stay, leave = (h.departure - h.arrival)[has], (h.departure - h.day)[has]
        n = np.bincount(code, minlength=len(h.users))
        med = {k: _group_median(code, x, len(h.users)) for k, x in
               (("energy", h.energy[has]), ("stay", stay), ("leave", leave))}
        dev_stay = _group_median(code, np.abs(stay - med["stay"][code]), len(h.users))
        dev_leave = _group_median(code, np.abs(leave - med["leave"][code]), len(h.users))
        self._users = {"codes": h.users, "n": n, **med, "by_clock": dev_leave < dev_stay}

    def _predict_point(self, s: _Sessions) -> _Point:
        p = self.fallback._predict_point(s)
        u = self._users
        if u is None or not len(u["codes"]):
            return p
        # the users of these sessions as codes of the fitted table (-1: not in it)
        pos = np.searchsorted(u["codes"], s.user_key)
        pos = np.clip(pos, 0, len(u["codes"]) - 1)
        k = np.where((u["codes"][pos] == s.user_key) & (s.ucode >= 0), pos, -1)
        n = np.where(k >= 0, u["n"][k], 0)
        known = n >= self.min_sessions
        if not known.any():
            return p
        by_stay = s.arrival + u["stay"][k]
        by_clock = s.day + u["leave"][k]
        clock = known & u["by_clock"][k] & (by_clock > s.arrival)
        energy = np.where(known, u["energy"][k], p.energy)
        dep = np.where(known, np.where(clock, by_clock, by_stay), p.departure)
        basis = p.basis.copy()
        basis[known] = [f"user: {int(m)} past sessions, departure by {'clock time' if c else 'stay'}"
                        for m, c in zip(n[known], clock[known])]
        return _Point(energy, dep, basis)


def _group_median(code: np.ndarray, x: np.ndarray, groups: int) -> np.ndarray:
    """The median of ``x`` within each group code 0..groups-1 (NaN for an empty group), vectorised."""
    out = np.full(groups, np.nan)
    if not len(code):
        return out
    order = np.lexsort((x, code))
    xs, cs = x[order], code[order]
    n = np.bincount(cs, minlength=groups)
    start = np.concatenate([[0], np.cumsum(n)[:-1]])
    ok = n > 0
    lo = start[ok] + (n[ok] - 1) // 2
    hi = start[ok] + n[ok] // 2
    out[ok] = 0.5 * (xs[lo] + xs[hi])
    return out


@dataclass
class StatedInputs(SessionPredictor):
    """What the driver said at arrival: ``requested_kwh`` and ``requested_departure``; a session
    without them gets ``fallback`` (default [`SiteHistory`][evopt.demand.sessions.SiteHistory], which learns from the
    site)."""

    fallback: SessionPredictor | None = None
    name: str = "stated"

    def __post_init__(self) -> None:
        if self.fallback is None:
            self.fallback = SiteHistory()

    def _fit_point(self, h: _Sessions) -> None:
        self.fallback._fit_point(h)

    def _predict_point(self, s: _Sessions) -> _Point:
        p = self.fallback._predict_point(s)
        has_e, has_d = np.isfinite(s.stated_energy), np.isfinite(s.stated_departure)
        basis = p.basis.copy()
        either = has_e | has_d
        basis[either] = np.where(has_e & has_d, "stated", "stated in part")[either]
        return _Point(np.where(has_e, s.stated_energy, p.energy), np.where(has_d, s.stated_departure, p.departure),
                      basis)


#: the EPA's derived 5-cycle adjustment for a BEV's label: on-road consumption = dyno / 0.7
#: (40 CFR 600.210-12(a)(2)(iii)), which a range in real miles needs
EPA_LABEL_FACTOR = 0.7


def population_wall_kwh_per_km() -> tuple[float, str]:
    """The EPA population's median on-road wall consumption [kWh/km]: each configuration's measured
    55/45 UDDS/HWFET mix at the wall divided by `EPA_LABEL_FACTOR`; and what it was taken from."""
    from ..vehicles.population import epa_population

    pop = epa_population()
    pop = pop[pop.quality_flag.isna()]
    by = pop.pivot_table(index="config_id", columns="cycle", values="wall_kwh_per_100km")
    mix = (0.55 * by["udds"] + 0.45 * by["hwfet"]).dropna() / 100 / EPA_LABEL_FACTOR
    return float(mix.median()), (f"median of {len(mix)} EPA configurations (55/45 UDDS/HWFET at the wall, "
                                 f"/ {EPA_LABEL_FACTOR} for the road)")


@dataclass
class RangeBased(SessionPredictor):
    """The driver's ``miles_requested`` at evopt's consumption instead of the driver's WhPerMile.

    ``kwh_per_km`` is the consumption at the wall [kWh/km] for every car (default: the EPA
    population's, [`population_wall_kwh_per_km`][evopt.demand.sessions.population_wall_kwh_per_km]); ``per_user`` maps
    a user_id to its own car's
    (e.g. from [`evopt.demand.consumption_kwh_per_km`][evopt.demand.prediction.consumption_kwh_per_km] on its
    estimated parameters). The departure
    is the stated one; a session without miles or departure gets ``fallback``."""

    kwh_per_km: float | None = None
    per_user: Mapping[str, float] | None = None
    fallback: SessionPredictor | None = None
    name: str = "range-based"

    def __post_init__(self) -> None:
        if self.fallback is None:
            self.fallback = SiteHistory()
        if self.kwh_per_km is None:
            self.kwh_per_km, self.kwh_per_km_source = population_wall_kwh_per_km()
        else:
            self.kwh_per_km_source = "given"
        if not (np.isfinite(self.kwh_per_km) and self.kwh_per_km > 0):
            raise InputError(f"{self.name}: kwh_per_km = {self.kwh_per_km!r} must be a positive number")

    def _fit_point(self, h: _Sessions) -> None:
        self.fallback._fit_point(h)

    def _predict_point(self, s: _Sessions) -> _Point:
        p = self.fallback._predict_point(s)
        rate = np.full(len(s), float(self.kwh_per_km))
        if self.per_user:
            own = np.array([self.per_user.get(u, np.nan) if pd.notna(u) else np.nan for u in s.user], float)
            rate = np.where(np.isfinite(own), own, rate)
        has = np.isfinite(s.miles)
        basis = p.basis.copy()
        basis[has] = "range at evopt's consumption"
        return _Point(np.where(has, s.miles * M_PER_MILE / 1000 * rate, p.energy),
                      np.where(np.isfinite(s.stated_departure), s.stated_departure, p.departure), basis)


@dataclass
class Blend(SessionPredictor):
    """A convex combination of ``predictors`` (default stated and user history), with separate
    weights for energy and departure chosen on the history: each component is refitted before
    each of the last ``calibration_days`` days and the weights (a 0.05 grid on the simplex) minimise
    the mean absolute error of their out-of-sample predictions there. The interval is calibrated on
    the same out-of-sample errors of the blend."""

    predictors: Sequence[SessionPredictor] = ()
    name: str = "blend"
    energy_weights: np.ndarray | None = field(default=None, init=False)
    departure_weights: np.ndarray | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if not self.predictors:
            self.predictors = (StatedInputs(), UserHistory())
        if len(self.predictors) > 4:
            raise InputError(f"{self.name}: at most 4 predictors (the weight grid grows as 21^(n-1))")

    def _fit(self, h: _Sessions) -> "Blend":
        n = len(self.predictors)
        truth_e, truth_s, pts_e, pts_s, groups = [], [], [], [], []
        for past, today in self._calibration_days(h):
            ps = []
            for p in self.predictors:
                p._fit_point(past)
                ps.append(p._predict_point(today))
            truth_e.append(today.energy)
            truth_s.append(today.departure - today.arrival)
            groups.append(today.group)
            pts_e.append(np.column_stack([q.energy for q in ps]))
            pts_s.append(np.column_stack([_floor_departure(today, q.departure) - today.arrival for q in ps]))
        grid = np.array([w for w in itertools.product(np.linspace(0, 1, 21), repeat=n) if abs(sum(w) - 1) < 1e-9])
        if truth_e:
            te, ts = np.concatenate(truth_e), np.concatenate(truth_s)
            pe, pst = np.vstack(pts_e), np.vstack(pts_s)
            self.energy_weights = grid[np.argmin(np.abs(pe @ grid.T - te[:, None]).mean(axis=0))]
            self.departure_weights = grid[np.argmin(np.abs(pst @ grid.T - ts[:, None]).mean(axis=0))]
            self._set_quantiles(_log_ratio(te, pe @ self.energy_weights), ts - pst @ self.departure_weights,
                                np.concatenate(groups))
        else:
            self.energy_weights = self.departure_weights = np.full(n, 1 / n)
        self._fit_point(h)
        self.fitted_on = {"sessions": len(h), "calibration_sessions": int(sum(len(t) for t in truth_e))}
        return self

    def _fit_point(self, h: _Sessions) -> None:
        for p in self.predictors:
            p._fit_point(h)

    def _predict_point(self, s: _Sessions) -> _Point:
        pts = [p._predict_point(s) for p in self.predictors]
        n = len(pts)
        we = self.energy_weights if self.energy_weights is not None else np.full(n, 1 / n)
        wd = self.departure_weights if self.departure_weights is not None else we
        energy = sum(w * p.energy for w, p in zip(we, pts))
        stay = sum(w * (_floor_departure(s, p.departure) - s.arrival) for w, p in zip(wd, pts))
        names = ", ".join(f"{p.name} {a:.2f}/{b:.2f}" for p, a, b in zip(self.predictors, we, wd))
        return _Point(energy, s.arrival + stay,
                      np.full(len(s), f"blend (energy/departure weights: {names})", dtype=object))


PREDICTORS = {"stated": StatedInputs, "site": SiteHistory, "user": UserHistory, "range": RangeBased, "blend": Blend}


#: the power above which a charging point is DC (rapid) rather than AC [kW]: the kinds a prior pools by
DC_ABOVE_KW = 22.0


def charger_kind(max_kw: np.ndarray | float) -> np.ndarray:
    """``"AC"`` or ``"DC"`` per charging point of power ``max_kw`` [kW] (DC above `DC_ABOVE_KW`)."""
    return np.where(np.asarray(max_kw, float) > DC_ABOVE_KW, "DC", "AC").astype(object)


def local_naive(t: pd.Series) -> pd.Series:
    """Times as their local clock reads them, without a zone: how a predictor pools sites in different
    zones (arrivals are compared by local clock time)."""
    t = pd.to_datetime(t)
    return t.dt.tz_localize(None) if t.dt.tz is not None else t


_PRIOR: dict = {}
_PRIOR_LOCK = __import__("threading").Lock()


def bundled_prior() -> tuple[SessionPredictor, str]:
    """A [`SiteHistory`][evopt.demand.sessions.SiteHistory] for a station without a history of its own, and what it
    was fitted on.

    It pools the bundled logs by kind of charging point (AC or DC,
    [`charger_kind`][evopt.demand.sessions.charger_kind]), each site
    weighing the same: every ACN session (JPL, May-July 2021) and as many of Dundee's (public, March-May
    2018) of each kind, taken evenly through its log. Arrivals are compared by local clock time. Predict
    with ``port`` set to the session's kind and ``arrival`` as [`local_naive`][evopt.demand.sessions.local_naive]
    reads it. Fitted once
    per process."""
    with _PRIOR_LOCK:
        return _fit_prior()


def _fit_prior() -> tuple[SessionPredictor, str]:
    if "fitted" not in _PRIOR:
        from ..station.real_days import bundled_sessions

        pred, what = fit_prior({"ACN (JPL, May-July 2021)": bundled_sessions("acn").vehicles,
                                "Dundee (March-May 2018)": bundled_sessions("dundee").vehicles})
        _PRIOR["fitted"] = (pred, "the bundled prior, " + what)
    return _PRIOR["fitted"]


def fit_prior(logs: Mapping[str, pd.DataFrame]) -> tuple[SessionPredictor, str]:
    """A [`SiteHistory`][evopt.demand.sessions.SiteHistory] pooled across session logs (name -> ended sessions with
    ``arrival``,
    ``departure``, ``energy_kwh``, ``max_kw``) by kind of charging point, each log weighing the same
    (as many sessions of each kind from each, taken evenly through it), its interval calibrated across
    the logs (each log's sessions predicted from the others'); and what it was fitted on.
    [`bundled_prior`][evopt.demand.sessions.bundled_prior] is it on the bundled logs."""
    if len(logs) < 2:
        raise InputError("fit_prior: at least two session logs are needed (its interval is calibrated across them)")
    parts, source, counts = [], [], []
    for kind in ("AC", "DC"):
        chosen = {name: t[charger_kind(t.max_kw.to_numpy()) == kind].sort_values("arrival") for name, t in logs.items()}
        n = min(len(t) for t in chosen.values())
        if n == 0:
            continue
        for name, t in chosen.items():
            # evenly through the log: every season and weekday keeps its share
            t = t.iloc[np.unique(np.linspace(0, len(t) - 1, n).round().astype(int))]
            parts.append(pd.DataFrame({"arrival": local_naive(t.arrival).to_numpy(),
                                       "departure": local_naive(t.departure).to_numpy(),
                                       "energy_kwh": t.energy_kwh.to_numpy(float), "port": kind}))
            source.append(np.full(len(t), name, dtype=object))
        counts.append(f"{n} {kind} sessions of each")
    if not parts:
        raise InputError("fit_prior: no kind of charging point (AC, DC) has sessions in every log")
    h = _Sessions.of(pd.concat(parts, ignore_index=True))
    source = np.concatenate(source)
    pred = SiteHistory()
    # the interval is for a site the prior has not seen: calibrated across sites (each log's sessions
    # predicted from the others'), not on the last days of the pooled history
    e_err, d_err, groups = [], [], []
    for name in logs:
        pred._fit_point(h.take(source != name))
        test = h.take(source == name)
        p = pred._predict_point(test)
        e_err.append(_log_ratio(test.energy, p.energy))
        d_err.append(test.departure - _floor_departure(test, p.departure))
        groups.append(test.group)
    pred._set_quantiles(np.concatenate(e_err), np.concatenate(d_err), np.concatenate(groups))
    pred._fit_point(h)
    pred.fitted_on = {"sessions": len(h), "calibration_sessions": len(h), "calibration": "across logs"}
    return pred, "pooled across " + " and ".join(logs) + " (" + " and ".join(counts) + ")"


def prior_on_unseen_sites(seeds: Sequence[int] = range(10), max_sessions: int = 1500) -> pd.DataFrame:
    """How [`fit_prior`][evopt.demand.sessions.fit_prior] does on sites it has not seen, from the bundled logs, per
    seed: Dundee's
    30 sites split at random into halves A and B; a prior fitted on ACN and A predicts B's sessions
    (``"Dundee, unseen sites"``), one fitted on A and B predicts ACN's (``"ACN, an unseen workplace"``).
    Columns: ``test``, ``seed``, ``sessions``, ``energy_coverage``, ``departure_coverage`` (the share in
    the 80 % interval), ``energy_mae_kwh``, ``departure_mae_h``. At most ``max_sessions`` test sessions
    each (taken evenly)."""
    from ..station.real_days import bundled_sessions

    acn, dundee = bundled_sessions("acn").vehicles, bundled_sessions("dundee").vehicles
    sites = np.array(sorted(dundee.site.unique()))

    def score(pred: SessionPredictor, t: pd.DataFrame) -> list:
        t = t.sort_values("arrival").iloc[np.unique(np.linspace(0, len(t) - 1, min(len(t), max_sessions)).astype(int))]
        out = pred.predict(pd.DataFrame({"arrival": local_naive(t.arrival).to_numpy(),
                                         "port": charger_kind(t.max_kw.to_numpy())}))
        e, dep = t.energy_kwh.to_numpy(float), local_naive(t.departure).to_numpy()
        return [len(t), float(np.mean((e >= out.energy_low_kwh.to_numpy() - 1e-9) & (e <= out.energy_high_kwh.to_numpy() + 1e-9))),
                float(np.mean((dep >= out.departure_early.to_numpy()) & (dep <= out.departure_late.to_numpy()))),
                float(np.mean(np.abs(e - out.energy_kwh.to_numpy()))),
                float(np.mean(np.abs((dep - out.departure.to_numpy()) / np.timedelta64(1, "h"))))]

    rows = []
    for seed in seeds:
        perm = np.random.default_rng(seed).permutation(sites)
        a, b = dundee[dundee.site.isin(perm[: len(sites) // 2])], dundee[dundee.site.isin(perm[len(sites) // 2:])]
        rows.append(["Dundee, unseen sites", seed, *score(fit_prior({"ACN": acn, "Dundee A": a})[0], b)])
        rows.append(["ACN, an unseen workplace", seed, *score(fit_prior({"Dundee A": a, "Dundee B": b})[0], acn)])
    return pd.DataFrame(rows, columns=["test", "seed", "sessions", "energy_coverage", "departure_coverage",
                                       "energy_mae_kwh", "departure_mae_h"])


def get_predictor(name: "str | SessionPredictor") -> SessionPredictor:
    """A predictor object from its name (``stated``, ``site``, ``user``, ``range``, ``blend``)."""
    if isinstance(name, SessionPredictor):
        return name
    if name not in PREDICTORS:
        raise InputError(f"predictor must be one of {sorted(PREDICTORS)} or a SessionPredictor, got {name!r}")
    return PREDICTORS[name]()


def rolling_predictions(sessions: pd.DataFrame, predictor: "str | SessionPredictor", *, warmup_days: int = 14,
                        days: Sequence | None = None) -> pd.DataFrame:
    """Each day's sessions predicted by ``predictor`` fitted on the sessions that ended before the day.

    Parameters
    ----------
    sessions
        A session log's vehicles table (arrival, departure, energy_kwh, and the predictor's inputs).
    predictor
        A [`SessionPredictor`][evopt.demand.sessions.SessionPredictor] or its name.
    warmup_days
        Days at the start of the log only learnt from (default 14).
    days
        Predict only these local days (default every day after the warm-up).

    Returns
    -------
    pandas.DataFrame
        The sessions predicted (vehicle_id, arrival, departure, energy_kwh: the truth) with the
        prediction's columns prefixed ``pred_``.
    """
    pred = get_predictor(predictor)
    _need(sessions, ("arrival", "departure", "energy_kwh"), pred.name)
    s = sessions.sort_values("arrival", kind="stable").reset_index(drop=True)
    arr = _Sessions.of(s)
    key = s.arrival.dt.normalize()
    all_days = np.sort(key.unique())
    if days is None:
        chosen = all_days[warmup_days:]
    else:
        zone = s.arrival.dt.tz
        chosen = [pd.Timestamp(d).tz_localize(zone) if pd.Timestamp(d).tz is None and zone else pd.Timestamp(d)
                  for d in days]
    out = []
    for d in chosen:
        rows = (key == d).to_numpy()
        past = arr.departure <= _epoch_h(pd.Series([d]))[0]
        if not rows.any() or past.sum() < 10:
            continue
        pred._fit(arr.take(past))
        today = s[rows]
        p = pred.predict(today).add_prefix("pred_")
        out.append(pd.concat([today[["vehicle_id", "arrival", "departure", "energy_kwh"]], p], axis=1))
    if not out:
        raise InputError(f"{pred.name}: no day has both sessions and a history of 10 ended sessions")
    return pd.concat(out).reset_index(drop=True)


def prediction_errors(rolled: pd.DataFrame, by: str = "month") -> pd.DataFrame:
    """Errors of [`rolling_predictions`][evopt.demand.sessions.rolling_predictions]' output by ``by`` ("month", "day"
    or "all"): sessions,
    energy_mae_kwh, energy_bias_kwh (predicted - true), departure_mae_h, departure_bias_h, and the
    intervals' coverage (energy_coverage, departure_coverage) and mean widths."""
    r = rolled
    e_err = r.pred_energy_kwh - r.energy_kwh
    d_err = _hours(r.pred_departure - r.departure)
    t = pd.DataFrame({
        "energy_abs": e_err.abs(), "energy_err": e_err, "departure_abs": d_err.abs(), "departure_err": d_err,
        "energy_in": (r.energy_kwh >= r.pred_energy_low_kwh - 1e-9) & (r.energy_kwh <= r.pred_energy_high_kwh + 1e-9),
        "departure_in": (r.departure >= r.pred_departure_early) & (r.departure <= r.pred_departure_late),
        "energy_width": r.pred_energy_high_kwh - r.pred_energy_low_kwh,
        "departure_width": _hours(r.pred_departure_late - r.pred_departure_early)})
    local = r.arrival
    if by == "month":
        key = local.dt.strftime("%Y-%m")
    elif by == "day":
        key = local.dt.strftime("%Y-%m-%d")
    elif by == "all":
        key = pd.Series("all", index=r.index)
    else:
        raise InputError(f"prediction_errors: by = {by!r} must be 'month', 'day' or 'all'")
    g = t.groupby(key.to_numpy())
    return pd.DataFrame({"sessions": g.size(), "energy_mae_kwh": g.energy_abs.mean(),
                         "energy_bias_kwh": g.energy_err.mean(), "departure_mae_h": g.departure_abs.mean(),
                         "departure_bias_h": g.departure_err.mean(), "energy_coverage": g.energy_in.mean(),
                         "departure_coverage": g.departure_in.mean(), "energy_width_kwh": g.energy_width.mean(),
                         "departure_width_h": g.departure_width.mean()}).rename_axis(by)
