"""A fleet's vehicles characterised from their battery-side trip logs, one task per vehicle.

Layout of a fleet folder: one sub-folder per vehicle, named by its id, holding that vehicle's
trips, one file a trip: Parquet in evopt's own columns (``time_s``, ``speed_mps``,
``battery_power_w``, optional ``altitude_m``, ``ambient_c``), or CSV/CSV.gz as
[`evopt.io.read_trip_log`][evopt.io.trip_logs.read_trip_log] reads them (``columns`` says which column is which). An
optional
``vehicles.csv`` at the top maps ``vehicle_id`` to ``vehicle`` (a bundled vehicle or a vehicle file,
relative to the folder), the prior each vehicle's mass, wheel and gear come from.

Memory per task: one vehicle's trips. A task reads its vehicle's files one at a time, reduces each
to ``dt_s`` (default 1 s) and keeps the reduced logs; the estimator's window sums are a few kB. So a
task's peak is about the largest raw file of that vehicle as a DataFrame plus 40 bytes per
second logged (five float columns at 1 s), whatever the fleet's size: a month of 2 h a day at 1 s
is 8.6 MB.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd

from ..errors import InputError
from ..estimation.battery_model import PARAMETERS, estimate_battery_model
from ..io.trip_logs import TUM_I3, LogColumns, TripLog, read_trip_log, reduce_log
from ._cluster import check_cluster_args, run_tasks

TRIP_SUFFIXES = (".parquet", ".csv", ".csv.gz")
#: the columns of a characterised fleet, in order (then <parameter> and <parameter>_se per parameter)
FIRST_COLUMNS = ["vehicle_id", "vehicle", "status", "reason", "trips", "windows", "trip_rel_sd", "J_per_dof", "flags"]


@dataclass(frozen=True)
class VehicleLogs:
    """One task's input: a vehicle's id, its prior and its trip files (paths, not data)."""

    vehicle_id: str
    vehicle: str
    files: tuple[str, ...]


def _trip_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.name.endswith(TRIP_SUFFIXES))


def fleet_folders(root: str | Path, vehicle: str = "generic-compact-ev") -> list[VehicleLogs]:
    """The vehicles of a fleet folder (module docstring), in the order of their ids."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"fleet folder {root}: not a folder")
    priors: dict[str, str] = {}
    table = root / "vehicles.csv"
    if table.is_file():
        from ..checks import read_csv

        frame = read_csv(table, "fleet vehicles table", dtype=str)
        missing = [c for c in ("vehicle_id", "vehicle") if c not in frame.columns]
        if missing:
            raise InputError(f"{table}: missing columns {missing}; found {list(frame.columns)}")
        for row, (vid, veh) in enumerate(zip(frame.vehicle_id, frame.vehicle)):
            if not isinstance(vid, str) or not isinstance(veh, str):
                raise InputError(f"{table}: row {row}: blank vehicle_id or vehicle")
            local = root / veh
            priors[vid] = str(local) if local.is_file() else veh
    out = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith((".", "_"))):
        files = _trip_files(folder)
        if files:
            out.append(VehicleLogs(folder.name, priors.get(folder.name, vehicle), tuple(map(str, files))))
    if not out:
        raise InputError(f"fleet folder {root}: no vehicle sub-folders with trip logs ({', '.join(TRIP_SUFFIXES)})")
    unknown = sorted(set(priors) - {v.vehicle_id for v in out})
    if unknown:
        raise InputError(f"{table}: vehicles without a folder of trips: {unknown[:5]}")
    return out


