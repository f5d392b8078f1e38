"""Scenario files: a station day described in TOML, run by ``evopt schedule scenario.toml``.

```toml
[station]                      # slots and slot_kw, or port groups
capacity_kw = 40.0
grid_import_kw = 200.0         # optional
[[station.ports]]
name = "l2"
count = 10
kw = 6.6
[station.storage]              # optional: evopt.Storage's fields
energy_kwh = 50.0
power_kw = 20.0

[tariff]                       # a series file, or a time-of-use table
tou = [[0, 7, 0.369], [7, 14, 0.481], [14, 21, 0.725], [21, 24, 0.369]]   # [start hour, end hour, price/kWh]
# file = "prices.csv"          # time, price_per_kwh [, load_kw, pv_kw]
currency = "USD"               # optional: ISO 4217, shown with every cost

[load]                         # optional: file = "load.csv" (time, load_kw)
[pv]                           # optional: file = "pv.csv" (time, pv_kw)

[fleet]
file = "vehicles.csv"          # evopt's vehicles table, or a session log read by a reader:
# reader = "acn"; log = "sessions.json.gz"  (or reader = "dundee", site = "...")

[day]
start = "2021-07-22T00:00"     # local time in zone
end = "2021-07-23T12:00"
zone = "America/Los_Angeles"   # optional
resolution = "5min"

[policy]                       # optional: name = "mpc" | "offline" | "thesis" | "uncontrolled"
name = "mpc"
horizon = "3h"
restart = "30min"
admit = "auto"
v2g = false
past_end = "cut"
```

Relative paths are relative to the scenario file. An error names the file and the key.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..checks import check_flag, read_csv
from ..errors import InputError
from .model import PortGroup, Station, Storage

def _field_docs(cls: type) -> dict[str, str]:
    """A dataclass's fields with the first sentence of each one's docstring entry (numpy style)."""
    import re

    doc = cls.__doc__ or ""
    out = {}
    for f in fields(cls):
        m = re.search(rf"^\s*{f.name}\n((?:\s{{8}}.*\n?)+)", doc, re.M)
        text = " ".join(m.group(1).split()) if m else ""
        out[f.name] = text.split(". ")[0].rstrip(".")
    return out


#: every key of a scenario file, by table, with what it means (docs/scenarios.md prints this table,
#: and the reader refuses any other key naming the allowed ones)
KEYS: dict[str, dict[str, str]] = {
    "day": {"start": "the day's first time (local)", "end": "the day's end (local, after start)",
            "zone": "an IANA time zone, e.g. 'America/Los_Angeles' (default: the times as given)",
            "resolution": "the schedule's step, e.g. '5min' (default '5min')"},
    "tariff": {"tou": "a time-of-use table: [[start hour, end hour, price per kWh], ...] covering 0-24 h",
               "file": "a CSV: time, price_per_kwh [, load_kw, pv_kw] (one of tou and file)",
               "currency": "the prices' currency, e.g. 'USD' (shown with every cost)"},
    "load": {"file": "a CSV: time, load_kw (the site's own load, held until the next value)"},
    "pv": {"file": "a CSV: time, pv_kw (held until the next value)"},
    "fleet": {"file": "evopt's vehicles table (vehicle_id, arrival, departure, energy_kwh [, max_kw, ...])",
              "reader": "a session log's reader: 'acn' or 'dundee' (with log)",
              "log": "the session log (ACN-Data JSON or a Dundee CSV)",
              "site": "the Dundee log's site to keep", "energy": "ACN: 'delivered' (default) or 'requested'"},
    "station": {"slots": "chargers of one kind: their number", "slot_kw": "their power [kW]",
                "ports": "[[station.ports]] groups instead: name, count, kw",
                "capacity_kw": "the station's limit on EV power [kW] (default: every charger at full power)",
                "grid_import_kw": "the grid connection's import limit [kW]",
                "grid_export_kw": "its export limit [kW]",
                "export_price_per_kwh": "what exported energy earns (default: the import price)",
                "pv_curtailable": "whether the schedule may use less PV than produced (true/false)",
                "storage": "[station.storage]: a stationary battery (the fields of evopt.Storage)",
                "name": "the station's name in reports"},
    "station.ports": {"name": "the group's name (a vehicle's port column names it)", "count": "chargers in it",
                      "kw": "each charger's power [kW]"},
    "station.storage": _field_docs(Storage),
    "policy": {"name": "'mpc' (default), 'offline', 'thesis' or 'uncontrolled'",
               "horizon": "the rolling window, e.g. '3h'", "restart": "how often it re-plans, e.g. '30min'",
               "admit": "MPC: when an arrival enters the plan: 'auto' (default), 'arrival', 'immediate' or 'restart'",
               "v2g": "whether vehicles may discharge (true/false)",
               "past_end": "a vehicle leaving after the day's end: 'error' (default), 'cut' or 'carry'",
               "before_start": "a vehicle plugged in before the day's start: 'error' (default) or 'carry'",
               "solver": "'HIGHS' or 'CLARABEL' for the LPs (default: the flow where it applies, else HiGHS)"},
}
SECTIONS = {k for k in KEYS if "." not in k}
POLICY_KEYS = set(KEYS["policy"])


@dataclass
class ScenarioSpec:
    """A station day to schedule: what [`run_scenario`][evopt.station.scenario_file.run_scenario] passes to
    the scheduler. A scenario file gives one ([`load_scenario`][evopt.station.scenario_file.load_scenario]);
    so do ``evopt schedule VEHICLES.csv SERIES.csv`` and the service's ``/schedule``, so that every
    entry runs a day the same way. ``start`` and ``end`` None: the series' own span; ``dayfirst`` and
    ``date_format`` say how the vehicles' times are written."""

    path: Path | None
    station: Station
    vehicles: pd.DataFrame
    series: pd.DataFrame
    start: pd.Timestamp | None
    end: pd.Timestamp | None
    resolution: str
    policy: dict[str, Any]
    notes: list[str] = field(default_factory=list)
    dayfirst: bool = False
    date_format: str | None = None


