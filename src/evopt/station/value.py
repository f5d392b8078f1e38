"""The value of prediction: real days scheduled on what the operator knows, against the truth.

For each real day (`evopt.station.real_days`: its sessions, port groups, the PG&E EV tariff, a
station capacity of ``capacity_share`` of the uncontrolled day's peak) the table gives one row per
(information, policy):

- ``truth``: the offline optimum and evopt's MPC with every arrival's true departure and energy
  (the reference every other row is measured against is the offline optimum);
- a predictor's name (``stated``, ``site``, ``user``, ``blend``; [`evopt.demand.sessions`][evopt.demand.sessions]),
  fitted only on the sessions that ended before the day: evopt's MPC, its interval-aware and
  scenario policies (the latter on the predictor's calibrated quantiles) and the peers
  ([`evopt.station.peers`][evopt.station.peers]) plan on it while the day runs on the truth
  ([`evopt.station.unfolding`][evopt.station.unfolding]);
- ``none``: uncontrolled charging (every car at full power from arrival, capacity shared).

Each row has the energy delivered, its cost (the EV charging's own), the cost per kWh, and their
ratios to the offline optimum's.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import pandas as pd

from ..demand.sessions import get_predictor
from ..errors import InputError
from ..io.sessions import SessionLog
from .model import Station
from .real_days import DUNDEE_HUB, bundled_sessions, tou_series
from .schedule import schedule_day, uncontrolled_day
from .unfolding import with_known

#: the days of a log that count: weekdays with at least this many sessions (the issue's rule)
MIN_SESSIONS = 10


def eligible_days(log: SessionLog, *, min_sessions: int = MIN_SESSIONS, weekdays: bool = True,
                  site: str | None = None, warmup_days: int = 14) -> list[pd.Timestamp]:
    """The local days with at least ``min_sessions`` arrivals (weekdays only by default), after the
    log's first ``warmup_days`` days, which the predictors only learn from."""
    v = log.vehicles if site is None else log.vehicles[log.vehicles.site == site]
    day = v.arrival.dt.normalize()
    first = day.min()
    counts = day.value_counts().sort_index()
    keep = counts[(counts >= min_sessions) & (counts.index >= first + pd.Timedelta(days=warmup_days))]
    if weekdays:
        keep = keep[keep.index.day_of_week < 5]
    return list(keep.index)


def default_policies() -> dict:
    """The policies of the table, by name: evopt's MPC and interval MPC, and the peers."""
    from .peers import AdaptiveChargingACN, EarliestDeadlineFirst, LeastLaxityFirst, RoundRobin
    from .policies import MPC, IntervalMPC, ScenarioMPC

    return {"mpc": MPC(), "interval-mpc": IntervalMPC(), "scenario-mpc": ScenarioMPC(), "llf": LeastLaxityFirst(),
            "edf": EarliestDeadlineFirst(),
            "round-robin": RoundRobin(), "acn-adaptive": AdaptiveChargingACN()}


def session_day_inputs(log: SessionLog, date, *, site: str | None = None, capacity_share: float = 0.5,
                       resolution: str = "5min", hours: float = 36.0) -> tuple[Station, pd.DataFrame, pd.DataFrame]:
    """The station, vehicles (the truth, deadline labels dropped) and tariff series of one real day
    of the table: the sessions arriving on the local day ``date`` (at ``site``), the PG&E EV tariff
    over ``hours`` [h], the capacity at ``capacity_share`` of the uncontrolled day's peak [kW]."""
    start = pd.Timestamp(date)
    if start.tz is None and log.zone:
        start = start.tz_localize(log.zone)
    vehicles = log.day(start) if site is None else log.day(start)[lambda t: t.site == site].reset_index(drop=True)
    if not len(vehicles):
        raise InputError(f"{log.source}: no session arrives on {start.date()}" + (f" at {site}" if site else ""))
    series = tou_series(start, start + pd.Timedelta(hours=hours), resolution=resolution)
    end = series.index[-1] + pd.Timedelta(resolution)
    vehicles = vehicles[vehicles.arrival < end].reset_index(drop=True)
    # what the driver said is a prediction here, not a deadline the truth decides
    vehicles = vehicles.assign(label=False).drop(columns=[c for c in ("deadline",) if c in vehicles])
    groups = SessionLog(vehicles=vehicles, report=log.report, source=log.source, zone=log.zone).port_groups()
    free = uncontrolled_day(Station(ports=tuple(groups)), vehicles, series, resolution=resolution, past_end="cut")
    station = Station(ports=tuple(groups), capacity_kw=capacity_share * float(free.power.ev_kw.max()),
                      name=f"{log.source} {start.date()}")
    return station, vehicles, series


