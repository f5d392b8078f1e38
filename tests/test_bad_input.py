"""The bad-input corpus: every bad input gets one clear line naming the culprit, every result is right
or says why not.

Each case is one row of a table: a family, a name, what it runs (the API, or the CLI in-process),
and the exact outcome it must have:

- ``Err(pattern)``: the API raises :class:`evopt.InputError` (or SolverError) whose message matches;
  on the CLI: exit code 2, exactly one line on stderr, matching, and no traceback;
- ``Ok(check)``: a result, and ``check(result)`` holds (a documented conversion, a shortfall with its
  reason, an empty day).

Signals (Ctrl-C, a closed pipe) run the real console script in a subprocess.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd
import pytest

import evopt
from evopt import cli
from evopt.station.schedule import schedule_day, uncontrolled_day
from evopt.station.model import Station, Storage, prepare_day

T0 = pd.Timestamp("2025-01-31 09:00")
I3 = "bmw-i3-120ah"


@dataclass(frozen=True)
class Err:
    pattern: str
    kind: type = evopt.EvoptError


@dataclass(frozen=True)
class Ok:
    check: Callable[[Any], bool] = lambda result: True


@dataclass(frozen=True)
class Case:
    family: str
    name: str
    run: Callable[[Path], Any]  # API: returns a result; CLI: returns an argv list
    expect: Err | Ok
    cli: bool = False


CASES: list[Case] = []


def api(family: str, name: str, expect: Err | Ok):
    def wrap(fn):
        CASES.append(Case(family, name, fn, expect))
        return fn
    return wrap


def cmd(family: str, name: str, expect: Err | Ok, argv: Callable[[Path], list[str]]) -> None:
    CASES.append(Case(family, name, argv, expect, cli=True))


# Shared inputs -----------------------------------------------------------------------------
def write(path: Path, data: str | bytes) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    (path.write_bytes if isinstance(data, bytes) else path.write_text)(data)
    return str(path)


def vehicle_toml(**changes) -> str:
    import tomli_w

    data = {k: v for k, v in evopt.load_vehicle(I3).to_dict().items() if k != "sources"}
    data.update(changes)
    return tomli_w.dumps({k: v for k, v in data.items() if v is not None})


def fleet(n: int = 3, **cols) -> pd.DataFrame:
    v = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(n)],
                      "arrival": [T0 + pd.Timedelta(minutes=10 * i) for i in range(n)],
                      "departure": [T0 + pd.Timedelta(minutes=60 + 10 * i) for i in range(n)],
                      "energy_kwh": [2.0 + i for i in range(n)]})
    for k, val in cols.items():
        v[k] = val
    return v


def series(steps: int = 36, freq: str = "5min", start=T0, **cols) -> pd.DataFrame:
    idx = pd.date_range(start, periods=steps, freq=freq)
    rng = np.random.default_rng(0)
    s = pd.DataFrame({"price_per_kwh": rng.uniform(0.05, 0.3, steps), "load_kw": 20.0, "pv_kw": 5.0}, index=idx)
    for k, val in cols.items():
        s[k] = val
    return s


STATION = Station(slots=10, slot_kw=7.0)


def schedule(vehicles=None, ser=None, station=STATION, **kw):
    return schedule_day(station, fleet() if vehicles is None else vehicles, series() if ser is None else ser,
                        policy=kw.pop("policy", "single"), progress=False, **kw)


def csv(tmp: Path, name: str, frame: pd.DataFrame, index: bool = False) -> str:
    path = tmp / name
    frame.to_csv(path, index=index, index_label="time" if index else None)
    return str(path)


def schedule_argv(tmp: Path, vehicles: pd.DataFrame | str | None = None, ser: pd.DataFrame | str | None = None,
                  *extra: str) -> list[str]:
    vpath = vehicles if isinstance(vehicles, str) else csv(tmp, "vehicles.csv", fleet() if vehicles is None else vehicles)
    spath = ser if isinstance(ser, str) else csv(tmp, "series.csv", series() if ser is None else ser, index=True)
    return ["schedule", vpath, spath, "--slots", "10", "--slot-kw", "7", "--policy", "single", *extra]


def wltc_trip(tmp: Path, **changes) -> str:
    t = evopt.load_cycle("wltc_3b").iloc[:600]
    for k, v in changes.items():
        t[k] = v(t) if callable(v) else v
    return csv(tmp, "trip.csv", t)


def measurements(tmp: Path, change: Callable[[pd.DataFrame], pd.DataFrame] | None = None) -> str:
    m = evopt.synthesize_measurements(I3, "wltc_3b", seed=1)
    table = m.table if change is None else change(m.table.copy())
    return csv(tmp, "trip_measured.csv", table)


BINARY = bytes(range(256)) * 8
UTF16 = "time_s,speed_mps\n0,0\n1,1\n".encode("utf-16")
LATIN1 = vehicle_toml(description="voiture électrique").encode("latin-1")

# Files ------------------------------------------------------------------------------------
FILE_CASES = {
    "empty_toml": ("v.toml", "", "is empty"),
    "empty_json": ("v.json", "", "is empty"),
    "empty_yaml": ("v.yaml", "   \n", "is empty"),
    "binary_toml": ("v.toml", BINARY, "not UTF-8"),
    "latin1_toml": ("v.toml", LATIN1, "not UTF-8"),
    "toml_syntax": ("v.toml", "mass_kg = = 3\n", "not valid TOML"),
    "json_syntax": ("v.json", '{"mass_kg": 1500,}', "not valid JSON"),
    "yaml_syntax": ("v.yaml", "mass_kg: [1500\nname: x\n", "not valid YAML"),
    "json_list": ("v.json", "[1, 2, 3]", "expected a table of keys and values, got a list"),
    "yaml_scalar": ("v.yaml", "just text\n", "expected a table of keys and values, got a str"),
    "toml_missing_keys": ("v.toml", 'name = "x"\nmass_kg = 1500\n', "missing keys"),
    "toml_unknown_key": ("v.toml", vehicle_toml() + "colour = 'red'\n", r"unknown keys \['colour'\]"),
    "wrong_suffix": ("v.txt", vehicle_toml(), "suffix must be"),
}
for _name, (_file, _data, _pattern) in FILE_CASES.items():
    def _run(tmp, file=_file, data=_data):
        return evopt.load_vehicle(write(tmp / file, data))
    CASES.append(Case("files", f"vehicle_{_name}", _run, Err(_pattern)))
    if _name in ("empty_toml", "binary_toml", "toml_syntax", "json_list", "wrong_suffix"):
        cmd("files", f"cli_vehicle_{_name}", Err(_pattern),
            lambda tmp, file=_file, data=_data: ["simulate", write(tmp / file, data), "wltc_3b"])


@api("files", "vehicle_directory", Err("is a directory"))
def _(tmp):
    (tmp / "car.toml").mkdir()
    return evopt.load_vehicle(tmp / "car.toml")


@api("files", "vehicle_missing_file", Err("does not exist"))
def _(tmp):
    return evopt.load_vehicle(tmp / "nope.toml")


TRIP_FILES = {
    "empty": (b"", "is empty"),
    "binary": (BINARY, "not a text CSV"),
    "utf16": (UTF16, "NUL bytes"),
    "latin1": ("time_s,speed_mps,note\n0,0,é\n1,1,é\n".encode("latin-1"), "not UTF-8"),
    "ragged": ("time_s,speed_mps\n0,0\n1,1,5,6\n2,2\n", "not a regular CSV|ragged"),
    "header_only": ("time_s,speed_mps\n", "at least 2 rows"),
    "no_speed": ("time_s,velocity\n0,0\n1,1\n", r"missing columns \['speed_mps'\]"),
}
for _name, (_data, _pattern) in TRIP_FILES.items():
    CASES.append(Case("files", f"trip_{_name}", lambda tmp, d=_data: evopt.load_cycle(write(tmp / "trip.csv", d)),
                      Err(_pattern)))
    cmd("files", f"cli_trip_{_name}", Err(_pattern), lambda tmp, d=_data: ["simulate", I3, write(tmp / "trip.csv", d)])
cmd("files", "cli_trip_directory", Err("is a directory"), lambda tmp: ["simulate", I3, str(tmp)])
cmd("files", "cli_schedule_vehicles_empty", Err("vehicles file .* is empty"),
    lambda tmp: schedule_argv(tmp, write(tmp / "v.csv", "")))
cmd("files", "cli_schedule_vehicles_binary", Err("vehicles file .* not a text CSV"),
    lambda tmp: schedule_argv(tmp, write(tmp / "v.csv", BINARY)))
cmd("files", "cli_schedule_vehicles_ragged", Err("vehicles file .* (ragged|not a regular CSV)"),
    lambda tmp: schedule_argv(tmp, write(tmp / "v.csv", "vehicle_id,arrival,departure,energy_kwh\n"
                                                         "a,2025-01-31 09:00,2025-01-31 10:00,3,9,9\n")))
cmd("files", "cli_schedule_vehicles_directory", Err("vehicles file .* is a directory"),
    lambda tmp: schedule_argv(tmp, str(tmp)))
cmd("files", "cli_schedule_series_empty", Err("series file .* is empty"),
    lambda tmp: schedule_argv(tmp, None, write(tmp / "s.csv", "")))
cmd("files", "cli_schedule_series_missing", Err("series file .* does not exist"),
    lambda tmp: schedule_argv(tmp, None, str(tmp / "nope.csv")))
cmd("files", "cli_schedule_series_one_column", Err("expected a time column"),
    lambda tmp: schedule_argv(tmp, None, write(tmp / "s.csv", "time\n2025-01-31 09:00\n")))
cmd("files", "cli_estimate_empty", Err("measurement file .* is empty"),
    lambda tmp: ["estimate", write(tmp / "m.csv", ""), "--vehicle", I3])
cmd("files", "cli_estimate_binary", Err("measurement file .* not a text CSV"),
    lambda tmp: ["estimate", write(tmp / "m.csv", BINARY), "--vehicle", I3])
cmd("files", "cli_predict_demand_directory", Err("demand table .* is a directory"),
    lambda tmp: ["predict", "--demand", str(tmp), "--kwh-per-km", "0.15"])
cmd("files", "cli_queue_vehicles_empty", Err("vehicles file .* is empty"),
    lambda tmp: ["queue", write(tmp / "v.csv", "")])
cmd("files", "cli_zoo_root_missing", Err("problem zoo folder .* does not exist"),
    lambda tmp: ["zoo", "list", "--root", str(tmp / "nope")])


# Time ---------------------------------------------------------------------------------------
@api("time", "arrival_unparseable", Err("arrival of vehicle 'v1' is 'tomorrow': not an ISO 8601 time"))
def _(tmp):
    return schedule(fleet(arrival=[str(T0), "tomorrow", str(T0)]))


@api("time", "departure_unparseable", Err("departure of vehicle 'v0' is '25:99'"))
def _(tmp):
    return schedule(fleet(departure=["25:99", str(T0 + pd.Timedelta("1h")), str(T0 + pd.Timedelta("1h"))]))


@api("time", "day_first_refused_without_option", Err("'13/01/2025 09:00': not an ISO 8601 .* dayfirst=True"))
def _(tmp):
    return schedule(fleet(1, arrival=["13/01/2025 09:00"], departure=["13/01/2025 10:00"]))


@api("time", "ambiguous_day_first_refused", Err("'01/02/2025 09:00': not an ISO 8601"))
def _(tmp):
    return schedule(fleet(1, arrival=["01/02/2025 09:00"], departure=["01/02/2025 10:00"]))


@api("time", "day_first_with_option", Ok(lambda r: (r.vehicles.status == "served").all()
                                         and r.vehicles.arrival.iloc[0] == pd.Timestamp("2025-01-31 09:00")))
def _(tmp):
    return schedule(fleet(1, arrival=["31/01/2025 09:00"], departure=["31/01/2025 10:00"]), dayfirst=True)


@api("time", "date_format_option", Ok(lambda r: r.vehicles.departure.iloc[0] == pd.Timestamp("2025-01-31 10:00")))
def _(tmp):
    return schedule(fleet(1, arrival=["01/31/2025 09:00"], departure=["01/31/2025 10:00"]), date_format="%m/%d/%Y %H:%M")


@api("time", "date_format_mismatch", Err("arrival of vehicle 'v0' is '2025-01-31 09:00': it does not match date_format '%d/%m/%Y'"))
def _(tmp):
    return schedule(fleet(1, arrival=["2025-01-31 09:00"], departure=["2025-01-31 10:00"]), date_format="%d/%m/%Y")


for _opt, _val, _pattern in [("resolution", "abc", "resolution = 'abc' is not a duration"),
                             ("resolution", "0min", "must be positive"),
                             ("resolution", "7min", "does not divide the day|not a multiple"),
                             ("horizon", "3 parsecs", "horizon = '3 parsecs' is not a duration"),
                             ("restart", "", "restart = '' is not a duration"),
                             ("restart", "90s", "restart = '90s' must be a positive multiple of the resolution")]:
    CASES.append(Case("time", f"{_opt}_{_val or 'empty'}".replace(" ", "_"),
                      lambda tmp, o=_opt, v=_val: schedule(**{o: v, "policy": "mpc" if o != "resolution" else "single"}),
                      Err(_pattern)))
    cmd("time", f"cli_{_opt}_{_val or 'empty'}".replace(" ", "_"), Err(_pattern),
        lambda tmp, o=_opt, v=_val: schedule_argv(tmp) + ["--policy", "mpc", f"--{o}", v])


@api("time", "deadline_unparseable", Err("deadline of vehicle 'v0' is 'soon'"))
def _(tmp):
    return schedule(fleet(1, label=[True], deadline=["soon"]))


@api("time", "aware_series_naive_vehicles", Err("time zone"))
def _(tmp):
    return schedule(ser=series(start=T0.tz_localize("Europe/Amsterdam")))


@api("time", "naive_series_aware_vehicles", Err("time zone"))
def _(tmp):
    v = fleet()
    return schedule(v.assign(arrival=v.arrival.dt.tz_localize("UTC"), departure=v.departure.dt.tz_localize("UTC")))


@api("time", "mixed_aware_and_naive_in_one_column", Err("mixes times with and without a time zone"))
def _(tmp):
    return schedule(fleet(2, arrival=["2025-01-31 09:00+01:00", "2025-01-31 09:10"]))


def _dst_day():
    # 2025-03-30 in Amsterdam: 02:00 CET becomes 03:00 CEST; the log's offsets change within the column
    start = pd.Timestamp("2025-03-30 00:00", tz="Europe/Amsterdam")
    ser = series(steps=23 * 12, start=start)
    v = pd.DataFrame({"vehicle_id": ["night", "morning"],
                      "arrival": ["2025-03-30 01:30+01:00", "2025-03-30 08:00+02:00"],
                      "departure": ["2025-03-30 04:00+02:00", "2025-03-30 09:00+02:00"],
                      "energy_kwh": [8.0, 5.0]})
    return v, ser


@api("time", "dst_day_offsets_change_converted", Ok(lambda r: (r.vehicles.status == "served").all()
                                                     and len(r.power) == 23 * 12
                                                     and str(r.vehicles.arrival.dt.tz) == "Europe/Amsterdam"))
def _(tmp):
    v, ser = _dst_day()
    return schedule(v, ser, resolution="5min")


cmd("time", "cli_dst_day_offsets_change", Ok(), lambda tmp: schedule_argv(
    tmp, csv(tmp, "v.csv", _dst_day()[0]), csv(tmp, "s.csv", _dst_day()[1], index=True), "--resolution", "5min"))


@api("time", "gap_in_price_series_refused", Err("gap of 0 days 00:10:00 .* refused, not forward-filled"))
def _(tmp):
    return schedule(ser=series().drop(index=T0 + pd.Timedelta("60min")))


cmd("time", "cli_gap_in_price_series", Err("gap of"), lambda tmp: schedule_argv(
    tmp, None, series().drop(index=T0 + pd.Timedelta("60min"))))


@api("time", "end_beyond_series", Err("end = .* is after the series' end"))
def _(tmp):
    return schedule(end=T0 + pd.Timedelta("5h"))


@api("time", "start_before_series", Err("start = .* is before the series' first time"))
def _(tmp):
    return schedule(start=T0 - pd.Timedelta("1h"))


@api("time", "start_unparseable", Err("start = 'noon' is not a time"))
def _(tmp):
    return schedule(start="noon")


@api("time", "series_index_not_times", Err("DatetimeIndex"))
def _(tmp):
    return schedule(ser=series().reset_index(drop=True))


@api("time", "series_decreasing", Err("timestamps do not increase at row"))
def _(tmp):
    s = series()
    return schedule(ser=s.iloc[[0, 2, 1] + list(range(3, len(s)))])


@api("time", "series_duplicate_timestamp", Err("duplicate timestamp"))
def _(tmp):
    s = series()
    return schedule(ser=pd.concat([s.iloc[:2], s.iloc[1:]]))


cmd("time", "cli_series_time_unparseable", Err("series file .* column 'time' of row 2 is 'half past nine'"),
    lambda tmp: schedule_argv(tmp, None, write(tmp / "s.csv", "time,price_per_kwh,load_kw,pv_kw\n"
                                                              "2025-01-31 09:00,0.1,0,0\n2025-01-31 09:05,0.1,0,0\n"
                                                              "half past nine,0.1,0,0\n")))
cmd("time", "cli_dayfirst_option", Ok(), lambda tmp: schedule_argv(
    tmp, fleet(1, arrival=["31/01/2025 09:00"], departure=["31/01/2025 10:00"]),
    series().set_axis(series().index.strftime("%d/%m/%Y %H:%M")), "--dayfirst"))


# Units --------------------------------------------------------------------------------------
@api("units", "trip_kph_named_mps", Err(r"'speed_mps' is .* x the top speed of bmw-i3-120ah .* is the speed in km/h"))
def _(tmp):
    t = evopt.load_cycle("wltc_3b")
    return evopt.simulate(I3, t.assign(speed_mps=t.speed_mps * 3.6))


cmd("units", "cli_trip_kph_named_mps", Err("is the speed in km/h"),
    lambda tmp: ["simulate", I3, wltc_trip(tmp, speed_mps=lambda t: t.speed_mps * 3.6)])


@api("units", "trip_faster_than_any_vehicle", Err("'speed_mps' is above 150 m/s"))
def _(tmp):
    return evopt.as_trip(pd.DataFrame({"time_s": [0.0, 100.0, 200.0], "speed_mps": [0.0, 200.0, 200.0]}))


VEHICLE_UNIT_CASES = {
    "motor_125_w": ({"motor_max_power_w": 125.0}, "motor_max_power_w = 125 .* is it kW\\? write motor_max_power_kw = 125"),
    "motor_125_mw": ({"motor_max_power_w": None, "motor_max_power_kw": 125000.0},
                     "motor_max_power_w = 1.25e\\+08 .* is it W given as kW"),
    "both_kw_and_w": ({"motor_max_power_kw": 125.0}, "motor_max_power_kw and motor_max_power_w|motor_max_power_w and "
                      "motor_max_power_kw"),
    "bool_mass": ({"mass_kg": True}, "mass_kg = True must be a finite number \\(a bool is not a number\\)"),
    "string_mass": ({"mass_kg": "1500"}, "mass_kg = '1500' must be a finite number"),
    "inf_mass": ({"mass_kg": float("inf")}, "mass_kg = inf must be a finite number"),
    "nan_drag": ({"drag_coef": float("nan")}, "drag_coef = nan must be a finite number"),
    "wheel_radius_mm": ({"wheel_radius_m": 350.0}, "wheel_radius_m = 350 .* is it mm\\? write wheel_radius_m = 0.35"),
    "top_speed_kph_as_mps": ({"top_speed_mps": 150.0}, "top_speed_mps = 150 .* is it km/h\\? write top_speed_kph = 150"),
    "battery_kwh_as_j": ({"battery_usable_j": 42.2}, "battery_usable_j = 42.2 .* is it kWh"),
    "kerb_and_test_mass": ({"kerb_mass_kg": 1300.0}, "kerb_mass_kg and mass_kg both give the mass"),
    "efficiency_above_1": ({"eta_motor": 1.5}, "eta_motor = 1.5 must be an efficiency"),
    "sigma_below_1": ({"sigma": 0.9}, "sigma = 0.9 must be in \\[1, 3\\)"),
    "bool_kw_key": ({"motor_max_power_w": None, "motor_max_power_kw": True}, "motor_max_power_kw = True must be a number"),
}
for _name, (_changes, _pattern) in VEHICLE_UNIT_CASES.items():
    CASES.append(Case("units", f"vehicle_{_name}",
                      lambda tmp, c=_changes: evopt.load_vehicle(write(tmp / "car.toml", vehicle_toml(**c))),
                      Err(_pattern)))
cmd("units", "cli_vehicle_motor_125_w", Err("is it kW"),
    lambda tmp: ["simulate", write(tmp / "car.toml", vehicle_toml(motor_max_power_w=125.0)), "wltc_3b"])


@api("units", "numpy_scalars_in_a_vehicle", Ok(lambda r: r.energy_kwh > 0 and isinstance(r.vehicle.mass_kg, float)))
def _(tmp):
    veh = evopt.load_vehicle(I3).replace(mass_kg=np.float32(1440.0), gear_ratio=np.int64(10), sigma=np.float64(1.05))
    return evopt.simulate(veh, "udds")


@api("units", "numpy_scalars_in_a_station", Ok(lambda r: (r.vehicles.status == "served").all()))
def _(tmp):
    station = Station(slots=np.int64(10), slot_kw=np.float32(7.0), capacity_kw=np.float64(50.0),
                      storage=Storage(np.int32(40), np.float32(10.0)))
    return schedule(station=station, vehicles=fleet(energy_kwh=np.array([1.0, 2.0, 3.0], dtype=np.float32)))


@api("units", "numpy_scalar_queue_capacity", Ok(lambda r: r.summary["served"] == 3))
def _(tmp):
    return evopt.run_queue(np.float32(21.0), fleet(max_kw=7.0))


for _field, _value, _pattern in [("slots", 2.5, "slots = 2.5 must be an integer"),
                                 ("slot_kw", True, "slot_kw = True must be a finite number \\(a bool"),
                                 ("slot_kw", float("inf"), "slot_kw = inf must be a finite number"),
                                 ("slot_kw", "7", "slot_kw = '7' must be a finite number"),
                                 ("capacity_kw", -5.0, "capacity_kw = -5.0 must be > 0"),
                                 ("grid_import_kw", np.nan, "grid_import_kw = nan must be a finite number")]:
    CASES.append(Case("units", f"station_{_field}_{_value}",
                      lambda tmp, f=_field, v=_value: Station(**{"slots": 2, "slot_kw": 7.0, f: v}), Err(_pattern)))


@api("units", "bool_energy", Err("energy_kwh of vehicle 'v1' is True"))
def _(tmp):
    return schedule(fleet(energy_kwh=[1.0, True, 2.0]))


@api("units", "bool_price", Err("'price_per_kwh' is a boolean"))
def _(tmp):
    s = series().astype(object)
    s.iloc[3, 0] = True
    return schedule(ser=s)


@api("units", "string_energy", Err("energy_kwh of vehicle 'v2' is 'lots'"))
def _(tmp):
    return schedule(fleet(energy_kwh=[1.0, 2.0, "lots"]))


cmd("units", "cli_negative_range", Err("range_km of vehicle 'ev0' is -5.0"),
    lambda tmp: ["predict", "--range-km", "-5", "--kwh-per-km", "0.15"])
cmd("units", "cli_zero_consumption", Err("kwh_per_km = 0.0 must be a positive number"),
    lambda tmp: ["predict", "--range-km", "100", "--kwh-per-km", "0"])
cmd("units", "cli_range_not_a_number", Err("argument --range-km: invalid float value: 'far'"),
    lambda tmp: ["predict", "--range-km", "far"])
cmd("units", "cli_predict_readme_form", Ok(), lambda tmp: ["predict", "--range-km", "100", "--kwh-per-km", "0.1275"])


# Fleets ---------------------------------------------------------------------------------------
def _empty():
    return pd.DataFrame(columns=["vehicle_id", "arrival", "departure", "energy_kwh"])


@api("fleets", "empty_fleet_schedule", Ok(lambda r: len(r.vehicles) == 0 and r.costs["ev"] == 0.0
                                           and r.cost == pytest.approx(r.costs["load"] + r.costs["pv"])))
def _(tmp):
    return schedule(_empty())


@api("fleets", "empty_fleet_uncontrolled", Ok(lambda r: len(r.vehicles) == 0 and r.power.ev_kw.sum() == 0))
def _(tmp):
    return uncontrolled_day(STATION, _empty(), series())


@api("fleets", "empty_fleet_queue", Ok(lambda r: r.summary["vehicles"] == 0 and r.summary["energy_owed_kwh"] == 0))
def _(tmp):
    return evopt.run_queue(STATION, _empty())


cmd("fleets", "cli_empty_fleet_schedule", Ok(), lambda tmp: schedule_argv(
    tmp, write(tmp / "v.csv", "vehicle_id,arrival,departure,energy_kwh\n")))
cmd("fleets", "cli_empty_fleet_queue", Ok(), lambda tmp: ["queue", write(tmp / "v.csv",
                                                                        "vehicle_id,arrival,departure,energy_kwh\n")])


@api("fleets", "nan_vehicle_id", Err("vehicle_id is missing at row 1"))
def _(tmp):
    return schedule(fleet().assign(vehicle_id=["a", np.nan, "c"]))


@api("fleets", "blank_vehicle_id", Err("vehicle_id is missing at row 2"))
def _(tmp):
    return schedule(fleet().assign(vehicle_id=["a", "b", "  "]))


cmd("fleets", "cli_nan_vehicle_id", Err("vehicle_id is missing at row 0"), lambda tmp: schedule_argv(
    tmp, write(tmp / "v.csv", "vehicle_id,arrival,departure,energy_kwh\n,2025-01-31 09:00,2025-01-31 10:00,3\n")))


@api("fleets", "duplicate_vehicle_id", Err("duplicate vehicle_id 'a'"))
def _(tmp):
    return schedule(fleet().assign(vehicle_id=["a", "b", "a"]))


@api("fleets", "numeric_vehicle_ids_kept_as_text", Ok(lambda r: list(r.vehicles.vehicle_id) == ["1", "2", "3"]))
def _(tmp):
    return schedule(fleet().assign(vehicle_id=[1.0, 2.0, 3.0]))


for _label in ("no", "False", "0", "n", "FALSE", "", "false", 0, False):
    CASES.append(Case("fleets", f"label_{_label!r}_is_false",
                      lambda tmp, lab=_label: prepare_day(STATION, fleet(1, label=[lab]), series()),
                      Ok(lambda d: not bool(d.vehicles.label.iloc[0]))))
for _label in ("yes", "True", "1", "Y", 1, True):
    CASES.append(Case("fleets", f"label_{_label!r}_is_true",
                      lambda tmp, lab=_label: prepare_day(STATION, fleet(1, label=[lab]), series()),
                      Ok(lambda d: bool(d.vehicles.label.iloc[0]))))
for _label in ("maybe", "nein", 2):
    CASES.append(Case("fleets", f"label_{_label!r}_is_an_error",
                      lambda tmp, lab=_label: prepare_day(STATION, fleet(1, label=[lab]), series()),
                      Err(f"label of vehicle 'v0' is {_label!r}: not a boolean")))


def _served_as_without(extra_energy: float):
    base = fleet(6)
    with_it = pd.concat([base, fleet(1, energy_kwh=[extra_energy]).assign(vehicle_id="absurd")], ignore_index=True)
    station = Station(slots=10, slot_kw=7.0)
    a = schedule(base, station=station).vehicles.set_index("vehicle_id")
    b = schedule(with_it, station=station).vehicles.set_index("vehicle_id")
    return a, b


@api("fleets", "absurd_energy_rejected_others_untouched",
     Ok(lambda ab: ab[1].loc["absurd", "status"] == "rejected" and "more than any EV battery" in ab[1].loc["absurd", "reason"]
        and np.allclose(ab[0].delivered_kwh, ab[1].delivered_kwh.drop("absurd"), atol=1e-9)))
def _(tmp):
    return _served_as_without(1e8)


@api("fleets", "undeliverable_energy_short_others_untouched",
     Ok(lambda ab: ab[1].loc["absurd", "status"] == "partly served"
        and "dwell x power below demand" in ab[1].loc["absurd", "reason"]
        and ab[1].loc["absurd", "delivered_kwh"] == pytest.approx(7.0, abs=1e-6)
        and np.allclose(ab[0].delivered_kwh, ab[1].delivered_kwh.drop("absurd"), atol=1e-6)))
def _(tmp):
    return _served_as_without(900.0)


@api("fleets", "departure_after_series_end", Err("departure .* of vehicle 'late' is after the end of the day .*past_end='carry' or 'cut'"))
def _(tmp):
    return schedule(pd.concat([fleet(), fleet(1).assign(vehicle_id="late", departure=T0 + pd.Timedelta("6h"))]))


@api("fleets", "departure_after_series_end_cut", Ok(lambda r: r.vehicles.set_index("vehicle_id").loc["late", "status"] ==
                                                   "partly served" and "departs after the day's end" in
                                                   r.vehicles.set_index("vehicle_id").loc["late", "reason"]))
def _(tmp):
    late = fleet(1).assign(vehicle_id="late", arrival=T0 + pd.Timedelta("170min"), departure=T0 + pd.Timedelta("6h"),
                           energy_kwh=20.0)
    return schedule(pd.concat([fleet(), late]), past_end="cut")


cmd("fleets", "cli_departure_after_series_end", Err("vehicle 'late' is after the end of the day"), lambda tmp: schedule_argv(
    tmp, pd.concat([fleet(), fleet(1).assign(vehicle_id="late", departure=T0 + pd.Timedelta("6h"))])))
cmd("fleets", "cli_departure_after_series_end_cut", Ok(), lambda tmp: schedule_argv(
    tmp, pd.concat([fleet(), fleet(1).assign(vehicle_id="late", departure=T0 + pd.Timedelta("6h"))]), None,
    "--past-end", "cut"))

for _name, _change, _pattern in [
        ("arrival_before_series", lambda v: v.assign(arrival=[T0 - pd.Timedelta("1h"), T0, T0]),
         "arrival .* of vehicle 'v0' is before the start of the day"),
        ("departure_before_arrival", lambda v: v.assign(departure=v.arrival - pd.Timedelta("1min")),
         "departure .* is not after arrival .* for vehicle 'v0'"),
        ("negative_energy", lambda v: v.assign(energy_kwh=[1.0, -1.0, 1.0]), "energy_kwh of vehicle 'v1' is -1.0"),
        ("nan_energy", lambda v: v.assign(energy_kwh=[1.0, 1.0, np.nan]), "energy_kwh of vehicle 'v2' is nan"),
        ("zero_max_kw", lambda v: v.assign(max_kw=[7.0, 0.0, 7.0]), "max_kw of vehicle 'v1' is 0.0; it must be a number > 0"),
        ("negative_v2g_floor", lambda v: v.assign(v2g_kwh=[0.0, 0.0, -2.0]), "v2g_kwh of vehicle 'v2' is -2.0"),
        ("missing_column", lambda v: v.drop(columns="departure"), r"missing columns \['departure'\]"),
        ("deadline_after_departure", lambda v: v.assign(label=True, deadline=v.departure + pd.Timedelta("1min")),
         "deadline .* of vehicle 'v0' is not within"),
        ("arrival_missing", lambda v: v.assign(arrival=[T0, None, T0]), "arrival of vehicle 'v1' is missing")]:
    CASES.append(Case("fleets", _name, lambda tmp, c=_change: schedule(c(fleet())), Err(_pattern)))


@api("fleets", "vehicles_not_a_table", Err("vehicles: expected a DataFrame, got list"))
def _(tmp):
    return schedule_day(STATION, [{"vehicle_id": "a"}], series())


@api("fleets", "queue_vehicles_without_a_charger", Err("max_kw of vehicle 'v0' is missing and no station gives slot_kw"))
def _(tmp):
    return evopt.run_queue(50.0, fleet())


# Trips ----------------------------------------------------------------------------------------
STILL = pd.DataFrame({"time_s": np.arange(0.0, 120.0), "speed_mps": 0.0})


@api("trips", "no_motion_simulated", Ok(lambda r: r.distance_m == 0 and np.isnan(r.kwh_per_km) and r.energy_kwh > 0))
def _(tmp):
    return evopt.simulate(I3, STILL)


cmd("trips", "cli_no_motion_json_is_strict", Ok(), lambda tmp: ["simulate", I3, csv(tmp, "still.csv", STILL), "--json"])


@api("trips", "no_motion_estimation", Err(r"barely moves \(0 of 120 samples"))
def _(tmp):
    return evopt.estimate_road_load(evopt.synthesize_measurements(I3, STILL, seed=0), I3)


cmd("trips", "cli_no_motion_estimation", Err(r"still.csv: measurements: the vehicle barely moves"), lambda tmp: [
    "estimate", csv(tmp, "still.csv", evopt.synthesize_measurements(I3, STILL, seed=0).table), "--vehicle", I3])

GPS = pd.DataFrame({"time_s": np.arange(0.0, 60.0), "lat": 48.15 + np.arange(60) * 1e-4, "lon": 11.57 + np.zeros(60),
                    "altitude_m": 520.0 + np.arange(60) * 0.1})
for _name, _col, _change, _pattern in [
        ("gps_longitude_out_of_range", "lon", lambda x: np.where(np.arange(60) == 7, 200.0, x),
         "column 'lon' is outside \\[-180, 180\\] degrees at row 7"),
        ("gps_latitude_out_of_range", "lat", lambda x: np.where(np.arange(60) == 9, 95.0, x),
         "column 'lat' is outside \\[-90, 90\\] degrees at row 9"),
        ("gps_jump", "lat", lambda x: np.where(np.arange(60) == 30, x + 0.5, x),
         "GPS fix at row 30 \\(columns 'lat', 'lon'\\) jumps"),
        ("gps_altitude_spike", "altitude_m", lambda x: np.where(np.arange(60) == 40, x + 800.0, x),
         "column 'altitude_m' jumps \\+800 m at row 40"),
        ("gps_nan", "lon", lambda x: np.where(np.arange(60) == 3, np.nan, x), "column 'lon' is NaN .* at row 3")]:
    CASES.append(Case("trips", _name, lambda tmp, c=_col, f=_change: evopt.trip_from_gps(GPS.assign(**{c: f(GPS[c])})),
                      Err(_pattern)))
cmd("trips", "cli_gps_jump", Err("GPS fix at row 30"), lambda tmp: [
    "simulate", I3, csv(tmp, "gps.csv", GPS.assign(lat=np.where(np.arange(60) == 30, GPS.lat + 0.5, GPS.lat)))])

_W = evopt.load_cycle("wltc_3b").iloc[:300]
for _name, _change, _pattern in [
        ("altitude_spike", lambda t: t.drop(columns="grade").assign(
            altitude_m=np.where(np.arange(300) == 200, 1500.0, 500.0)), "column 'altitude_m' jumps \\+1000 m at row 200"),
        ("negative_speed", lambda t: t.assign(speed_mps=np.where(np.arange(300) == 50, -1.0, t.speed_mps)),
         "column 'speed_mps' is negative at row 50"),
        ("time_not_increasing", lambda t: t.assign(time_s=np.where(np.arange(300) == 80, 78.0, t.time_s)),
         "column 'time_s' does not increase at row 80"),
        ("nan_speed", lambda t: t.assign(speed_mps=np.where(np.arange(300) == 12, np.nan, t.speed_mps)),
         "column 'speed_mps' is NaN, infinite or not a number at row 12"),
        ("text_speed", lambda t: t.assign(speed_mps=t.speed_mps.astype(object).where(np.arange(300) != 5, "fast")),
         "column 'speed_mps' is NaN, infinite or not a number at row 5"),
        ("one_row", lambda t: t.iloc[:1], "at least 2 rows"),
        ("grade_above_100_percent", lambda t: t.assign(grade=np.where(np.arange(300) == 33, 1.5, 0.0)),
         "column 'grade' is steeper than 100 % .* at row 33"),
        ("acceleration_above_2g", lambda t: t.assign(speed_mps=np.where(np.arange(300) == 100, 40.0, t.speed_mps)),
         "implausible acceleration .* between rows 99 and 100")]:
    CASES.append(Case("trips", _name, lambda tmp, c=_change: evopt.simulate(I3, c(_W.copy())), Err(_pattern)))


@api("trips", "vehicle_too_heavy_to_move", Err("cannot follow the trip: it drives 0.0 m"))
def _(tmp):
    heavy = evopt.load_vehicle(I3).replace(mass_kg=60000.0, motor_max_torque_nm=20.0, motor_max_power_w=2000.0)
    return evopt.simulate(heavy, pd.DataFrame({"time_s": [0.0, 60.0, 120.0], "speed_mps": [0.0, 10.0, 10.0],
                                               "grade": 0.3}))


@api("trips", "reversed_wheel_speed", Err("wheel radius negative .* is wheel_speed_radps reversed"))
def _(tmp):
    m = evopt.synthesize_measurements(I3, "wltc_3b", seed=2)
    m.table["wheel_speed_radps"] *= -1
    return evopt.estimate_road_load(m, I3)


cmd("trips", "cli_reversed_wheel_speed", Err("is wheel_speed_radps reversed"), lambda tmp: [
    "estimate", measurements(tmp, lambda t: t.assign(wheel_speed_radps=-t.wheel_speed_radps)), "--vehicle", I3])


@api("trips", "wheel_speed_in_rpm", Err("wheel radius implausible .* is wheel speed in rpm"))
def _(tmp):
    m = evopt.synthesize_measurements(I3, "wltc_3b", seed=2)
    m.table["wheel_speed_radps"] *= 60 / (2 * np.pi)
    return evopt.estimate_road_load(m, I3)


@api("trips", "wrong_vehicles_trip_flagged", Ok(lambda est: "implausible: sigma" in est.flags.get("sigma", "")))
def _(tmp):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return evopt.estimate_road_load(evopt.synthesize_measurements("tesla-model3-lr-awd", "wltc_3b", seed=1), I3)


cmd("trips", "cli_measurements_without_power", Err(r"missing sensor columns \['power_w'\]"), lambda tmp: [
    "estimate", measurements(tmp, lambda t: t.drop(columns="power_w")), "--vehicle", I3])
cmd("trips", "cli_measurements_nan_power", Err("column 'power_w' is NaN or not a number at row 17"), lambda tmp: [
    "estimate", measurements(tmp, lambda t: t.assign(power_w=t.power_w.where(t.index != 17))), "--vehicle", I3])


# Outputs ----------------------------------------------------------------------------------------
cmd("outputs", "out_folder_missing", Err("--out .* folder .* does not exist"),
    lambda tmp: ["simulate", I3, "udds", "--out", str(tmp / "no" / "such" / "steps.csv")])
cmd("outputs", "out_is_a_directory", Err("--out .* is an existing directory"),
    lambda tmp: ["simulate", I3, "udds", "--out", str(tmp)])
cmd("outputs", "out_overwrites_the_trip", Err("--out .* would overwrite the input"),
    lambda tmp: ["simulate", I3, wltc_trip(tmp), "--out", str(tmp / "trip.csv")])
cmd("outputs", "plot_unwritable", Err("--plot .* cannot be written|folder .* does not exist"),
    lambda tmp: ["simulate", I3, "udds", "--plot", "/proc/evopt-test.png"])
cmd("outputs", "synthesize_out_directory", Err("--out .* is an existing directory"),
    lambda tmp: ["synthesize", I3, "udds", "--out", str(tmp)])
cmd("outputs", "predict_out_overwrites_demand", Err("would overwrite the input"), lambda tmp: [
    "predict", "--demand", csv(tmp, "d.csv", pd.DataFrame({"vehicle_id": ["a"], "range_km": [50.0]})),
    "--kwh-per-km", "0.15", "--out", str(tmp / "d.csv")])
cmd("outputs", "day_plots_is_a_file", Err("--plots .* is an existing file"),
    lambda tmp: ["day", "--plots", write(tmp / "figs", "not a folder")])
cmd("outputs", "day_out_unwritable", Err("--out .* cannot be written|does not exist"),
    lambda tmp: ["day", "--out", "/proc/evopt-table.csv"])
cmd("outputs", "schedule_out_dir_is_a_file", Err("--out-dir .* is an existing file"),
    lambda tmp: schedule_argv(tmp) + ["--out-dir", write(tmp / "out", "x")])
cmd("outputs", "schedule_out_dir_overwrites_input", Err("--out-dir .* would overwrite the input"),
    lambda tmp: schedule_argv(tmp) + ["--out-dir", str(tmp)])
cmd("outputs", "queue_out_unwritable", Err("--out .* cannot be written|does not exist"),
    lambda tmp: ["queue", "thesis", "--out", "/proc/evopt-queue.csv"])
cmd("outputs", "queue_plot_directory", Err("--plot .* is an existing directory"),
    lambda tmp: ["queue", "thesis", "--plot", str(tmp)])


# Solvers ------------------------------------------------------------------------------------------
@api("solvers", "unknown_lp_solver", Err("unknown solver 'FOO': installed solvers are"))
def _(tmp):
    return schedule(solver="FOO")


cmd("solvers", "cli_unknown_lp_solver", Err("unknown solver 'FOO'"), lambda tmp: schedule_argv(tmp) + ["--solver", "FOO"])
cmd("solvers", "cli_unknown_day_solver", Err("unknown solver 'GLPK_X'"), lambda tmp: ["day", "--solver", "GLPK_X"])
cmd("solvers", "cli_unknown_lsq_solver", Err("unknown solver 'NOPE'"),
    lambda tmp: ["estimate", measurements(tmp), "--vehicle", I3, "--solver", "NOPE"])


@api("solvers", "unknown_lsq_solver", Err("unknown solver 'NOPE'"))
def _(tmp):
    return evopt.estimate_road_load(evopt.synthesize_measurements(I3, "udds", seed=0), I3, solver="NOPE")


@api("solvers", "solver_exception_is_a_failed_try", Ok(lambda r: r.cost == pytest.approx(schedule().cost, rel=1e-6)
                                                       and "HIGHS: ValueError" in r.solves.fallback_from.iloc[0]))
def _(tmp):
    return schedule(solver_options={"not_an_option": 3})


@api("solvers", "time_limit_holds_with_fallback", Err("time limit of 1e-09 s is spent", evopt.SolverError))
def _(tmp):
    return schedule(solver_options={"time_limit": 1e-9})


@api("solvers", "time_limit_must_be_positive", Err("time_limit = -1 must be a number of seconds > 0"))
def _(tmp):
    return schedule(solver_options={"time_limit": -1})


@api("solvers", "solver_options_not_a_dict", Err("solver_options must be a dict"))
def _(tmp):
    return schedule(solver_options="fast")


@api("solvers", "grid_limit_below_fixed_load", Err("grid_import_kw = 10 is below what the site must import at .* "
                                                  "load 20 kW - PV 5 kW - storage 0 kW = 15 kW"))
def _(tmp):
    return schedule(station=Station(slots=10, slot_kw=7.0, grid_import_kw=10.0))


# The runner -----------------------------------------------------------------------------------------
def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("case", CASES, ids=[f"{c.family}-{c.name}" for c in CASES])
def test_case(case: Case, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if case.cli:
        argv = case.run(tmp_path)
        try:
            rc, out, err = run_cli(argv, capsys)
        except SystemExit as exc:  # argparse's own exit
            rc, (out, err) = int(exc.code or 0), capsys.readouterr()
        assert "Traceback" not in err, err
        if isinstance(case.expect, Err):
            lines = [line for line in err.splitlines() if line.strip()]
            assert rc == 2, f"exit {rc}, stderr {err!r}"
            assert len(lines) == 1, f"expected one line on stderr, got {lines}"
            assert re.search(case.expect.pattern, lines[0]), lines[0]
        else:
            assert rc == 0, f"exit {rc}, stderr {err!r}"
            if "--json" in argv:
                json.loads(out, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
        return
    if isinstance(case.expect, Err):
        with pytest.raises(case.expect.kind, match=case.expect.pattern):
            case.run(tmp_path)
    else:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = case.run(tmp_path)
        assert case.expect.check(result), f"{case.name}: the check on the result failed"


def test_the_corpus_is_large_and_covers_every_family():
    families = pd.Series([c.family for c in CASES]).value_counts()
    assert len(CASES) >= 150, len(CASES)
    for family in ("files", "time", "units", "fleets", "trips", "outputs", "solvers"):
        assert families.get(family, 0) >= 5, (family, families.get(family, 0))


def test_bad_outputs_are_refused_before_the_work(tmp_path, capsys):
    start = time.perf_counter()
    rc, _, err = run_cli(["day", "--plots", write(tmp_path / "f", "x")], capsys)
    assert rc == 2 and time.perf_counter() - start < 2.0, err  # the day itself takes about 10 s


def test_cli_solver_fallback_is_reported(tmp_path, capsys, monkeypatch):
    import cvxpy as cp

    real = cp.Problem.solve

    def highs_breaks(self, *args, solver=None, **kwargs):
        if solver == "HIGHS":
            raise RuntimeError("simulated solver crash")
        return real(self, *args, solver=solver, **kwargs)

    monkeypatch.setattr(cp.Problem, "solve", highs_breaks)
    # the LP asked for (this plain offline day would otherwise be solved as a min-cost flow)
    rc, out, err = run_cli(schedule_argv(tmp_path, None, None, "--solver", "HIGHS"), capsys)
    assert rc == 0, err
    assert "note: solver fallback" in out and "HIGHS: RuntimeError: simulated solver crash" in out


def test_lsq_solver_exception_falls_back(monkeypatch):
    import cvxpy as cp

    real = cp.Problem.solve

    def clarabel_breaks(self, *args, solver=None, **kwargs):
        if solver == "CLARABEL":
            raise ZeroDivisionError("simulated")
        return real(self, *args, solver=solver, **kwargs)

    m = evopt.synthesize_measurements(I3, "udds", seed=0)
    ref = evopt.estimate_road_load(m, I3)
    monkeypatch.setattr(cp.Problem, "solve", clarabel_breaks)
    est = evopt.estimate_road_load(m, I3)
    assert "fallback from CLARABEL" in est.solver
    np.testing.assert_allclose(est.estimates, ref.estimates, rtol=1e-6)


# Signals (the real console script) -------------------------------------------------------------------
def _script() -> list[str]:
    return [sys.executable, "-c", "import sys; from evopt.cli import main; sys.exit(main())"]


@pytest.mark.parametrize("delay_s", [0.0, 2.0])
def test_ctrl_c_ends_with_one_line_and_exit_130(delay_s):
    # wait until evopt is imported and main() runs (a slow machine must not interrupt the import): "ready"
    # is written from inside main, as it builds its parser (written before the call, a signal between
    # the two bytecodes came before main and gave Python's own traceback: seen in a full-suite run)
    script = ("import sys; import evopt.cli as cli; parser = cli.build_parser; "
              "cli.build_parser = lambda: (sys.stderr.write('ready\\n'), sys.stderr.flush(), parser())[2]; "
              "sys.exit(cli.main())")
    proc = subprocess.Popen([sys.executable, "-c", script, "day"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stderr.readline().strip() == "ready"
    # at once (while the command line is read: the failure of one run in ten) and inside the day's work
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == ["evopt: interrupted"], err


@pytest.mark.parametrize("argv", [["vehicles"], ["validate", "--json"]])
def test_a_closed_pipe_ends_quietly(argv):
    read, write_end = os.pipe()
    os.close(read)  # the reader has gone (evopt ... | head)
    proc = subprocess.run(_script() + argv, stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120)
    os.close(write_end)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr


def test_debug_shows_the_traceback(tmp_path):
    proc = subprocess.run(_script() + ["--debug", "simulate", I3, str(tmp_path / "nope.csv")], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 1 and "Traceback" in proc.stderr and "InputError" in proc.stderr


def test_strict_json_everywhere(tmp_path, capsys):
    # NaN kWh/km of a trip that does not move must be null, and every --json parses strictly
    path = csv(tmp_path, "still.csv", STILL)
    for argv in (["simulate", I3, path, "--json"], ["validate", "--json"],
                 ["predict", "--range-km", "100", "--kwh-per-km", "0.15", "--json"]):
        rc, out, err = run_cli(argv, capsys)
        assert rc == 0, err
        json.loads(out, parse_constant=lambda c: pytest.fail(f"{argv}: non-strict JSON constant {c}"))
    rc, out, _ = run_cli(["simulate", I3, path, "--json"], capsys)
    assert json.loads(out)["result"]["kwh_per_km"] is None
