"""The thesis's test day (Table 4.1, tests 1.1-3.1 of Table 4.2) on documented data.

Table 4.1: 600 slots of 7 kW, a 500 kWh / 100 kW storage, 09:00-22:00 at 1 minute, 1000
vehicles. The thesis's load, PV and price curves are figures only, so the stand-ins are real
public data (``data/day/SOURCES.md``): AEMO NSW1 5-minute prices and rooftop-PV shape of Friday
2025-01-31, the BDEW G4 retail load shape (summer workday), ElaadNL public-charging arrival times
and energies. Choices the thesis does not state, and this scenario fixes (all parameters):

- site load: the G4 shape scaled to a ``load_peak_kw`` of 800 kW (a choice: the thesis's load is a
  figure only; the ratio 1.2/1.1 moves from 0.753 at 400 kW to 0.857 at 1200 kW, the EV-only ratio
  stays 0.749: `load_peak_sensitivity`); PV: the AEMO shape scaled to a
  ``pv_peak_kw`` of 400 kWp ("scaled up to be comparable to the system load");
- arrivals: 1000, drawn (seeded) from the ElaadNL public arrival density between 09:00 and
  21:00 (none in the last hour, which leaves every vehicle a restart period and a minimum stay);
  stay 3 h, the optimisation period the thesis bases on the average mall visit, ended by closing;
- demand: a range demand in km, the ElaadNL public session energy converted at the generic car's
  consumption on the bundled cycles, then turned back into kWh by [`evopt.predict_demand`][evopt.predict_demand]
  (the energy predictor is in the loop); capped at what a slot delivers in the stay less one
  restart period, so that every vehicle can be served under every policy (the share capped is
  reported in ``notes``);
- labels (test 3.1): ``label_share`` (20 %) of the vehicles, drawn among those a slot can serve
  in 30 minutes, leave after 1 hour ("vehicles which leave the station in 1 hour"); in tests
  1.1-2.1 they stay the 3 hours, as in the thesis where unlabelled vehicles are not deadline-bound.
- V2G (tests 2.1, 3.1): a vehicle may be discharged ``v2g_kwh`` below its arrival energy
  (default 0: never below what it arrived with) and charged at most its demand above it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources

import numpy as np
import pandas as pd

from ..errors import InputError
from .model import Station, Storage

#: thesis Table 4.3, operation cost [$] of tests 1.1, 1.2, 2.1, 3.1
THESIS_TABLE_4_3 = {"1.1": 2888.698, "1.2": 2328.413, "2.1": 1344.330, "3.1": 1660.528}
TESTS = {"1.1": "uncontrolled (charge on arrival)", "1.2": "optimised", "2.1": "optimised + V2G",
         "3.1": "optimised + V2G + labels"}


def _data(name: str) -> pd.DataFrame:
    with resources.files("evopt").joinpath("data", "day", name).open("r") as fh:
        return pd.read_csv(fh)


@dataclass
class Scenario:
    """A station day: the station, the time series, and the vehicles without and with labels."""

    station: Station
    series: pd.DataFrame
    vehicles: pd.DataFrame
    vehicles_labelled: pd.DataFrame
    restart: str = "30min"
    horizon: str = "3h"
    notes: list[str] = field(default_factory=list)


def thesis_series(day: str = "2025-01-31", *, open_time: str = "09:00", close_time: str = "22:00",
                  load_peak_kw: float = 800.0, pv_peak_kw: float = 400.0) -> pd.DataFrame:
    """Price (5 min), load (15 min) and PV (30 min) of the day, at their own resolutions."""
    price = _data("aemo_nsw1_2025-01-31_price_5min.csv")
    price.index = pd.to_datetime(price.pop("time"))
    pv = _data("aemo_nsw1_2025-01-31_rooftop_pv_30min.csv")
    pv.index = pd.to_datetime(pv.pop("time"))
    load = _data("bdew_g4_summer_workday_15min.csv")
    # BDEW times are interval ends (00:15 .. 24:00): the value holds for the 15 minutes before
    load.index = pd.Timestamp(day) + pd.to_timedelta(load.pop("time")) - pd.Timedelta("15min")
    load_kw = load["summer_workday"] / load["summer_workday"].max() * load_peak_kw
    t0, t1 = pd.Timestamp(f"{day} {open_time}"), pd.Timestamp(f"{day} {close_time}")
    index = price.index.union(load.index).union(pv.index)
    frame = pd.DataFrame({"price_per_kwh": price["price_per_kwh"], "load_kw": load_kw,
                          "pv_kw": pv["pv_share"] * pv_peak_kw}).reindex(index).ffill()
    out = frame[(frame.index >= t0) & (frame.index < t1)].copy()
    out.attrs["currency"] = "AUD"  # AEMO's NSW1 spot price is in Australian dollars
    return out


def thesis_day(seed: int = 2024, *, vehicles: int = 1000, slots: int = 600, slot_kw: float = 7.0,
               storage_kwh: float = 500.0, storage_kw: float = 100.0, label_share: float = 0.2,
               v2g_kwh: float = 0.0, stay: str = "3h", restart: str = "30min", load_peak_kw: float = 800.0,
               pv_peak_kw: float = 400.0) -> Scenario:
    """The Table 4.1 scenario (module docstring), seeded."""
    from ..demand.prediction import consumption_kwh_per_km, predict_demand

    if not 0 <= label_share <= 1:
        raise InputError(f"label_share = {label_share!r} must be in [0, 1]")
    if isinstance(vehicles, bool) or not isinstance(vehicles, (int, np.integer)) or vehicles < 0:
        raise InputError(f"vehicles = {vehicles!r} must be a whole number >= 0")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed = {seed!r} must be a whole number >= 0")
    rng = np.random.default_rng(seed)
    series = thesis_series(load_peak_kw=load_peak_kw, pv_peak_kw=pv_peak_kw)
    day = series.index[0].normalize()
    open_, close = series.index[0], series.index[-1] + pd.Timedelta("5min")
    arr = _data("elaadnl_public_arrival.csv")
    bins = day + pd.to_timedelta(arr["Arrival time"] + ":00")
    ok = (bins >= open_) & (bins < close - pd.Timedelta("1h"))
    weights = arr["public"].to_numpy()[ok.to_numpy()]
    pick = rng.choice(np.flatnonzero(ok.to_numpy()), size=vehicles, p=weights / weights.sum())
    arrival = bins[pick] + pd.to_timedelta(rng.integers(0, 15, vehicles), "min")
    arrival = pd.DatetimeIndex(np.sort(arrival.to_numpy()))
    departure = pd.DatetimeIndex(np.minimum(arrival + pd.Timedelta(stay), close))

    energy_curve = _data("elaadnl_public_energy.csv")
    session_kwh = np.interp(rng.uniform(0, 100, vehicles), energy_curve.iloc[:, 0], energy_curve.iloc[:, 1])
    trips = ["wltc_3b", "udds", "hwfet", "nedc"]
    rate = consumption_kwh_per_km("generic-compact-ev", trips)
    cap_kwh = slot_kw * ((departure - arrival) - pd.Timedelta(restart)) / pd.Timedelta("1h")
    range_km = np.minimum(session_kwh, cap_kwh) / rate
    ids = [f"ev{i:04d}" for i in range(vehicles)]
    # a day without arrivals is a valid day (the site's load and PV alone)
    energy = (predict_demand(range_km, "generic-compact-ev", station_trips=trips, vehicle_ids=ids)["energy_kwh"]
              .to_numpy() if vehicles else np.zeros(0))
    table = pd.DataFrame({"vehicle_id": ids, "arrival": arrival, "departure": departure,
                          "range_km": range_km, "energy_kwh": energy,
                          "v2g_kwh": v2g_kwh, "label": False})
    notes = [f"{np.mean(session_kwh > cap_kwh) if vehicles else 0.0:.1%} of the drawn session energies were capped at what a "
             f"{slot_kw:g} kW slot delivers in the stay less {restart}",
             f"range demand converted at {rate:.4f} kWh/km (generic-compact-ev, per-trip mean of {', '.join(trips)})"]
    labelled = table.copy()
    eligible = np.flatnonzero(labelled["energy_kwh"].to_numpy() <= slot_kw * 0.5)
    n_label = min(int(round(label_share * vehicles)), len(eligible))
    chosen = rng.choice(eligible, size=n_label, replace=False)
    labelled.loc[chosen, "label"] = True
    labelled.loc[chosen, "departure"] = np.minimum(labelled.loc[chosen, "arrival"] + pd.Timedelta("1h"), close)
    notes.append(f"{n_label} vehicles labelled (leave after 1 h), drawn among the {len(eligible)} a slot serves in 30 min")
    station = Station(slots=slots, slot_kw=slot_kw, storage=Storage(storage_kwh, storage_kw), name="thesis Table 4.1")
    return Scenario(station=station, series=series, vehicles=table, vehicles_labelled=labelled, restart=restart,
                    horizon=stay, notes=notes)


def cost_analysis(scenario: Scenario | None = None, *, policy: str = "thesis", solver: str = "HIGHS",
                  progress: bool | None = None) -> pd.DataFrame:
    """The four tests of thesis Table 4.2 on a scenario, with the thesis's Table 4.3 beside them.

    Columns: test, description, cost [$], ratio (to test 1.1), thesis_cost, thesis_ratio,
    delivered_kwh, shortfall_kwh, seconds. ``result`` objects are in ``table.attrs["results"]``.
    """
    import time

    from .schedule import schedule_day, uncontrolled_day

    sc = thesis_day() if scenario is None else scenario
    kw = dict(policy=policy, horizon=sc.horizon, restart=sc.restart, solver=solver, progress=progress)
    label = lambda t: f"test {t} {TESTS[t]}"  # noqa: E731
    runs = {
        "1.1": lambda: uncontrolled_day(sc.station, sc.vehicles, sc.series),
        "1.2": lambda: schedule_day(sc.station, sc.vehicles, sc.series, v2g=False, progress_label=label("1.2"), **kw),
        "2.1": lambda: schedule_day(sc.station, sc.vehicles, sc.series, v2g=True, progress_label=label("2.1"), **kw),
        "3.1": lambda: schedule_day(sc.station, sc.vehicles_labelled, sc.series, v2g=True, progress_label=label("3.1"),
                                    **kw),
    }
    rows, results = [], {}
    for test, run in runs.items():
        start = time.perf_counter()
        res = run()
        results[test] = res
        rows.append({"test": test, "description": TESTS[test], "cost": res.cost,
                     "thesis_cost": THESIS_TABLE_4_3[test], "delivered_kwh": float(res.vehicles.delivered_kwh.sum()),
                     "shortfall_kwh": float(res.vehicles.shortfall_kwh.sum()), "seconds": time.perf_counter() - start})
    table = pd.DataFrame(rows)
    table.insert(3, "ratio", table["cost"] / table["cost"].iloc[0])
    table.insert(5, "thesis_ratio", table["thesis_cost"] / table["thesis_cost"].iloc[0])
    table.attrs["results"] = results
    table.attrs["policy"] = policy
    return table


#: site-load peaks over which `load_peak_sensitivity` reports the Table 4.3 ratio [kW]
LOAD_PEAKS_KW = (400.0, 600.0, 800.0, 1000.0, 1200.0)


def load_peak_sensitivity(peaks_kw=LOAD_PEAKS_KW, *, seed: int = 2024, policy: str = "thesis") -> pd.DataFrame:
    """Test 1.2 / test 1.1 of thesis Table 4.3 as a function of the site-load peak ``load_peak_kw``.

    The thesis shows its mall load only as a figure, so `thesis_day` scales the BDEW G4 shape
    to a peak of 800 kW: a choice, not a measurement. The ratio includes the site's own load cost
    in both tests, so it moves with that choice; this table reports by how much (columns
    load_peak_kw, cost_1_1, cost_1_2, ratio, ev_cost_1_1, ev_cost_1_2, ev_ratio: the EV cost alone).
    """
    from .schedule import schedule_day, uncontrolled_day

    rows = []
    for peak in peaks_kw:
        sc = thesis_day(seed, load_peak_kw=float(peak))
        base = uncontrolled_day(sc.station, sc.vehicles, sc.series)
        opt = schedule_day(sc.station, sc.vehicles, sc.series, policy=policy, horizon=sc.horizon, restart=sc.restart,
                           progress=False)
        rows.append({"load_peak_kw": float(peak), "cost_1_1": base.cost, "cost_1_2": opt.cost,
                     "ratio": opt.cost / base.cost, "ev_cost_1_1": base.costs["ev"], "ev_cost_1_2": opt.costs["ev"],
                     "ev_ratio": opt.costs["ev"] / base.costs["ev"]})
    return pd.DataFrame(rows)


def compare_queue_with_lp(scenario: Scenario | None = None, *, capacity_kw: float = 700.0, order: str = "energy",
                          aging: float = 0.1) -> pd.DataFrame:
    """The rule-based queue against the LP optimum on the same day at a binding capacity P_CS.

    Rows: charging on arrival with the queue deciding at P_CS (``run_queue``), and the offline LP
    (``schedule_day(policy="single")``, maximum service first, then least cost) at the same P_CS,
    storage idle in both so that only the EV decisions differ. Columns: delivered and owed energy
    [kWh], served share, site cost [$] and EV cost per delivered kWh, mean and P95 wait [min].
    """
    from .queue import run_queue
    from .schedule import schedule_day

    sc = thesis_day() if scenario is None else scenario
    station = Station(slots=sc.station.slots, slot_kw=sc.station.slot_kw, capacity_kw=capacity_kw)
    q = run_queue(station, sc.vehicles, order=order, aging=aging, keep_power=True)
    lp = schedule_day(station, sc.vehicles, sc.series, policy="single", progress=False)
    power = q.power.reindex(lp.power.index).fillna(0.0).sum(axis=1).to_numpy()
    dt = 1 / 60
    price = lp.power.price_per_kwh.to_numpy()
    base = dt * float(price @ (lp.power.load_kw - lp.power.pv_kw))
    q_ev = dt * float(price @ power)
    rows = [
        {"method": f"rule-based queue ({order}, aging {aging:g})", "delivered_kwh": q.summary["energy_delivered_kwh"],
         "owed_kwh": q.summary["energy_owed_kwh"], "served_share": q.summary["served_share"], "cost": base + q_ev,
         "ev_cost_per_kwh": q_ev / q.summary["energy_delivered_kwh"], "mean_wait_min": q.summary["mean_wait_min"],
         "p95_wait_min": q.summary["p95_wait_min"]},
        {"method": "LP optimum (single, max service then least cost)", "delivered_kwh": float(lp.vehicles.delivered_kwh.sum()),
         "owed_kwh": float(lp.vehicles.shortfall_kwh.sum()), "served_share": float((lp.vehicles.status == "served").mean()),
         "cost": lp.cost, "ev_cost_per_kwh": lp.costs["ev"] / float(lp.vehicles.delivered_kwh.sum()),
         "mean_wait_min": float("nan"), "p95_wait_min": float("nan")},
    ]
    table = pd.DataFrame(rows)
    table.attrs["queue"], table.attrs["lp"] = q, lp
    return table
