"""The charging station's description and the checked inputs of a scheduling day.

[`Station`][evopt.station.model.Station] and [`Storage`][evopt.station.model.Storage] hold validated data in the units
their names say;
[`prepare_day`][evopt.station.model.prepare_day] turns the user's tables (vehicles, a time-indexed series at any
resolution)
into the step grid every schedule works on, with an error that names the vehicle or row at fault.

Step grid: steps of ``resolution`` from the series' first timestamp (or ``start``); step k covers
[t_k, t_k + dt). A vehicle is plugged in for every step its stay [arrival, departure) overlaps;
in its first and last step only for the share of the step it is there (``first_frac``,
``last_frac``), which bounds its energy in that step, so that no energy is lost to rounding on a
coarse grid. Times are absolute: a time-zone-aware day of 23 or 25 hours (DST) has 23 or 25
hours of steps. A series value holds until the next one (the
thesis: 5-minute prices on a 1-minute grid); a series finer than the grid is averaged over each
step; a gap (a step longer than the series' own) is refused, never filled.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..checks import align_zone, as_float, is_number, parse_bool, parse_times, parse_timedelta, parse_timestamp
from ..errors import InputError

SERIES_COLUMNS = ("price_per_kwh", "load_kw", "pv_kw")
#: what to do with a vehicle that departs after the day's end (see [`prepare_day`][evopt.station.model.prepare_day])
PAST_END = ("error", "cut", "carry")
#: what to do with a vehicle plugged in before the day's start (see [`prepare_day`][evopt.station.model.prepare_day])
BEFORE_START = ("error", "carry")


@dataclass(frozen=True)
class Storage:
    """A stationary battery (ESS).

    Attributes
    ----------
    energy_kwh
        Nameplate capacity [kWh]
    power_kw
        Charge and discharge limit [kW]
    min_kwh
        Lower energy bound [kWh] (default 10 % of capacity, to protect battery life).
    max_kwh
        Upper energy bound [kWh] (default 90 % of capacity).
    initial_kwh
        Energy at the start (default mid-band)
    final_kwh
        Energy required at the end (default the initial energy, so that the day cannot spend energy
        it did not buy)
    charge_efficiency
        One-way charging efficiency, in (0, 1] (default 1).
    discharge_efficiency
        One-way discharging efficiency, in (0, 1] (default 1).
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
            object.__setattr__(self, name, as_float(getattr(self, name), f"Storage: {name}", positive=True))
        for name in ("min_kwh", "max_kwh", "initial_kwh", "final_kwh"):
            object.__setattr__(self, name, as_float(getattr(self, name), f"Storage: {name}", nonnegative=True,
                                                    allow_none=True))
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
            value = as_float(getattr(self, name), f"Storage: {name}")
            need(0 < value <= 1, f"{name} = {value!r} must be in (0, 1]")
            object.__setattr__(self, name, value)

    @property
    def lossless(self) -> bool:
        return self.charge_efficiency == 1.0 and self.discharge_efficiency == 1.0


@dataclass(frozen=True)
class PortGroup:
    """Chargers of one kind: ``count`` ports of ``kw`` each (e.g. 41 Level 2 ports of 6.6 kW).

    A vehicle names its group in the vehicles table's ``port`` column; its power is the smaller
    of its own ``max_kw`` and the group's ``kw``, and it plugs in only if a port of its group is free.

    Attributes
    ----------
    name
        The group's name, as the vehicles table's ``port`` column gives it.
    count
        Number of ports.
    kw
        Power of each port [kW].
    """

    name: str
    count: int
    kw: float

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputError(f"PortGroup: name = {self.name!r} must be a non-empty string")
        if not (is_number(self.count) and float(self.count).is_integer() and self.count >= 1):
            raise InputError(f"PortGroup {self.name!r}: count = {self.count!r} must be an integer >= 1")
        object.__setattr__(self, "count", int(self.count))
        object.__setattr__(self, "kw", as_float(self.kw, f"PortGroup {self.name!r}: kw", positive=True))