def read_trip(path: str | Path, columns: LogColumns = TUM_I3, dt_s: float = 1.0) -> TripLog:
    """One trip file as a [`TripLog`][evopt.io.trip_logs.TripLog] reduced to ``dt_s``: Parquet in evopt's columns, or
    a CSV."""
    path = Path(path)
    if path.suffix == ".parquet":
        try:
            table = pd.read_parquet(path)
        except (OSError, ValueError) as exc:  # pyarrow's errors are both
            raise InputError(f"trip log {path} cannot be read as Parquet: {str(exc).splitlines()[0]}") from None
        missing = [c for c in ("time_s", "speed_mps", "battery_power_w") if c not in table.columns]
        if missing:
            raise InputError(f"{path}: missing columns {missing} (evopt's log columns: time_s, speed_mps, "
                             "battery_power_w, optional altitude_m, ambient_c)")
        table = _checked_log(table.reset_index(drop=True), path)
        log = TripLog(table, name=path.name.split(".")[0])
        step = float(np.median(np.diff(table["time_s"].to_numpy()))) if len(table) > 1 else dt_s
        return reduce_log(log, dt_s) if step < dt_s else log
    return read_trip_log(path, columns, dt_s=dt_s)


def _checked_log(table: pd.DataFrame, path: Path | str, sort: bool = False) -> pd.DataFrame:
    """A trip log's columns as finite numbers and its times increasing; the error names the file,
    the column and the row (a vehicle with such a log is refused, its fleet goes on)."""
    for col in ("time_s", "speed_mps", "battery_power_w", "altitude_m", "ambient_c"):
        if col not in table.columns:
            continue
        raw = table[col]
        values = pd.to_numeric(raw, errors="coerce") if not pd.api.types.is_bool_dtype(raw) else raw * np.nan
        bad = ~np.isfinite(values.to_numpy(dtype=float))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            from ..checks import shown

            raise InputError(f"{path}: {col} is {shown(raw.iat[k])} at row {k}: not a finite number")
        table[col] = values.astype(float)
    if sort:  # rows of a partitioned frame come in any order
        table = table.sort_values("time_s", kind="stable").reset_index(drop=True)
    steps = np.diff(table["time_s"].to_numpy())
    if (steps <= 0).any():
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise InputError(f"{path}: time_s does not increase at row {k} ({table['time_s'].iat[k - 1]:g} then "
                         f"{table['time_s'].iat[k]:g} s)")
    return table


def _row(vehicle_id: str, vehicle: str, trips: int, logs, **options: Any) -> dict:
    """The row of one vehicle; ``logs`` gives its TripLogs (read inside, so errors land in the row)."""
    row: dict[str, Any] = {"vehicle_id": vehicle_id, "vehicle": vehicle, "status": "refused", "reason": None,
                           "trips": trips, "windows": 0, "trip_rel_sd": np.nan, "J_per_dof": np.nan, "flags": ""}
    try:
        model = estimate_battery_model(logs(), vehicle, **options)
    except InputError as exc:
        row["reason"] = str(exc)
        return row
    row.update(status="ok", windows=int(model.windows), trips=int(model.trips), trip_rel_sd=float(model.trip_rel_sd),
               J_per_dof=float(model.J / model.dof) if model.dof else np.nan,
               flags="; ".join(f"{k}: {v}" for k, v in sorted(model.flags.items())))
    se = np.sqrt(np.diag(model.covariance.to_numpy()))
    for name, value, err in zip(PARAMETERS, model.params.reindex(PARAMETERS).to_numpy(), se):
        row[name], row[f"{name}_se"] = float(value), float(err)
    return row


def characterise_vehicle(item: VehicleLogs, *, columns: LogColumns = TUM_I3, dt_s: float = 1.0,
                         **options: Any) -> dict:
    """One vehicle's row: the battery-side model of its trips
    ([`estimate_battery_model`][evopt.estimation.battery_model.estimate_battery_model]).

    A vehicle whose logs cannot be read or estimated is a row with ``status = "refused"`` and the
    reason (the file or column at fault), not an exception: one bad vehicle does not stop a fleet.
    """
    return _row(item.vehicle_id, item.vehicle, len(item.files),
                lambda: [read_trip(f, columns, dt_s) for f in item.files], **options)


