"""The charging station's description and the checked inputs of a scheduling day (SPEC 5).

:class:`Station` and :class:`Storage` hold validated data in the units their names say;
:func:`prepare_day` turns the user's tables (vehicles, a time-indexed series at any resolution)
into the step grid every schedule works on, with an error that names the vehicle or row at fault.

Step grid: steps of ``resolution`` from the series' first timestamp (or ``start``); step k covers
[t_k, t_k + dt). A vehicle is plugged in for the steps that lie wholly inside [arrival, departure]
(arrival rounded up, departure down, to the grid). A series value holds until the next one (the
thesis: 5-minute prices on a 1-minute grid); a series finer than the grid is averaged over each
step; a gap (a step longer than the series' own) is refused, never filled.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .checks import align_zone, as_float, is_number, parse_bool, parse_times, parse_timedelta, parse_timestamp
from .errors import InputError

SERIES_COLUMNS = ("price_per_kwh", "load_kw", "pv_kw")
#: what to do with a vehicle that departs after the day's end (see :func:`prepare_day`)
PAST_END = ("error", "cut")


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
class Station:
    """A charging station: ``slots`` chargers of ``slot_kw`` each, at most ``capacity_kw`` in total.

    storage : an optional :class:`Storage`. grid_import_kw / grid_export_kw : limits on the site's
    net import and export [kW] (None: unlimited). export_price_per_kwh : what exported energy earns
    (None: the import price, as in the thesis's objective); it must not exceed the price.
    pv_curtailable : whether the schedule may use less PV than is available.
    max_vehicle_kwh : a demand above this is not a vehicle's [kWh] (default 1000: more than any
        EV battery, trucks included); such a vehicle is rejected with that reason, so that a unit
        error in one row cannot take the station from the others.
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
    max_vehicle_kwh: float = 1000.0

    def __post_init__(self) -> None:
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
    true/false, yes/no or 1/0 (see :mod:`evopt.checks`).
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
                dayfirst: bool = False, date_format: str | None = None) -> Day:
    """Check the inputs and put them on the step grid (see the module docstring).

    past_end : what to do with a vehicle that departs after the day's end: ``"error"`` (default,
        naming the vehicle) or ``"cut"`` (schedule the part of its stay inside the day; a shortfall
        it then has is reported with that reason).
    """
    if not isinstance(station, Station):
        raise InputError(f"station: expected an evopt.Station, got {type(station).__name__}")
    if past_end not in PAST_END:
        raise InputError(f"past_end = {past_end!r} must be one of {PAST_END}")
    res = parse_timedelta(resolution, "resolution")
    if res <= pd.Timedelta(0):
        raise InputError(f"resolution = {resolution!r} must be positive")
    times, grid = _check_series(series, res, start, end)
    v = check_vehicles(vehicles, dayfirst=dayfirst, date_format=date_format)
    zone = times.tz
    for col in ("arrival", "departure") + (("deadline",) if "deadline" in v.columns else ()):
        v[col] = align_zone(v[col], zone, f"vehicles: {col}")
    dt_h = res / pd.Timedelta(hours=1)
    t0 = times[0]
    horizon_end = times[-1] + res
    outside = (v["arrival"] < t0) | (v["arrival"] >= horizon_end)
    if outside.any():
        k = int(np.flatnonzero(outside.to_numpy())[0])
        raise InputError(f"vehicles: arrival ({v.arrival[k]}) of vehicle {v.vehicle_id[k]!r} is outside the "
                         f"time series [{t0}, {horizon_end})")
    beyond = (v["departure"] > horizon_end).to_numpy()
    if beyond.any() and past_end == "error":
        k = int(np.flatnonzero(beyond)[0])
        raise InputError(f"vehicles: departure ({v.departure[k]}) of vehicle {v.vehicle_id[k]!r} is after the end of "
                         f"the day ({horizon_end}); extend the series, or pass past_end='cut' (CLI --past-end cut) "
                         f"to schedule only the part of the stay inside the day ({int(beyond.sum())} vehicles)")
    first = np.ceil(((v["arrival"] - t0) / res).to_numpy(dtype=float) - 1e-9).astype(int)
    last = np.floor(((v["departure"].clip(upper=horizon_end) - t0) / res).to_numpy(dtype=float) + 1e-9).astype(int)
    v["first_step"] = first
    v["end_step"] = np.maximum(last, first)
    v["cut_at_end"] = beyond
    if "deadline" in v.columns:
        due = np.floor(((v["deadline"].fillna(v["departure"]).clip(upper=horizon_end) - t0) / res)
                       .to_numpy(dtype=float) + 1e-9).astype(int)
        v["deadline_step"] = np.clip(due, v["first_step"], v["end_step"])
    v["max_kw"] = v["max_kw"].fillna(station.slot_kw).clip(upper=station.slot_kw) if "max_kw" in v else station.slot_kw
    v["status"] = ""
    v["reason"] = ""
    v.loc[v.end_step <= v.first_step, ["status", "reason"]] = ["rejected", "plugged in for less than one step"]
    absurd = (v["energy_kwh"] > station.max_vehicle_kwh).to_numpy() & (v["status"] == "").to_numpy()
    for i in np.flatnonzero(absurd):
        v.loc[i, ["status", "reason"]] = ["rejected", f"energy_kwh = {v.energy_kwh[i]:.6g} is more than any EV battery "
                                          f"holds (Station.max_vehicle_kwh = {station.max_vehicle_kwh:g}): check its unit"]
    _assign_slots(v, station.slots)
    notes = []
    if absurd.any():
        notes.append(f"{int(absurd.sum())} vehicles rejected: energy above {station.max_vehicle_kwh:g} kWh")
    if beyond.any():
        notes.append(f"{int(beyond.sum())} vehicles depart after the day's end: only their stay inside it is scheduled")
    export = None
    if station.export_price_per_kwh is not None:
        export = np.full(len(times), float(station.export_price_per_kwh))
        above = export > grid["price_per_kwh"].to_numpy() + 1e-12
        if above.any():
            k = int(np.flatnonzero(above)[0])
            raise InputError(f"station: export price {export[k]:g} exceeds the import price "
                             f"{grid['price_per_kwh'].iloc[k]:g} at {times[k]}: the LP would import to export")
    if station.grid_import_kw is not None:
        # the least the site can import at a step: its load less PV and a full storage discharge
        ess = station.storage.power_kw if station.storage is not None else 0.0
        floor = grid["load_kw"].to_numpy() - grid["pv_kw"].to_numpy() - ess
        over = floor > station.grid_import_kw + 1e-9
        if over.any():
            k = int(np.flatnonzero(over)[0])
            raise InputError(f"station: grid_import_kw = {station.grid_import_kw:g} is below what the site must import "
                             f"at {times[k]} (step {k}): load {grid['load_kw'].iloc[k]:g} kW - PV {grid['pv_kw'].iloc[k]:g} kW"
                             f" - storage {ess:g} kW = {floor[k]:g} kW, before any EV ({int(over.sum())} steps)")
    return Day(times=times, dt_h=dt_h, price=grid["price_per_kwh"].to_numpy(), load_kw=grid["load_kw"].to_numpy(),
               pv_kw=grid["pv_kw"].to_numpy(), vehicles=v, station=station, export_price=export, notes=notes)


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