@dataclass(frozen=True)
class Station:
    """A charging station: ``slots`` chargers of ``slot_kw`` each, at most ``capacity_kw`` in total.

    Attributes
    ----------
    slots
        Number of chargers (with ``slot_kw``), or None with ``ports``.
    slot_kw
        Power of each charger [kW].
    capacity_kw
        P_CS, the most the chargers may draw together [kW] (default slots x slot_kw).
    ports
        Instead of slots and slot_kw, groups of chargers with their own power
        ([`PortGroup`][evopt.station.model.PortGroup]);
        then ``slots`` is their total count and ``slot_kw`` the largest power.
    storage
        An optional [`Storage`][evopt.station.model.Storage].
    grid_import_kw
        Limit on the site's net import [kW] (None: unlimited).
    grid_export_kw
        Limit on the site's net export [kW] (None: unlimited).
    export_price_per_kwh
        What exported energy earns (None: the import price, as in the thesis's objective); it must
        not exceed the price.
    pv_curtailable
        Whether the schedule may use less PV than is available.
    max_vehicle_kwh
        A demand above this is not a vehicle's [kWh] (default 1000: more than any EV battery, trucks
        included); such a vehicle is rejected with that reason, so that a unit error in one row
        cannot take the station from the others.
    name
        The station's name in results and messages.
    """

    slots: int | None = None
    slot_kw: float | None = None
    capacity_kw: float | None = None
    storage: Storage | None = None
    grid_import_kw: float | None = None
    grid_export_kw: float | None = None
    export_price_per_kwh: float | None = None
    pv_curtailable: bool = False
    name: str = "station"
    max_vehicle_kwh: float = 1000.0
    ports: tuple[PortGroup, ...] | None = None

    def __post_init__(self) -> None:
        if self.ports is not None:
            ports = tuple(self.ports)
            if not ports or not all(isinstance(g, PortGroup) for g in ports):
                raise InputError("Station: ports must be a non-empty list of evopt.PortGroup")
            names = [g.name for g in ports]
            if len(set(names)) != len(names):
                raise InputError(f"Station: port group names repeat: {names}")
            if self.slots is not None or self.slot_kw is not None:
                raise InputError("Station: give either ports or slots and slot_kw, not both")
            object.__setattr__(self, "ports", ports)
            object.__setattr__(self, "slots", sum(g.count for g in ports))
            object.__setattr__(self, "slot_kw", max(g.kw for g in ports))
        elif self.slots is None or self.slot_kw is None:
            raise InputError("Station: give slots and slot_kw (or ports)")
        slots = self.slots
        if not (is_number(slots) and float(slots).is_integer() and slots >= 1):
            raise InputError(f"Station: slots = {slots!r} must be an integer >= 1")
        object.__setattr__(self, "slots", int(slots))
        object.__setattr__(self, "slot_kw", as_float(self.slot_kw, "Station: slot_kw", positive=True))
        cap = self.slots * self.slot_kw if self.capacity_kw is None else self.capacity_kw
        object.__setattr__(self, "capacity_kw", as_float(cap, "Station: capacity_kw", positive=True))
        for name in ("grid_import_kw", "grid_export_kw"):
            object.__setattr__(self, name, as_float(getattr(self, name), f"Station: {name}", nonnegative=True,
                                                    allow_none=True))
        object.__setattr__(self, "export_price_per_kwh", as_float(self.export_price_per_kwh,
                                                                  "Station: export_price_per_kwh", allow_none=True))
        object.__setattr__(self, "max_vehicle_kwh", as_float(self.max_vehicle_kwh, "Station: max_vehicle_kwh",
                                                             positive=True))
        if not isinstance(self.pv_curtailable, (bool, np.bool_)):
            raise InputError(f"Station: pv_curtailable = {self.pv_curtailable!r} must be true or false")
        if self.storage is not None and not isinstance(self.storage, Storage):
            raise InputError(f"Station: storage must be an evopt.Storage, got {type(self.storage).__name__}")