def characterise(source: str | Path | Sequence[VehicleLogs] | Any, vehicle: str = "generic-compact-ev", *,
                 workers: int | None = None, scheduler: str | None = None, client: Any = None,
                 progress: bool | None = None, columns: LogColumns = TUM_I3, dt_s: float = 1.0,
                 **options: Any) -> pd.DataFrame:
    """Characterise every vehicle of a fleet, one Dask task per vehicle.

    Parameters
    ----------
    source
        A fleet folder (module docstring), the list [`fleet_folders`][evopt.fleet.characterise.fleet_folders] gives,
        or a Dask DataFrame
        of logs with ``vehicle_id``, ``trip_id`` and evopt's log columns, partitioned by vehicle.
    vehicle
        The prior of vehicles that ``vehicles.csv`` does not name (a bundled name or a file).
    workers
        0: serial, in this process; else a LocalCluster of this many processes (default: one per
        core).
    scheduler
        The address of a running Dask scheduler (``tcp://host:8786``) instead of a LocalCluster.
    client
        An existing ``distributed.Client`` to use.
    progress
        Dask's progress bar (default: on a terminal; else a log line every 10 s).
    columns, dt_s
        How CSV trip files are read ([`evopt.io.read_trip_log`][evopt.io.trip_logs.read_trip_log]) and the step they
        are reduced to [s].
    **options
        Passed to
        [`evopt.estimation.battery_model.estimate_battery_model`][evopt.estimation.battery_model.estimate_battery_model].

    Returns
    -------
    DataFrame
        One row per vehicle, in the order of the ids: status (ok / refused) and reason, trips and
        windows used, the trip-level model error, J/dof, flags, and each parameter with its standard
        error (``sigma``, ``sigma_se``, ...).
    """
    check_cluster_args(workers, scheduler)
    if _is_dask_frame(source):
        return _characterise_frame(source, vehicle, workers=workers, scheduler=scheduler, client=client,
                                   progress=progress, **options)
    items = fleet_folders(source, vehicle) if isinstance(source, (str, Path)) else list(source)
    rows = run_tasks(characterise_vehicle, items, workers=workers, scheduler=scheduler, client=client,
                     progress=progress, label="characterise", keys=[i.vehicle_id for i in items], columns=columns,
                     dt_s=dt_s, **options)
    return _table(rows)


def _table(rows: list[dict]) -> pd.DataFrame:
    cols = FIRST_COLUMNS + [c for name in PARAMETERS for c in (name, f"{name}_se")]
    return pd.DataFrame(rows).reindex(columns=cols).sort_values("vehicle_id", kind="stable").reset_index(drop=True)


def _is_dask_frame(obj: Any) -> bool:
    return type(obj).__module__.startswith("dask") and hasattr(obj, "to_delayed")


def _characterise_partition(frame: pd.DataFrame, vehicle: str, **options: Any) -> list[dict]:
    """The vehicles of one partition of a Dask DataFrame of logs."""
    rows = []
    missing = [c for c in ("vehicle_id", "trip_id", "time_s", "speed_mps", "battery_power_w") if c not in frame.columns]
    if missing:
        raise InputError(f"fleet logs: missing columns {missing}; found {list(frame.columns)}")
    for vid, logs in frame.groupby("vehicle_id", sort=True):
        groups = list(logs.groupby("trip_id", sort=True))

        def trips(groups=groups, vid=vid):
            # checked inside the row: a bad log refuses its vehicle, not the partition
            return [TripLog(_checked_log(t.drop(columns=["vehicle_id", "trip_id"]).reset_index(drop=True),
                                         f"vehicle {vid} trip {tid}", sort=True), name=str(tid)) for tid, t in groups]
        rows.append(_row(str(vid), vehicle, len(groups), trips, **options))
    return rows


def _characterise_frame(ddf: Any, vehicle: str, *, workers, scheduler, client, progress, **options) -> pd.DataFrame:
    import dask

    parts = ddf.to_delayed()
    if workers == 0 and scheduler is None and client is None:
        with dask.config.set(scheduler="synchronous"):
            frames = dask.compute(*parts)
        rows = [r for f in frames for r in _characterise_partition(f, vehicle, **options)]
        return _table(rows)
    from ._cluster import client_for

    with client_for(workers, scheduler, client) as c:
        futures = c.compute([dask.delayed(_characterise_partition)(p, vehicle, **options) for p in parts], retries=2)
        rows = [r for part in c.gather(futures) for r in part]
    return _table(rows)