def session_day(log: SessionLog, date, *, site: str | None = None, predictors: Sequence[str] = ("stated", "user"),
                policies: dict | None = None, capacity_share: float = 0.5, resolution: str = "5min",
                hours: float = 36.0, history: pd.DataFrame | None = None) -> pd.DataFrame:
    """One real day as the table's rows (module docstring).

    ``history`` is the sessions the predictors learn from (default the log's, at the site); only
    those that ended before the day's local midnight are used.
    """
    policies = default_policies() if policies is None else policies
    start = pd.Timestamp(date)
    if start.tz is None and log.zone:
        start = start.tz_localize(log.zone)
    station, vehicles, series = session_day_inputs(log, start, site=site, capacity_share=capacity_share,
                                                   resolution=resolution, hours=hours)
    opts = dict(resolution=resolution, past_end="cut")
    rows = []

    def add(information: str, policy: str, run) -> None:
        t0 = time.perf_counter()
        res = run()
        delivered = float(res.vehicles.delivered_kwh.sum())
        rows.append({"information": information, "policy": policy, "delivered_kwh": delivered,
                     "cost": float(res.costs["ev"]), "seconds": time.perf_counter() - t0,
                     "shortfall_vs_known_kwh": float(res.vehicles["shortfall_vs_known_kwh"].sum())
                     if "shortfall_vs_known_kwh" in res.vehicles else np.nan})

    add("truth", "offline", lambda: schedule_day(station, vehicles, series, policy="offline", **opts))
    add("truth", "mpc", lambda: schedule_day(station, vehicles, series, policy=policies.get("mpc", "mpc"), **opts))
    hist = log.vehicles if history is None else history
    if site is not None and "site" in hist:
        hist = hist[hist.site == site]
    hist = hist[hist.departure <= start]
    for name in predictors:
        pred = get_predictor(name)
        known = with_known(vehicles, pred.fit(hist).predict(vehicles, quantiles=True))
        for pname, pol in policies.items():
            add(name, pname,
                lambda pol=pol: schedule_day(station, known, series, policy=pol, **opts))
    add("none", "uncontrolled", lambda: uncontrolled_day(station, vehicles, series, **opts))
    t = pd.DataFrame(rows)
    ref = t.iloc[0]
    t.insert(0, "date", str(start.date()))
    t.insert(1, "site", site or log.source.split("/")[-1])
    t.insert(2, "sessions", len(vehicles))
    t.insert(3, "capacity_kw", station.capacity_kw)
    t["true_kwh"] = float(vehicles.energy_kwh.sum())
    t["cost_per_kwh"] = t.cost / t.delivered_kwh
    t["energy_ratio"] = t.delivered_kwh / ref.delivered_kwh
    t["cost_per_kwh_ratio"] = t.cost_per_kwh / (ref.cost / ref.delivered_kwh)
    return t


def _table_day(source: str, date, site, predictors, policies, capacity_share: float, resolution: str) -> pd.DataFrame:
    return session_day(bundled_sessions(source), date, site=site, predictors=predictors, policies=policies,
                       capacity_share=capacity_share, resolution=resolution)


def value_of_prediction(source: str = "acn", *, days: Sequence | None = None, max_days: int | None = None,
                        predictors: Sequence[str] | None = None, policies: dict | None = None,
                        capacity_share: float = 0.5, progress: bool = False, workers: int = 1) -> pd.DataFrame:
    """The table over a bundled log's days (module docstring): ``"acn"`` (every eligible weekday,
    5-minute steps; predictors stated and user history by default) or ``"dundee"`` (the rapid hub's
    eligible days, every day of the week, 1-minute steps; no stated inputs: the site-history
    predictor). ``max_days`` keeps the first days only (for a quick look); ``workers`` > 1 runs the
    days in that many processes (the days are independent; the table is the same)."""
    log = bundled_sessions(source)
    if source == "acn":
        site, resolution, weekdays = None, "5min", True
        predictors = ("stated", "user") if predictors is None else predictors
    elif source == "dundee":
        site, resolution, weekdays = DUNDEE_HUB, "1min", False
        predictors = ("site",) if predictors is None else predictors
    else:
        raise InputError(f"value_of_prediction: source = {source!r} must be 'acn' or 'dundee'")
    chosen = eligible_days(log, site=site, weekdays=weekdays) if days is None else list(days)
    if max_days is not None:
        chosen = chosen[:max_days]
    policies = default_policies() if policies is None else policies
    args = [(source, d, site, tuple(predictors), policies, capacity_share, resolution) for d in chosen]
    out = []
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers) as ex:
            for k, t in enumerate(ex.map(_table_day, *zip(*args))):
                out.append(t)
                if progress:
                    print(f"{source} {t.date.iat[0]} ({k + 1}/{len(chosen)})", flush=True)
    else:
        for k, a in enumerate(args):
            out.append(_table_day(*a))
            if progress:
                print(f"{source} {pd.Timestamp(a[1]).date()} ({k + 1}/{len(chosen)})", flush=True)
    return pd.concat(out, ignore_index=True)


def value_summary(table: pd.DataFrame) -> pd.DataFrame:
    """The table's distribution over days by (information, policy): energy_ratio and
    cost_per_kwh_ratio min / median / max, the energy summed over the days against the offline
    optimum's (energy_total_ratio), and the days it is within 0.99 of the offline energy."""
    g = table.groupby(["information", "policy"], sort=False)
    offline = table[(table.information == "truth") & (table.policy == "offline")].delivered_kwh.sum()
    return pd.DataFrame({
        "days": g.size(),
        "energy_min": g.energy_ratio.min(), "energy_median": g.energy_ratio.median(),
        "energy_max": g.energy_ratio.max(), "energy_total_ratio": g.delivered_kwh.sum() / offline,
        "cost_per_kwh_min": g.cost_per_kwh_ratio.min(), "cost_per_kwh_median": g.cost_per_kwh_ratio.median(),
        "cost_per_kwh_max": g.cost_per_kwh_ratio.max(),
        "days_within_0.99": g.energy_ratio.apply(lambda x: int((x >= 0.99).sum()))})