@dataclass
class Day:
    """The checked inputs of one scheduling day on its step grid (SI-free edge units: kW, kWh, h).

    Attributes
    ----------
    times
        Step start times
    dt_h
        Step length [h]
    price, load_kw, pv_kw
        Per step
    vehicles
        The checked vehicles table with ``first_step``/``end_step`` (exclusive) columns and
        ``status``/``reason`` for vehicles rejected before any schedule.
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
        if len(series) and series.index.dtype == object:
            # e.g. a CSV whose offsets change within the day (DST): parse it by the documented rule
            series = series.set_axis(pd.DatetimeIndex(parse_times(series.index, "series: time index")))
        else:
            raise InputError("series: the index must be a DatetimeIndex (timestamps of each value)")
    if len(series) == 0:
        raise InputError("series: it has no rows")
    missing = [c for c in SERIES_COLUMNS if c not in series.columns]
    if missing:
        raise InputError(f"series: missing columns {missing}; found {list(series.columns)} "
                         "(price_per_kwh [$/kWh], load_kw and pv_kw [kW]; use 0 for none)")
    if series.index.hasnans:
        k = int(np.flatnonzero(series.index.isna())[0])
        raise InputError(f"series: time index is missing at row {k}")
    if series.index.has_duplicates:
        raise InputError(f"series: duplicate timestamp {series.index[series.index.duplicated()][0]}")
    if not series.index.is_monotonic_increasing:
        k = int(np.flatnonzero((series.index[1:] - series.index[:-1]) < pd.Timedelta(0))[0]) + 1
        raise InputError(f"series: timestamps do not increase at row {k} ({series.index[k]})")
    for col in SERIES_COLUMNS:
        raw = series[col]
        if raw.map(lambda x: isinstance(x, (bool, np.bool_))).any():
            k = int(np.flatnonzero(raw.map(lambda x: isinstance(x, (bool, np.bool_))).to_numpy())[0])
            raise InputError(f"series: column {col!r} is a boolean at {series.index[k]} (row {k}); it must be a number")
        values = pd.to_numeric(raw, errors="coerce")
        bad = ~np.isfinite(values.to_numpy(dtype=float))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            shown = raw.iloc[k].item() if hasattr(raw.iloc[k], "item") else raw.iloc[k]
            shown = "NaN" if isinstance(shown, float) and np.isnan(shown) else repr(shown)
            raise InputError(f"series: column {col!r} is {shown} at {series.index[k]} (row {k}): not a finite "
                             "number; fill gaps explicitly, evopt does not guess them")
        if col in ("load_kw", "pv_kw") and (values < 0).any():
            k = int(np.flatnonzero((values < 0).to_numpy())[0])
            raise InputError(f"series: column {col!r} is negative at {series.index[k]} (row {k})")
    steps = series.index[1:] - series.index[:-1]
    step = steps.to_series().mode().min() if len(steps) else resolution
    series_end = series.index[-1] + step
    if len(steps) and steps.max() > step:
        k = int(np.argmax(steps > step))
        raise InputError(f"series: gap of {steps[k]} between {series.index[k]} and {series.index[k + 1]} "
                         f"(rows {k} and {k + 1}; the series' step is {step}): a missing value is refused, "
                         "not forward-filled; fill it explicitly")
    zone = series.index.tz
    start = series.index[0] if start is None else align_zone(parse_timestamp(start, "start"), zone, "start")
    end = series_end if end is None else align_zone(parse_timestamp(end, "end"), zone, "end")
    if start < series.index[0]:
        raise InputError(f"start = {start} is before the series' first time {series.index[0]}")
    if end > series_end:
        raise InputError(f"end = {end} is after the series' end {series_end}: the series must cover the day")
    if end <= start:
        raise InputError(f"end = {end} is not after start = {start}")
    times = pd.date_range(start, end, freq=resolution, inclusive="left")
    if len(times) == 0:
        raise InputError(f"series: no step of {resolution} between {start} and {end}")
    if times[-1] + resolution > end:
        raise InputError(f"resolution {resolution} does not divide the day [{start}, {end}): "
                         f"its last step would end at {times[-1] + resolution}")
    values = series[list(SERIES_COLUMNS)].apply(pd.to_numeric).astype(float)
    fine = min(step, resolution)
    if step < resolution and resolution % step != pd.Timedelta(0):
        raise InputError(f"resolution {resolution} is not a multiple of the series' step {step}")
    fine_times = pd.date_range(start, end, freq=fine, inclusive="left")
    # a series value holds until the next one; a coarser schedule step takes the mean of the
    # finer values inside it, so that no price or energy is lost to sampling
    grid = values.reindex(values.index.union(fine_times)).ffill().loc[fine_times]
    if fine < resolution:
        grid = grid.groupby(np.arange(len(grid)) // int(resolution / fine)).mean().set_axis(times)
    return times, grid


def check_vehicles(vehicles: pd.DataFrame, *, dayfirst: bool = False, date_format: str | None = None) -> pd.DataFrame:
    """Validate a vehicles table; the error names the vehicle and the column.

    Times are ISO 8601 unless ``date_format`` or ``dayfirst`` says otherwise; ``label`` takes
    true/false, yes/no or 1/0 (see `evopt.checks`).
    """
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
    ids = v["vehicle_id"]
    blank = ids.isna() | (ids.astype(str).str.strip() == "")
    if blank.any():
        raise InputError(f"vehicles: vehicle_id is missing at row {int(np.flatnonzero(blank.to_numpy())[0])}")
    v["vehicle_id"] = [str(int(x)) if is_number(x) and float(x).is_integer() else str(x) for x in ids]
    dup = v["vehicle_id"][v["vehicle_id"].duplicated()]
    if len(dup):
        raise InputError(f"vehicles: duplicate vehicle_id {dup.iloc[0]!r}")
    id_list = v["vehicle_id"].tolist()
    for col in ("arrival", "departure"):
        v[col] = parse_times(v[col], f"vehicles: {col}", id_list, dayfirst=dayfirst, date_format=date_format)
        bad = v[col].isna()
        if bad.any():
            raise InputError(f"vehicles: {col} of vehicle {v.vehicle_id[bad].iloc[0]!r} is missing")
    if (v["arrival"].dt.tz is None) != (v["departure"].dt.tz is None):
        raise InputError("vehicles: arrival and departure must both have a time zone, or neither")
    late = v["departure"] <= v["arrival"]
    if late.any():
        k = int(np.flatnonzero(late.to_numpy())[0])
        raise InputError(f"vehicles: departure ({v.departure[k]}) is not after arrival ({v.arrival[k]}) "
                         f"for vehicle {v.vehicle_id[k]!r}")
    if "deadline" in v.columns:
        v["deadline"] = parse_times(v["deadline"], "vehicles: deadline", id_list, dayfirst=dayfirst,
                                    date_format=date_format)
        given = v["deadline"].notna()
        if given.any() and (v["deadline"].dt.tz is None) != (v["arrival"].dt.tz is None):
            raise InputError("vehicles: deadline and arrival must both have a time zone, or neither")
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
        raw = v[col]
        is_bool = raw.map(lambda x: isinstance(x, (bool, np.bool_))).to_numpy(dtype=bool)
        values = pd.to_numeric(raw.where(~is_bool, np.nan), errors="coerce")
        arr = values.to_numpy(dtype=float)
        bad = ~np.isfinite(arr) | (arr < 0) | is_bool
        if col in ("max_kw", "headroom_kwh"):
            bad &= ~(raw.isna().to_numpy() & ~is_bool)  # optional per vehicle
        if col == "max_kw":
            bad |= np.isfinite(arr) & (arr == 0)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"vehicles: {col} of vehicle {v.vehicle_id[k]!r} is {raw.tolist()[k]!r}; "
                             f"it must be a number {'> 0' if col == 'max_kw' else '>= 0'}")
        v[col] = values.astype(float)
    v["label"] = parse_bool(v["label"], "vehicles: label", id_list) if "label" in v.columns else False
    return v


def prepare_day(station: Station, vehicles: pd.DataFrame, series: pd.DataFrame, *,
                resolution: str | pd.Timedelta = "1min", start=None, end=None, past_end: str = "error",
                before_start: str = "error", dayfirst: bool = False, date_format: str | None = None) -> Day:
    """Check the inputs and put them on the step grid (see the module docstring).

    Parameters
    ----------
    past_end
        A vehicle that departs after the day's end: ``"error"`` (default, naming the vehicle);
        ``"cut"`` (schedule the part of its stay inside the day; a shortfall it then has is reported
        with that reason); or ``"carry"`` (continuous operation: inside the day it must get what it
        could not get after the end at full power; what is left is carried over,
        ``ScheduleResult.carry_over()``, not a shortfall).
    before_start
        A vehicle plugged in before the day's start: ``"error"`` (default) or ``"carry"`` (it is
        plugged in from the start, and its ``energy_kwh`` is what it still needs then, as
        ``carry_over()`` of the day before gives it).
    """
    if not isinstance(station, Station):
        raise InputError(f"station: expected an evopt.Station, got {type(station).__name__}")
    if past_end not in PAST_END:
        raise InputError(f"past_end = {past_end!r} must be one of {PAST_END}")
    if before_start not in BEFORE_START:
        raise InputError(f"before_start = {before_start!r} must be one of {BEFORE_START}")
    res = parse_timedelta(resolution, "resolution")
    if res <= pd.Timedelta(0):
        raise InputError(f"resolution = {resolution!r} must be positive")
    times, grid = _check_series(series, res, start, end)
    v = _vehicle_times(check_vehicles(vehicles, dayfirst=dayfirst, date_format=date_format), times.tz,
                       dayfirst, date_format)
    t0, horizon_end = times[0], times[-1] + res
    early, beyond = _check_stays(v, t0, horizon_end, before_start, past_end)
    _place_on_grid(v, t0, res, horizon_end)
    v["cut_at_end"] = beyond & (past_end == "cut")
    v["carried_out"] = beyond & (past_end == "carry")
    v["carried_in"] = early
    absurd = _vehicle_limits(v, station)
    notes = []
    if absurd.any():
        notes.append(f"{int(absurd.sum())} vehicles rejected: energy above {station.max_vehicle_kwh:g} kWh")
    if beyond.any():
        notes.append(f"{int(beyond.sum())} vehicles depart after the day's end: "
                     + ("what they need after it is carried over" if past_end == "carry"
                        else "only their stay inside it is scheduled"))
    if early.any():
        notes.append(f"{int(early.sum())} vehicles carried over from before the start")
    export = _export_prices(station, grid, times)
    _check_import(station, grid, times)
    return Day(times=times, dt_h=res / pd.Timedelta(hours=1), price=grid["price_per_kwh"].to_numpy(),
               load_kw=grid["load_kw"].to_numpy(), pv_kw=grid["pv_kw"].to_numpy(), vehicles=v, station=station,
               export_price=export, notes=notes)


def _vehicle_times(v: pd.DataFrame, zone, dayfirst: bool, date_format: str | None) -> pd.DataFrame:
    """The vehicles' times in the series' zone (the known-departure columns too, NaT allowed there)."""
    for col in ("arrival", "departure") + (("deadline",) if "deadline" in v.columns else ()):
        v[col] = align_zone(v[col], zone, f"vehicles: {col}")
    for col in ("known_departure", "known_departure_early", "known_departure_late"):
        # what the operator knows of a departure (evopt.station.unfolding): NaT is allowed in the interval
        if col in v.columns:
            given = v[col].notna()
            if not given.any():
                v[col] = pd.Series(pd.NaT, index=v.index, dtype=v["departure"].dtype)
                continue
            ids = v["vehicle_id"][given].tolist()
            got = parse_times(v[col][given], f"vehicles: {col}", ids, dayfirst=dayfirst, date_format=date_format)
            got.index = v.index[given]
            v[col] = align_zone(got, zone, f"vehicles: {col}").reindex(v.index)
    return v


def _check_stays(v: pd.DataFrame, t0: pd.Timestamp, horizon_end: pd.Timestamp, before_start: str,
                 past_end: str) -> tuple[np.ndarray, np.ndarray]:
    """Every stay overlaps the day; which vehicles were plugged in before it and which leave after it."""
    early = (v["arrival"] < t0).to_numpy()
    if early.any() and before_start == "error":
        k = int(np.flatnonzero(early)[0])
        raise InputError(f"vehicles: arrival ({v.arrival[k]}) of vehicle {v.vehicle_id[k]!r} is before the start of "
                         f"the day ({t0}); pass before_start='carry' (CLI --before-start carry) for a vehicle "
                         f"carried over from the day before ({int(early.sum())} vehicles)")
    gone = (v["departure"] <= t0).to_numpy() | (v["arrival"] >= horizon_end).to_numpy()
    if gone.any():
        k = int(np.flatnonzero(gone)[0])
        raise InputError(f"vehicles: the stay ({v.arrival[k]} to {v.departure[k]}) of vehicle {v.vehicle_id[k]!r} "
                         f"is outside the time series [{t0}, {horizon_end})")
    beyond = (v["departure"] > horizon_end).to_numpy()
    if beyond.any() and past_end == "error":
        k = int(np.flatnonzero(beyond)[0])
        raise InputError(f"vehicles: departure ({v.departure[k]}) of vehicle {v.vehicle_id[k]!r} is after the end of "
                         f"the day ({horizon_end}); extend the series, or pass past_end='carry' or 'cut' (CLI "
                         f"--past-end) to carry it over or schedule only its stay inside the day ({int(beyond.sum())} vehicles)")
    return early, beyond


def _place_on_grid(v: pd.DataFrame, t0: pd.Timestamp, res: pd.Timedelta, horizon_end: pd.Timestamp) -> None:
    """Each stay's exact overlap with the grid: its steps and the shares of its first and last (partial) step."""
    arr = ((v["arrival"].clip(lower=t0) - t0) / res).to_numpy(dtype=float)
    dep = ((v["departure"].clip(upper=horizon_end) - t0) / res).to_numpy(dtype=float)
    first = np.floor(arr + 1e-9).astype(int)
    end_ = np.maximum(np.ceil(dep - 1e-9).astype(int), first + 1)
    single = end_ - first == 1
    v["first_step"] = first
    v["end_step"] = end_
    # where the partial steps are: windows move first_step and end_step, these stay
    v["plug_step"] = first
    v["unplug_step"] = end_
    v["first_frac"] = np.clip(np.where(single, dep - arr, first + 1 - arr), 0.0, 1.0)
    v["last_frac"] = np.where(single, 1.0, np.clip(dep - (end_ - 1), 0.0, 1.0))
    if "deadline" in v.columns:
        due = np.ceil(((v["deadline"].fillna(v["departure"]).clip(upper=horizon_end) - t0) / res)
                      .to_numpy(dtype=float) - 1e-9).astype(int)
        v["deadline_step"] = np.clip(due, v["first_step"] + 1, v["end_step"])


