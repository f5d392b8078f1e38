"""Scale-out: a fleet's vehicles characterised and a city's station-days scheduled on Dask.

Both jobs are parallel over independent units (a vehicle, a station-day), each unit one task that
runs exactly what the serial path runs, so the numbers are the same (a test holds them equal).

- [`characterise`][evopt.fleet.characterise]: a folder of battery-side trip logs, one sub-folder per vehicle, gives
one
  row per vehicle: the estimates of the battery-side model with their standard errors, its flags
  and the number of trips used.
- [`schedule_days`][evopt.fleet.days.schedule_days]: scenario files (or Python objects) give one row per station-day
and the
  per-vehicle tables, written partitioned to Parquet.

``workers=0`` runs serially in this process; otherwise a ``dask.distributed`` ``LocalCluster`` of
``workers`` single-threaded processes (the solvers hold the GIL) is started, or ``scheduler=
"tcp://..."`` connects to a running cluster. The code path is the same. A task lost with its
worker is re-run by the scheduler; a vehicle or day with bad input comes out as a row with its
reason, never as a lost run.
"""

from .characterise import characterise, characterise_vehicle, fleet_folders
from .days import DaysResult, StationDay, schedule_days
from .synthetic import synthetic_station_day, write_synthetic_fleet

__all__ = ["characterise", "characterise_vehicle", "fleet_folders", "schedule_days", "StationDay", "DaysResult",
           "write_synthetic_fleet", "synthetic_station_day"]
