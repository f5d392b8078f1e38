"""The charging station's description and the checked inputs of a scheduling day (SPEC 5).

:class:`Station` and :class:`Storage` hold validated data in the units their names say;
:func:`prepare_day` turns the user's tables (vehicles, a time-indexed series at any resolution)
into the step grid every schedule works on, with an error that names the vehicle or row at fault.

Step grid: steps of ``resolution`` from the series' first timestamp (or ``start``); step k covers
[t_k, t_k + dt). A vehicle is plugged in for the steps that lie wholly inside [arrival, departure]
(arrival rounded up, departure down, to the grid). Series values are forward-filled onto the grid
(the thesis: 5-minute prices on a 1-minute grid), so a series value holds until the next one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .errors import InputError

SERIES_COLUMNS = ("price_per_kwh", "load_kw", "pv_kw")


@dataclass(frozen=True)
class Storage:
    """A stationary battery (ESS).

    energy_kwh : nameplate capacity [kWh]; power_kw : charge and discharge limit [kW];
    min_kwh, max_kwh : energy bounds (default 10 % and 90 % of capacity, to protect battery life);
    initial_kwh : energy at the start (default mid-band); final_kwh : energy required at the end
    (default the initial energy, so that the day cannot spend energy it did not buy);
    charge_efficiency, discharge_efficiency : one-way efficiencies (0, 1].
    """

    energy_kwh: float
    power_kw: float
    min_kwh: float | None = None
    max_kwh: float | None = None
    initial_kwh: float | None = None
    final_kwh: float | None = None
    charge_efficiency: float = 1.0
    discharge_efficiency: float = 1.0

    def __post_init__(self) -> None:
        def need(ok: bool, why: str) -> None:
            if not ok:
                raise InputError(f"Storage: {why}")

        for name in ("energy_kwh", "power_kw"):
            value = getattr(self, name)
            need(isinstance(value, (int, float)) and math.isfinite(value) and value > 0,
                 f"{name} = {value!r} must be a positive number")
        lo = 0.1 * self.energy_kwh if self.min_kwh is None else float(self.min_kwh)
        hi = 0.9 * self.energy_kwh if self.max_kwh is None else float(self.max_kwh)
        object.__setattr__(self, "min_kwh", lo)
        object.__setattr__(self, "max_kwh", hi)
        need(0 <= lo <= hi <= self.energy_kwh,
             f"energy bounds contradict: need 0 <= min_kwh ({lo:g}) <= max_kwh ({hi:g}) <= energy_kwh ({self.energy_kwh:g})")
        init = 0.5 * (lo + hi) if self.initial_kwh is None else float(self.initial_kwh)
        object.__setattr__(self, "initial_kwh", init)
        need(lo <= init <= hi, f"initial_kwh = {init:g} is outside [min_kwh, max_kwh] = [{lo:g}, {hi:g}]")
        final = init if self.final_kwh is None else float(self.final_kwh)
        object.__setattr__(self, "final_kwh", final)
        need(lo <= final <= hi, f"final_kwh = {final:g} is outside [min_kwh, max_kwh] = [{lo:g}, {hi:g}]")
        for name in ("charge_efficiency", "discharge_efficiency"):
            value = getattr(self, name)
            need(isinstance(value, (int, float)) and 0 < value <= 1, f"{name} = {value!r} must be in (0, 1]")

    @property
    def lossless(self) -> bool:
        return self.charge_efficiency == 1.0 and self.discharge_efficiency == 1.0


@dataclass(frozen=True)
class Station:
    """A charging station: ``slots`` chargers of ``slot_kw`` each, at most ``capacity_kw`` in total.

    storage : an optional :class:`Storage`. grid_import_kw / grid_export_kw : limits on the site's
    net import and export [kW] (None: unlimited). export_price_per_kwh : what exported energy earns
    (None: the import price, as in the thesis's objective); it must not exceed the price.
    pv_curtailable : whether the schedule may use less PV than is available.
    """

    slots: int
    slot_kw: float
    capacity_kw: float | None = None
    storage: Storage | None = None
    grid_import_kw: float | None = None
    grid_export_kw: float | None = None
    export_price_per_kwh: float | None = None
    pv_curtailable: bool = False
    name: str = "station"

    def __post_init__(self) -> None:
        if not (isinstance(self.slots, (int, np.integer)) and self.slots >= 1):
            raise InputError(f"Station: slots = {self.slots!r} must be an integer >= 1")
        if not (isinstance(self.slot_kw, (int, float)) and math.isfinite(self.slot_kw) and self.slot_kw > 0):
            raise InputError(f"Station: slot_kw = {self.slot_kw!r} must be a positive number")
        cap = self.slots * self.slot_kw if self.capacity_kw is None else self.capacity_kw
        if not (isinstance(cap, (int, float)) and math.isfinite(cap) and cap > 0):
            raise InputError(f"Station: capacity_kw = {cap!r} must be a positive number")
        object.__setattr__(self, "capacity_kw", float(cap))
        for name in ("grid_import_kw", "grid_export_kw"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and value >= 0):
                raise InputError(f"Station: {name} = {value!r} must be a number >= 0 or None")
        if self.storage is not None and not isinstance(self.storage, Storage):
            raise InputError(f"Station: storage must be an evopt.Storage, got {type(self.storage).__name__}")


@dataclass
class Day:
    """The checked inputs of one scheduling day on its step grid (SI-free edge units: kW, kWh, h).

    times : step start times; dt_h : step length [h]; price, load_kw, pv_kw : per step;
    vehicles : the checked vehicles table with ``first_step``/``end_step`` (exclusive) columns
    and ``status``/``reason`` for vehicles rejected before any schedule.
    """

    times: pd.DatetimeIndex
    dt_h: float
    price: np.ndarray
    load_kw: np.ndarray
    pv_kw: np.ndarray
    vehicles: pd.DataFrame
    station: Station
    export_price: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def steps(self) -> int:
        return len(self.times)


def _check_series(series: pd.DataFrame, resolution: pd.Timedelta, start, end) -> tuple[pd.DatetimeIndex, pd.DataFrame]:
    if not isinstance(series, pd.DataFrame):
        raise InputError(f"series: expected a time-indexed DataFrame, got {type(series).__name__}")
    if not isinstance(series.index, pd.DatetimeIndex):
        raise InputError("series: the index must be a DatetimeIndex (timestamps of each value)")
    missing = [c for c in SERIES_COLUMNS if c not in series.columns]
    if missing:
        raise InputError(f"series: missing columns {missing}; found {list(series.columns)} "
                         "(price_per_kwh [$/kWh], load_kw and pv_kw [kW]; use 0 for none)")
    if series.index.has_duplicates:
        raise InputError(f"series: duplicate timestamp {series.index[series.index.duplicated()][0]}")
    if not series.index.is_monotonic_increasing:
        k = int(np.flatnonzero((series.index[1:] - series.index[:-1]) < pd.Timedelta(0))[0]) + 1
        raise InputError(f"series: timestamps do not increase at row {k} ({series.index[k]})")
    for col in SERIES_COLUMNS:
        values = pd.to_numeric(series[col], errors="coerce")
        bad = ~np.isfinite(values.to_numpy(dtype=float))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"series: column {col!r} is NaN or not a number at {series.index[k]} (row {k}); "
                             "fill gaps explicitly, evopt does not guess them")
        if col in ("load_kw", "pv_kw") and (values < 0).any():
            k = int(np.flatnonzero((values < 0).to_numpy())[0])
            raise InputError(f"series: column {col!r} is negative at {series.index[k]} (row {k})")
    start = series.index[0] if start is None else pd.Timestamp(start)
    end = series.index[-1] + (series.index[-1] - series.index[-2] if len(series) > 1 else resolution) \
        if end is None else pd.Timestamp(end)
    if start < series.index[0]:
        raise InputError(f"series: starts at {series.index[0]}, after the schedule's start {start}")
    gaps = series.index[1:] - series.index[:-1]
    if len(gaps) and gaps.max() > 2 * gaps.median():
        k = int(np.argmax(gaps))
        raise InputError(f"series: gap of {gaps[k]} between {series.index[k]} and "
                         f"{series.index[k + 1]} (median step {gaps.median()})")
    times = pd.date_range(start, end, freq=resolution, inclusive="left")
    if len(times) == 0:
        raise InputError(f"series: no step of {resolution} between {start} and {end}")
    grid = series[list(SERIES_COLUMNS)].astype(float).reindex(series.index.union(times)).ffill().loc[times]
    return times, grid


def check_vehicles(vehicles: pd.DataFrame) -> pd.DataFrame:
    """Validate a vehicles table; the error names the vehicle and the column."""
    if not isinstance(vehicles, pd.DataFrame):
        raise InputError(f"vehicles: expected a DataFrame, got {type(vehicles).__name__}")
    required = ("vehicle_id", "arrival", "departure", "energy_kwh")
    if len(vehicles) == 0:  # a day without vehicles is a valid day
        vehicles = pd.DataFrame({c: pd.Series(dtype="datetime64[ns]" if c in ("arrival", "departure") else
                                              (float if c == "energy_kwh" else object)) for c in required})
    missing = [c for c in required if c not in vehicles.columns]
    if missing:
        raise InputError(f"vehicles: missing columns {missing}; found {list(vehicles.columns)}")
    v = vehicles.copy().reset_index(drop=True)
    v["vehicle_id"] = v["vehicle_id"].astype(str)
    dup = v["vehicle_id"][v["vehicle_id"].duplicated()]
    if len(dup):
        raise InputError(f"vehicles: duplicate vehicle_id {dup.iloc[0]!r}")
    for col in ("arrival", "departure"):
        try:
            v[col] = pd.to_datetime(v[col])
        except (ValueError, TypeError) as exc:
            raise InputError(f"vehicles: column {col!r} is not a time: {exc}") from None
        bad = v[col].isna()
        if bad.any():
            raise InputError(f"vehicles: {col} of vehicle {v.vehicle_id[bad].iloc[0]!r} is missing")
    late = v["departure"] <= v["arrival"]
    if late.any():
        k = int(np.flatnonzero(late.to_numpy())[0])
        raise InputError(f"vehicles: departure ({v.departure[k]}) is not after arrival ({v.arrival[k]}) "
                         f"for vehicle {v.vehicle_id[k]!r}")
    if "deadline" in v.columns:
        v["deadline"] = pd.to_datetime(v["deadline"])
        given = v["deadline"].notna()
        wrong = given & ((v["deadline"] <= v["arrival"]) | (v["deadline"] > v["departure"]))
        if wrong.any():
            k = int(np.flatnonzero(wrong.to_numpy())[0])
            raise InputError(f"vehicles: deadline ({v.deadline[k]}) of vehicle {v.vehicle_id[k]!r} is not within "
                             f"(arrival, departure] = ({v.arrival[k]}, {v.departure[k]}]")
    numeric = {"energy_kwh": 0.0, "max_kw": None, "v2g_kwh": 0.0, "headroom_kwh": None}
    for col, default in numeric.items():
        if col not in v.columns:
            if default is not None:
                v[col] = default
            continue
        values = pd.to_numeric(v[col], errors="coerce")
        bad = ~np.isfinite(values.to_numpy(dtype=float)) | (values.to_numpy(dtype=float) < 0)
        if col in ("max_kw", "headroom_kwh"):
            bad &= ~v[col].isna().to_numpy()  # optional per vehicle
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"vehicles: {col} of vehicle {v.vehicle_id[k]!r} is {v[col].tolist()[k]!r}; "
                             "it must be a number >= 0")
        v[col] = values.astype(float)
    if "label" not in v.columns:
        v["label"] = False
    v["label"] = v["label"].fillna(False).astype(bool)
    return v


def prepare_day(station: Station, vehicles: pd.DataFrame, series: pd.DataFrame, *,
                resolution: str | pd.Timedelta = "1min", start=None, end=None) -> Day:
    """Check the inputs and put them on the step grid (see the module docstring)."""
    if not isinstance(station, Station):
        raise InputError(f"station: expected an evopt.Station, got {type(station).__name__}")
    res = pd.Timedelta(resolution)
    if res <= pd.Timedelta(0):
        raise InputError(f"resolution = {resolution!r} must be positive")
    times, grid = _check_series(series, res, start, end)
    v = check_vehicles(vehicles)
    dt_h = res / pd.Timedelta(hours=1)
    t0 = times[0]
    horizon_end = times[-1] + res
    outside = (v["arrival"] < t0) | (v["arrival"] >= horizon_end)
    if outside.any():
        k = int(np.flatnonzero(outside.to_numpy())[0])
        raise InputError(f"vehicles: arrival ({v.arrival[k]}) of vehicle {v.vehicle_id[k]!r} is outside the "
                         f"time series [{t0}, {horizon_end})")
    first = np.ceil(((v["arrival"] - t0) / res).to_numpy(dtype=float) - 1e-9).astype(int)
    last = np.floor(((v["departure"].clip(upper=horizon_end) - t0) / res).to_numpy(dtype=float) + 1e-9).astype(int)
    v["first_step"] = first
    v["end_step"] = np.maximum(last, first)
    if "deadline" in v.columns:
        due = np.floor(((v["deadline"].fillna(v["departure"]).clip(upper=horizon_end) - t0) / res)
                       .to_numpy(dtype=float) + 1e-9).astype(int)
        v["deadline_step"] = np.clip(due, v["first_step"], v["end_step"])
    v["max_kw"] = v["max_kw"].fillna(station.slot_kw).clip(upper=station.slot_kw) if "max_kw" in v else station.slot_kw
    v["status"] = ""
    v["reason"] = ""
    v.loc[v.end_step <= v.first_step, ["status", "reason"]] = ["rejected", "plugged in for less than one step"]
    _assign_slots(v, station.slots)
    export = None
    if station.export_price_per_kwh is not None:
        export = np.full(len(times), float(station.export_price_per_kwh))
        above = export > grid["price_per_kwh"].to_numpy() + 1e-12
        if above.any():
            k = int(np.flatnonzero(above)[0])
            raise InputError(f"station: export price {export[k]:g} exceeds the import price "
                             f"{grid['price_per_kwh'].iloc[k]:g} at {times[k]}: the LP would import to export")
    return Day(times=times, dt_h=dt_h, price=grid["price_per_kwh"].to_numpy(), load_kw=grid["load_kw"].to_numpy(),
               pv_kw=grid["pv_kw"].to_numpy(), vehicles=v, station=station, export_price=export)


def _assign_slots(v: pd.DataFrame, slots: int) -> None:
    """Reject, in arrival order, vehicles that find every slot taken (they never plug in)."""
    status, reason = v["status"].to_numpy(dtype=object), v["reason"].to_numpy(dtype=object)
    reject_without_slot(v["first_step"].to_numpy(int), v["end_step"].to_numpy(int), slots, status, reason)
    v["status"], v["reason"] = status, reason


def reject_without_slot(first: np.ndarray, end: np.ndarray, slots: int, status: np.ndarray, reason: np.ndarray) -> None:
    """In arrival order, mark ``rejected`` the vehicles that arrive when all ``slots`` are taken.

    first, end : plug-in step and end step (exclusive) per vehicle; status, reason : updated in place
    (vehicles already rejected hold no slot).
    """
    import heapq

    ends: list[int] = []
    for i in np.argsort(first, kind="stable"):
        if status[i] == "rejected":
            continue
        while ends and ends[0] <= first[i]:
            heapq.heappop(ends)
        if len(ends) >= slots:
            status[i] = "rejected"
            reason[i] = f"no free slot at arrival (all {slots} taken)"
            continue
        heapq.heappush(ends, int(end[i]))