def _vehicle_limits(v: pd.DataFrame, station: Station) -> np.ndarray:
    """Each vehicle's power (its port's or charger's), a demand no battery holds rejected, the slots
    assigned; returns which vehicles were rejected for their energy."""
    v["max_kw"] = v["max_kw"] if "max_kw" in v else np.nan
    v["status"] = ""
    v["reason"] = ""
    if station.ports is not None:
        _map_ports(v, station)
    else:
        v["port"] = ""
        v["max_kw"] = v["max_kw"].fillna(station.slot_kw).clip(upper=station.slot_kw)
    absurd = (v["energy_kwh"] > station.max_vehicle_kwh).to_numpy() & (v["status"] == "").to_numpy()
    for i in np.flatnonzero(absurd):
        v.loc[i, ["status", "reason"]] = ["rejected", f"energy_kwh = {v.energy_kwh[i]:.6g} is more than any EV battery "
                                          f"holds (Station.max_vehicle_kwh = {station.max_vehicle_kwh:g}): check its unit"]
    _assign_slots(v, station)
    return absurd


def _export_prices(station: Station, grid: pd.DataFrame, times: pd.DatetimeIndex) -> np.ndarray | None:
    """The export price per step; one above the import price would make the LP import to export."""
    if station.export_price_per_kwh is None:
        return None
    export = np.full(len(times), float(station.export_price_per_kwh))
    above = export > grid["price_per_kwh"].to_numpy() + 1e-12
    if above.any():
        k = int(np.flatnonzero(above)[0])
        raise InputError(f"station: export price {export[k]:g} exceeds the import price "
                         f"{grid['price_per_kwh'].iloc[k]:g} at {times[k]}: the LP would import to export")
    return export