def _table(data: dict, key: str, where: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise InputError(f"{where}: [{key}] must be a table, got {type(value).__name__}")
    return value


def _unknown(section: dict, allowed: set[str], where: str) -> None:
    extra = sorted(set(section) - allowed)
    if extra:
        raise InputError(f"{where}: unknown key(s) {extra}; allowed {sorted(allowed)}")


def _path(base: Path, value: Any, where: str) -> Path:
    if not isinstance(value, str) or not value:
        raise InputError(f"{where} must be a file name")
    p = Path(value)
    p = p if p.is_absolute() else base / p
    if not p.exists():
        raise InputError(f"{where} = {value!r}: {p} does not exist")
    return p


def load_scenario(path: str | Path) -> ScenarioSpec:
    """Read and check a scenario file (the module docstring lists its tables and keys).

    Parameters
    ----------
    path
        The scenario's TOML file; the files it names are relative to its folder.

    Returns
    -------
    ScenarioSpec
        The checked station, vehicles, series and policy, ready for
        [`run_scenario`][evopt.station.scenario_file.run_scenario].
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"scenario file {path} does not exist")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    name = path.name
    _unknown(data, SECTIONS, name)
    start, end, zone, resolution = _read_day(data, name)
    series = _read_series(data, name, path.parent, start, end, zone, resolution)
    vehicles, notes = _read_fleet(data, name, path.parent, start, end)
    station = _read_station(data, name)
    policy = _table(data, "policy", name)
    _unknown(policy, POLICY_KEYS, f"{name} [policy]")
    if "v2g" in policy:
        check_flag(policy["v2g"], f"{name} [policy] v2g")
    return ScenarioSpec(path=path, station=station, vehicles=vehicles, series=series, start=start, end=end,
                        resolution=resolution, policy=dict(policy), notes=notes)


def _read_day(data: dict, name: str) -> tuple[pd.Timestamp, pd.Timestamp, str | None, str]:
    """[day]: start, end (in the zone, if given), zone and resolution, checked."""
    from ..checks import parse_timedelta

    day = _table(data, "day", name)
    _unknown(day, set(KEYS["day"]), f"{name} [day]")
    zone = day.get("zone")
    try:
        start = pd.Timestamp(day["start"])
        end = pd.Timestamp(day["end"])
    except KeyError as exc:
        raise InputError(f"{name} [day]: missing key {exc.args[0]!r} (start and end, local times)") from None
    except (ValueError, TypeError) as exc:
        raise InputError(f"{name} [day]: start/end is not a time ({exc})") from None
    if zone:
        try:
            start, end = (t.tz_localize(zone) if t.tz is None else t.tz_convert(zone) for t in (start, end))
        except Exception as exc:  # an unknown zone name
            raise InputError(f"{name} [day] zone = {zone!r}: {exc}") from None
    resolution = str(day.get("resolution", "5min"))
    if parse_timedelta(resolution, f"{name} [day] resolution") <= pd.Timedelta(0):
        raise InputError(f"{name} [day] resolution = {resolution!r} must be a positive duration (e.g. '5min')")
    if end <= start:
        raise InputError(f"{name} [day]: end {end} is not after start {start}")
    return start, end, zone, resolution


def _read_series(data: dict, name: str, base: Path, start: pd.Timestamp, end: pd.Timestamp, zone: str | None,
                 resolution: str) -> pd.DataFrame:
    """[tariff], [load], [pv]: the price, load and PV series."""
    from ..checks import check_currency, check_tou
    from .real_days import tou_series

    tariff = _table(data, "tariff", name)
    _unknown(tariff, set(KEYS["tariff"]), f"{name} [tariff]")
    currency = check_currency(tariff.get("currency"), f"{name} [tariff] currency")
    if ("file" in tariff) == ("tou" in tariff):
        raise InputError(f"{name} [tariff]: give exactly one of file (a price series) or tou (a time-of-use table)")
    if "tou" in tariff:
        series = tou_series(start, end, tariff=check_tou(tariff["tou"], f"{name} [tariff] tou"), resolution=resolution)
    else:
        series = _series_file(_path(base, tariff["file"], f"{name} [tariff] file"), zone, "price_per_kwh")
        for col in ("load_kw", "pv_kw"):
            if col not in series:
                series[col] = 0.0
    series.attrs.pop("currency", None)
    if currency:
        series.attrs["currency"] = currency
    for section, col in (("load", "load_kw"), ("pv", "pv_kw")):
        part = _table(data, section, name)
        _unknown(part, set(KEYS[section]), f"{name} [{section}]")
        if "file" in part:
            extra = _series_file(_path(base, part["file"], f"{name} [{section}] file"), zone, col)[col]
            series[col] = extra.reindex(series.index.union(extra.index)).ffill().reindex(series.index)
            if series[col].isna().any():
                raise InputError(f"{name} [{section}] file does not cover the start of the day")
    return series


def _read_fleet(data: dict, name: str, base: Path, start: pd.Timestamp, end: pd.Timestamp
                ) -> tuple[pd.DataFrame, list[str]]:
    """[fleet]: a vehicles table, or the day's sessions of a session log (with a note of what was kept)."""
    from ..io.sessions import read_acn, read_dundee

    fleet = _table(data, "fleet", name)
    _unknown(fleet, set(KEYS["fleet"]), f"{name} [fleet]")
    if "file" in fleet:
        return read_csv(_path(base, fleet["file"], f"{name} [fleet] file"), "vehicles file"), []
    if "reader" not in fleet:
        raise InputError(f"{name} [fleet]: give file (a vehicles table) or reader and log (a session log)")
    log_path = _path(base, fleet.get("log"), f"{name} [fleet] log")
    if fleet["reader"] == "acn":
        log = read_acn(log_path, energy=fleet.get("energy", "delivered"))
    elif fleet["reader"] == "dundee":
        log = read_dundee(log_path, site=fleet.get("site"))
    else:
        raise InputError(f"{name} [fleet] reader = {fleet['reader']!r} must be 'acn' or 'dundee'")
    v = log.vehicles
    vehicles = v[(v.arrival >= start) & (v.arrival < end)].reset_index(drop=True)
    return vehicles, [f"{len(vehicles)} sessions from {log_path.name} arrive in the day "
                      f"({len(log.refused)} rows of the log refused; see evopt sessions)"]


def _read_station(data: dict, name: str) -> Station:
    """[station], [[station.ports]], [station.storage]: the checked station."""
    st = _table(data, "station", name)
    _unknown(st, set(KEYS["station"]), f"{name} [station]")
    kwargs = {k: v for k, v in st.items() if k not in ("ports", "storage")}
    if "ports" in st:
        ports = st["ports"]
        if not isinstance(ports, list) or not all(isinstance(g, dict) for g in ports):
            raise InputError(f"{name} [[station.ports]] must be tables with name, count, kw")
        for k, g in enumerate(ports):
            _unknown(g, set(KEYS["station.ports"]), f"{name} [[station.ports]] #{k + 1}")
        try:
            kwargs["ports"] = tuple(PortGroup(**g) for g in ports)
        except TypeError as exc:
            raise InputError(f"{name} [[station.ports]]: {exc}") from None
    if "storage" in st:
        table = _table(st, "storage", f"{name} [station]")
        _unknown(table, set(KEYS["station.storage"]), f"{name} [station.storage]")
        try:
            kwargs["storage"] = Storage(**table)
        except TypeError as exc:
            raise InputError(f"{name} [station.storage]: {exc}") from None
    try:
        return Station(**kwargs)
    except (TypeError, InputError) as exc:
        raise InputError(f"{name} [station]: {exc}") from None


def _series_file(path: Path, zone: str | None, column: str) -> pd.DataFrame:
    from ..checks import parse_times

    table = read_csv(path, f"series file ({column})")
    if column not in table.columns:
        raise InputError(f"{path}: no {column!r} column; found {list(table.columns)}")
    time_col = table.columns[0]
    index = pd.DatetimeIndex(parse_times(table[time_col], f"{path}: {time_col}"))
    if zone and index.tz is None:
        index = index.tz_localize(zone)
    elif zone:
        index = index.tz_convert(zone)
    return table.drop(columns=[time_col]).set_axis(index)


def run_scenario(spec: ScenarioSpec | str | Path, *, progress: bool | None = False, **overrides):
    """Schedule a scenario day.

    Parameters
    ----------
    spec
        A scenario file's path or a [`ScenarioSpec`][evopt.station.scenario_file.ScenarioSpec]
        ([`load_scenario`][evopt.station.scenario_file.load_scenario]).
    progress
        A progress bar over the rolling windows (None: on a terminal; default off).
    **overrides
        Replace keys of the scenario's ``[policy]`` table (``name="offline"``, ``v2g=True``, ...); any
        other key is refused.

    Returns
    -------
    ScheduleResult
        The day's schedule under the scenario's policy (costs, vehicles, power flows).
    """
    from .policies import MPC
    from .schedule import schedule_day, uncontrolled_day

    spec = spec if isinstance(spec, ScenarioSpec) else load_scenario(spec)
    unknown = sorted(set(overrides) - POLICY_KEYS)
    if unknown:
        raise InputError(f"run_scenario: unknown override(s) {unknown}; the [policy] table's keys are "
                         f"{sorted(POLICY_KEYS)} (the policy is name=...)")
    pol = {**spec.policy, **overrides}
    name = pol.pop("name", "mpc")
    common = dict(resolution=spec.resolution, start=spec.start, end=spec.end, dayfirst=spec.dayfirst,
                  date_format=spec.date_format, past_end=pol.pop("past_end", "error"),
                  before_start=pol.pop("before_start", "error"))
    if name == "uncontrolled":
        result = uncontrolled_day(spec.station, spec.vehicles, spec.series, **common)
    else:
        horizon, restart = pol.pop("horizon", "3h"), pol.pop("restart", "30min")
        policy = MPC(horizon=horizon, restart=restart, admit=pol.pop("admit", "auto")) if name == "mpc" else name
        result = schedule_day(spec.station, spec.vehicles, spec.series, policy=policy, horizon=horizon,
                              restart=restart, v2g=check_flag(pol.pop("v2g", False), "policy v2g"),
                              solver=pol.pop("solver", None), progress=progress, **common)
    result.notes = list(spec.notes) + list(result.notes)
    return result


def write_example(folder: str | Path) -> list[Path]:
    """Write a complete, runnable example scenario: a real ACN-Data day (its sessions as a vehicles
    table), a time-of-use tariff and a site load file.

    Parameters
    ----------
    folder
        Where to write (created if missing; the example's files in it are replaced).

    Returns
    -------
    list of Path
        The files written, the scenario file first.
    """
    from ..checks import check_output_dir
    from .real_days import PGE_EV_SUMMER, bundled_sessions, busiest_days

    folder = check_output_dir(folder, "example folder")
    acn = bundled_sessions("acn")
    date = busiest_days(acn, 1)[0]
    vehicles = acn.day(date)[["vehicle_id", "arrival", "departure", "energy_kwh", "max_kw", "port", "label",
                              "deadline"]]
    vehicles_path = folder / "vehicles.csv"
    vehicles.to_csv(vehicles_path, index=False)
    # a small office load: 15 kW at night, 40 kW in working hours (hourly)
    hours = pd.date_range(date, date + pd.Timedelta("36h"), freq="1h", inclusive="left")
    load = pd.DataFrame({"time": hours, "load_kw": np.where((hours.hour >= 8) & (hours.hour < 18), 40.0, 15.0)})
    load_path = folder / "load.csv"
    load.to_csv(load_path, index=False)
    groups = acn.port_groups()
    ports = "\n".join(f'[[station.ports]]\nname = "{g.name}"\ncount = {g.count}\nkw = {g.kw:.6g}\n' for g in groups)
    tou = ", ".join(f"[{a}, {b}, {p}]" for a, b, p in PGE_EV_SUMMER)
    text = f'''# An example evopt scenario: a real workplace charging day (ACN-Data, JPL, {pd.Timestamp(date).date()}).
# Run it with: evopt schedule scenario.toml
[station]
capacity_kw = 40.0            # a binding site limit for EV charging [kW]
grid_import_kw = 150.0        # the site's grid connection [kW]
{ports}
[tariff]
tou = [{tou}]                 # PG&E Schedule EV, summer [start hour, end hour, USD/kWh]
currency = "USD"

[load]
file = "load.csv"

[fleet]
file = "vehicles.csv"

[day]
start = "{pd.Timestamp(date).tz_localize(None).isoformat()}"
end = "{(pd.Timestamp(date) + pd.Timedelta('36h')).tz_localize(None).isoformat()}"
zone = "{acn.zone}"
resolution = "5min"

[policy]
name = "mpc"
horizon = "3h"
restart = "30min"
past_end = "cut"
'''
    scenario_path = folder / "scenario.toml"
    scenario_path.write_text(text, encoding="utf-8")
    return [scenario_path, vehicles_path, load_path]
