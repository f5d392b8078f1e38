"""Real charging days: the bundled ACN-Data and Dundee sessions scheduled by every policy.

A real day is the sessions arriving on one local day at one site (read by [`evopt.io.sessions`][evopt.io.sessions]),
its chargers as port groups (the most sessions seen at once on each kind of port), a
time-of-use tariff (`PGE_EV_SUMMER`), no site load or PV, and a binding station capacity:
``capacity_share`` of the uncontrolled day's peak EV power. Each day is scheduled offline (every
arrival known), by the default rolling policy, and uncontrolled; `real_day_table` gives
the figures the policies are judged by (energy, cost, cost per kWh) for the five busiest ACN
weekdays and the busiest day of the Dundee rapid hub.
"""

from __future__ import annotations

import time
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from ..io.sessions import SessionLog, read_acn, read_dundee
from .model import Station
from .schedule import ScheduleResult, schedule_day, uncontrolled_day

#: PG&E Schedule EV, summer energy rates [$/kWh] by local hour [start, end) (data/charging/SOURCES.md)
PGE_EV_SUMMER = ((0, 7, 0.36874), (7, 14, 0.48129), (14, 21, 0.72540), (21, 23, 0.48129), (23, 24, 0.36874))
BUNDLED = {"acn": "acn_site0002_2021-05_2021-07_sessions.json.gz", "dundee": "dundee_cp-data-mar-may-2018.csv.gz"}
#: the Dundee rapid hub (the site with the most rapid-charger events)
DUNDEE_HUB = "Lochee Charging Hub, Dundee"


@lru_cache(maxsize=2)
def bundled_sessions(name: str) -> SessionLog:
    """A bundled session log: ``"acn"`` (JPL, May-July 2021) or ``"dundee"`` (March-May 2018).

    Read once per process (cached): treat the returned tables as read-only.
    """
    with resources.as_file(resources.files("evopt").joinpath("data", "charging", BUNDLED[name])) as path:
        return read_acn(path) if name == "acn" else read_dundee(Path(path))


def tou_series(start: pd.Timestamp, end: pd.Timestamp, tariff=PGE_EV_SUMMER,
               resolution: str = "5min", currency: str | None = None) -> pd.DataFrame:
    """A price series [per kWh] from a time-of-use tariff over [start, end) in ``start``'s zone (no
    load, no PV); ``attrs["currency"]`` is ``currency``, or USD for the default (PG&E) tariff."""
    times = pd.date_range(start, end, freq=resolution, inclusive="left")
    hour = times.hour + times.minute / 60
    price = np.full(len(times), np.nan)
    for h0, h1, p in tariff:
        price[(hour >= h0) & (hour < h1)] = p
    out = pd.DataFrame({"price_per_kwh": price, "load_kw": 0.0, "pv_kw": 0.0}, index=times)
    from ..checks import check_currency

    cur = check_currency(currency) if currency is not None else ("USD" if tariff is PGE_EV_SUMMER else None)
    if cur:
        out.attrs["currency"] = cur
    return out


def busiest_days(log: SessionLog, n: int, *, weekdays: bool = True, site: str | None = None) -> list[pd.Timestamp]:
    """The ``n`` local days with the most arrivals (ties: the earlier day), optionally weekdays only."""
    v = log.vehicles if site is None else log.vehicles[log.vehicles.site == site]
    days = v.arrival.dt.normalize()
    if weekdays:
        days = days[days.dt.day_of_week < 5]
    counts = days.value_counts()
    counts = counts.sort_index().sort_values(ascending=False, kind="stable")
    return list(counts.index[:n])