def _check_import(station: Station, grid: pd.DataFrame, times: pd.DatetimeIndex) -> None:
    """The import limit is above the least the site must import at every step (its load less PV and a
    full storage discharge), before any EV."""
    if station.grid_import_kw is None:
        return
    ess = station.storage.power_kw if station.storage is not None else 0.0
    floor = grid["load_kw"].to_numpy() - grid["pv_kw"].to_numpy() - ess
    over = floor > station.grid_import_kw + 1e-9
    if over.any():
        k = int(np.flatnonzero(over)[0])
        raise InputError(f"station: grid_import_kw = {station.grid_import_kw:g} is below what the site must import "
                         f"at {times[k]} (step {k}): load {grid['load_kw'].iloc[k]:g} kW - PV {grid['pv_kw'].iloc[k]:g} kW"
                         f" - storage {ess:g} kW = {floor[k]:g} kW, before any EV ({int(over.sum())} steps)")


def _partial_steps(v: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """The vehicle's own first and last step (where its partial shares apply), whatever a window cut."""
    first = v["plug_step"] if "plug_step" in v else v["first_step"]
    end = v["unplug_step"] if "unplug_step" in v else v["end_step"]
    return first.to_numpy(int), end.to_numpy(int) - 1


def cell_fractions(v: pd.DataFrame, veh: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Share of each (vehicle, step) cell the vehicle is plugged in (1 but in its first and last step)."""
    if "first_frac" not in v:
        return np.ones(len(veh))
    first, last = _partial_steps(v)
    ff, lf = v["first_frac"].to_numpy(float), v["last_frac"].to_numpy(float)
    frac = np.ones(len(veh))
    at_first = step == first[veh]
    frac[at_first] = ff[veh[at_first]]
    at_last = (step == last[veh]) & (last[veh] > first[veh])
    frac[at_last] = lf[veh[at_last]]
    return frac


def plugged_steps(v: pd.DataFrame, a: int | np.ndarray, b: int | np.ndarray) -> np.ndarray:
    """Plugged-in steps of each vehicle in [a, b) of the grid, partial first and last steps counted by their share."""
    lo = np.maximum(v["first_step"].to_numpy(int), a)
    hi = np.minimum(v["end_step"].to_numpy(int), b)
    count = np.maximum(hi - lo, 0).astype(float)
    if "first_frac" not in v:
        return count
    first, last = _partial_steps(v)
    ff, lf = v["first_frac"].to_numpy(float), v["last_frac"].to_numpy(float)
    count -= np.where((first >= lo) & (first < hi), 1.0 - ff, 0.0)
    count -= np.where((last >= lo) & (last < hi) & (last > first), 1.0 - lf, 0.0)
    return count


def _map_ports(v: pd.DataFrame, station: Station) -> None:
    groups = {g.name: g for g in station.ports}
    if "port" not in v.columns:
        if len(groups) > 1:
            raise InputError(f"vehicles: no port column, and the station has {len(groups)} port groups "
                             f"{sorted(groups)}: say which one each vehicle uses")
        v["port"] = next(iter(groups))
    v["port"] = v["port"].astype(object).where(v["port"].notna(), None)
    unknown = ~v["port"].isin(list(groups))
    if unknown.any():
        k = int(np.flatnonzero(unknown.to_numpy())[0])
        raise InputError(f"vehicles: port {v.port[k]!r} of vehicle {v.vehicle_id[k]!r} is not one of the station's "
                         f"port groups {sorted(groups)}")
    group_kw = v["port"].map({n: g.kw for n, g in groups.items()}).to_numpy(float)
    own = v["max_kw"].to_numpy(float)
    v["max_kw"] = np.where(np.isnan(own), group_kw, np.minimum(own, group_kw))


def _assign_slots(v: pd.DataFrame, station: Station) -> None:
    """Reject, in arrival order, vehicles that find every slot (of their port group) taken.

    Slots are held over the exact stay [arrival, departure), not its steps: one car leaving at
    10:07 frees the slot for the next arriving at 10:07 on a 15-minute grid.
    """
    status, reason = v["status"].to_numpy(dtype=object), v["reason"].to_numpy(dtype=object)
    arr = pd.DatetimeIndex(v["arrival"]).as_unit("ns").asi8
    dep = pd.DatetimeIndex(v["departure"]).as_unit("ns").asi8
    if station.ports is None:
        reject_without_slot(arr, dep, station.slots, status, reason)
    else:
        for g in station.ports:
            rows = np.flatnonzero((v["port"] == g.name).to_numpy())
            st, rs = status[rows], reason[rows]
            reject_without_slot(arr[rows], dep[rows], g.count, st, rs, what=f"{g.name} port")
            status[rows], reason[rows] = st, rs
    v["status"], v["reason"] = status, reason


def reject_without_slot(first: np.ndarray, end: np.ndarray, slots: int, status: np.ndarray, reason: np.ndarray,
                        what: str = "slot") -> None:
    """In arrival order, mark ``rejected`` the vehicles that arrive when all ``slots`` are taken.

    Parameters
    ----------
    first, end
        Plug-in and unplug times (any increasing unit: steps or ns) per vehicle
    status, reason
        Updated in place (vehicles already rejected hold no slot).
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
            reason[i] = f"no free {what} at arrival (all {slots} taken)"
            continue
        heapq.heappush(ends, int(end[i]))
