"""Many station-days scheduled at once, one Dask task per station-day.

Each task loads its day (a scenario file is read inside the task, so memory per task is one day),
schedules it exactly as [`evopt.station.scenario_file.run_scenario`][evopt.station.scenario_file.run_scenario] or
[`evopt.schedule_day`][evopt.schedule_day] would, writes the day's per-vehicle table to
``out/vehicles/station_day=<name>/part-0.parquet`` and returns one summary row. A day that
cannot be scheduled (bad input, every solver failing) is a row with its status and reason.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import pandas as pd

from ..checks import write_table
from ..errors import InputError, SolverError
from ..station.model import Station
from ._cluster import check_cluster_args, run_tasks


@dataclass
class StationDay:
    """One station-day as Python objects: what [`evopt.schedule_day`][evopt.schedule_day] takes, with a name.

    Attributes
    ----------
    name
        The station-day's name (unique in a run; the Parquet partition).
    station, vehicles, series
        As for [`evopt.schedule_day`][evopt.schedule_day].
    options
        Keywords of [`evopt.schedule_day`][evopt.schedule_day] (``policy``, ``v2g``, ``horizon``, ``past_end``, ...).
    """

    name: str
    station: Station
    vehicles: pd.DataFrame
    series: pd.DataFrame
    options: dict = field(default_factory=dict)


@dataclass
class DaysResult:
    """The rows of a many-day run, and where the per-vehicle tables are.

    Attributes
    ----------
    days
        One row per station-day: name, status (ok / refused / failed), reason, the result's
        summary figures (cost, cost_ev, vehicles, served, partly_served, rejected,
        energy_delivered_kwh, shortfall_kwh, peak_ev_kw, solves) and the wall-clock seconds.
    vehicles
        Every day's per-vehicle table with a ``station_day`` column, when no ``out`` was given.
    out
        The folder of ``days.parquet`` and the partitioned ``vehicles/``, when given.
    """

    days: pd.DataFrame
    vehicles: pd.DataFrame | None
    out: Path | None


def _items(scenarios: Any) -> list:
    if isinstance(scenarios, (str, Path)):
        root = Path(scenarios)
        if not root.is_dir():
            raise InputError(f"scenario folder {root}: not a folder")
        found = sorted(root.glob("*.toml")) + sorted(root.glob("*/scenario.toml"))
        if not found:
            raise InputError(f"scenario folder {root}: no *.toml and no */scenario.toml files")
        return found
    items = list(scenarios)
    if not items:
        raise InputError("schedule_days: no station-days given")
    for k, it in enumerate(items):
        if not isinstance(it, (str, Path, StationDay)):
            raise InputError(f"station-day {k}: expected a scenario path or an evopt.fleet.StationDay, "
                             f"got {type(it).__name__}")
    return items


def _name(item: Any) -> str:
    if isinstance(item, StationDay):
        return item.name
    p = Path(item)
    return p.parent.name if p.name == "scenario.toml" else p.stem


def schedule_one(item: Any, *, out: str | None = None, name: str | None = None) -> tuple[dict, pd.DataFrame | None]:
    """Schedule one station-day; returns its row and (without ``out``) its per-vehicle table."""
    from ..station.scenario_file import run_scenario
    from ..station.schedule import schedule_day

    name = name or _name(item)
    row: dict[str, Any] = {"station_day": name, "status": "ok", "reason": None}
    start = time.perf_counter()
    try:
        if isinstance(item, StationDay):
            options = {"progress": False, **item.options}
            result = schedule_day(item.station, item.vehicles, item.series, **options)
        else:
            result = run_scenario(item)
    except InputError as exc:
        row.update(status="refused", reason=str(exc), seconds=time.perf_counter() - start)
        return row, None
    except SolverError as exc:
        row.update(status="failed", reason=str(exc), seconds=time.perf_counter() - start)
        return row, None
    s = result.summary
    row.update({k: s[k] for k in ("policy", "cost", "vehicles", "served", "partly_served", "rejected",
                                  "energy_delivered_kwh", "shortfall_kwh", "peak_ev_kw", "solves")})
    row["cost_ev"] = s.get("cost_ev")
    row["seconds"] = time.perf_counter() - start
    table = result.vehicles.assign(station_day=name)
    if out is not None:
        folder = Path(out) / "vehicles" / f"station_day={name}"
        folder.mkdir(parents=True, exist_ok=True)
        write_table(table.drop(columns="station_day"), folder / "part-0.parquet", index=False)
        return row, None
    return row, table


def schedule_days(scenarios: str | Path | Sequence, *, out: str | Path | None = None, workers: int | None = None,
                  scheduler: str | None = None, client: Any = None, progress: bool | None = None) -> DaysResult:
    """Schedule many station-days, one Dask task per day.

    Parameters
    ----------
    scenarios
        A folder of scenario files (``*.toml`` or ``*/scenario.toml``), or a list of scenario paths
        and [`StationDay`][evopt.fleet.days.StationDay] objects.
    out
        A folder for ``days.parquet`` and the per-vehicle tables, partitioned by ``station_day``
        (Hive style: ``pd.read_parquet(out / "vehicles")`` reads them back with the column). Without
        it the per-vehicle tables come back in memory.
    workers, scheduler, client, progress
        As for [`evopt.fleet.characterise`][evopt.fleet.characterise] (0 workers: serial).

    Returns
    -------
    DaysResult
        One row per station-day (its cost, energy and shortfall, or why it was refused), one row per vehicle, and where they were written.
    """
    check_cluster_args(workers, scheduler)
    items = _items(scenarios)
    names = [_name(it) for it in items]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"station-day names must be unique: {dup[:5]} appear more than once")
    out_dir = None
    if out is not None:
        from ..checks import check_output_dir

        out_dir = check_output_dir(out, "out")
    pairs = run_tasks(schedule_one, items, workers=workers, scheduler=scheduler, client=client, progress=progress,
                      label="schedule", keys=names, out=None if out_dir is None else str(out_dir))
    days = pd.DataFrame([r for r, _ in pairs]).sort_values("station_day", kind="stable").reset_index(drop=True)
    tables = [t for _, t in pairs if t is not None]
    if out_dir is not None:
        write_table(days, out_dir / "days.parquet", index=False)
    vehicles = pd.concat(tables, ignore_index=True) if tables else None
    return DaysResult(days=days, vehicles=vehicles, out=out_dir)