def real_day(log: SessionLog, date: pd.Timestamp, *, site: str | None = None, capacity_share: float = 0.5,
             resolution: str = "5min", hours: float = 36.0, policy="mpc") -> dict:
    """One real day scheduled offline, by ``policy`` and uncontrolled (module docstring).

    The series runs ``hours`` from local midnight so that the day's stays fit; a stay beyond it
    is cut with that reason. Returns station, vehicles, series and the three results with their
    wall-clock seconds.
    """
    vehicles = log.day(date) if site is None else log.day(date)[lambda t: t.site == site].reset_index(drop=True)
    start = pd.Timestamp(date)
    series = tou_series(start, start + pd.Timedelta(hours=hours), resolution=resolution)
    end = series.index[-1] + pd.Timedelta(resolution)
    vehicles = vehicles[vehicles.arrival < end].reset_index(drop=True)
    groups = SessionLog(vehicles=vehicles, report=log.report, source=log.source, zone=log.zone).port_groups()
    uncapped = Station(ports=tuple(groups))
    opts = dict(resolution=resolution, past_end="cut")
    free = uncontrolled_day(uncapped, vehicles, series, **opts)
    capacity = capacity_share * float(free.power.ev_kw.max())
    station = Station(ports=tuple(groups), capacity_kw=capacity, name=f"{log.source} {start.date()}")
    out = {"station": station, "vehicles": vehicles, "series": series}
    for name, run in (("offline", lambda: schedule_day(station, vehicles, series, policy="offline", **opts)),
                      ("policy", lambda: schedule_day(station, vehicles, series, policy=policy, **opts)),
                      ("uncontrolled", lambda: uncontrolled_day(station, vehicles, series, **opts))):
        t0 = time.perf_counter()
        out[name] = run()
        out[f"{name}_seconds"] = time.perf_counter() - t0
    return out


def real_day_figures(run: dict) -> dict:
    """The figures a real day is judged by, from `real_day`: for offline, policy and uncontrolled
    the delivered_kwh, cost (EV charging only) and cost_per_kwh; then energy_ratio, cost_ratio and
    cost_per_kwh_ratio (policy against offline), energy_over_uncontrolled_kwh,
    cost_per_kwh_over_uncontrolled and worse_than_uncontrolled (delivers less and costs more)."""
    out: dict = {}
    for name in ("offline", "policy", "uncontrolled"):
        res: ScheduleResult = run[name]
        delivered = float(res.vehicles.delivered_kwh.sum())
        cost = float(res.costs["ev"])
        out.update({f"{name}_delivered_kwh": delivered, f"{name}_cost": cost,
                    f"{name}_cost_per_kwh": cost / delivered if delivered else float("nan"),
                    f"{name}_seconds": run[f"{name}_seconds"]})
    out["energy_ratio"] = out["policy_delivered_kwh"] / out["offline_delivered_kwh"]
    out["cost_ratio"] = out["policy_cost"] / out["offline_cost"]
    out["cost_per_kwh_ratio"] = out["policy_cost_per_kwh"] / out["offline_cost_per_kwh"]
    out["energy_over_uncontrolled_kwh"] = out["policy_delivered_kwh"] - out["uncontrolled_delivered_kwh"]
    out["cost_per_kwh_over_uncontrolled"] = out["policy_cost_per_kwh"] - out["uncontrolled_cost_per_kwh"]
    out["worse_than_uncontrolled"] = float(out["energy_over_uncontrolled_kwh"] < -1e-6
                                           and out["policy_cost"] > out["uncontrolled_cost"] + 1e-6)
    return out


def real_day_table(*, acn_days: int = 5, capacity_share: float = 0.5, policy="mpc") -> pd.DataFrame:
    """The five busiest ACN weekdays and the Dundee rapid hub's busiest day (module docstring).

    Columns: site, date, vehicles, capacity_kw, and for offline, policy and uncontrolled:
    delivered_kwh, cost, cost_per_kwh, seconds; then energy_ratio (policy / offline delivered),
    cost_per_kwh_ratio (policy / offline) and the policy's margins over uncontrolled.
    """
    rows = []
    acn = bundled_sessions("acn")
    dundee = bundled_sessions("dundee")
    days = [(acn, d, None, "5min") for d in busiest_days(acn, acn_days)]
    days += [(dundee, d, DUNDEE_HUB, "1min") for d in busiest_days(dundee, 1, weekdays=False, site=DUNDEE_HUB)]
    for log, date, site, resolution in days:
        run = real_day(log, date, site=site, capacity_share=capacity_share, resolution=resolution, policy=policy)
        row = {"site": "ACN JPL" if site is None else site, "date": str(pd.Timestamp(date).date()),
               "vehicles": len(run["vehicles"]), "capacity_kw": run["station"].capacity_kw, **real_day_figures(run)}
        rows.append(row)
    return pd.DataFrame(rows)
