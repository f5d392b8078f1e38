"""Real data in: battery-side trip logs (any sample rate), reduced honestly to the model's grid.

- [`read_trip_log`][evopt.io.trip_logs.read_trip_log]: a trip log (CSV, any delimiter and encoding) with time, speed,
battery
  voltage and current (or power), and optionally altitude, ambient temperature and HVAC power,
  mapped by a [`LogColumns`][evopt.io.trip_logs.LogColumns] (the TUM BMW i3 preset is `TUM_I3`).
- [`reduce_log`][evopt.io.trip_logs.reduce_log]: a fast log (10-20 Hz) onto a slower grid by block means, which
conserve the
  battery energy and the distance exactly.
- [`read_acn`][evopt.io.sessions.read_acn], [`read_dundee`][evopt.io.sessions.read_dundee]: real charging-session logs
(ACN-Data JSON, the Dundee
  CSV) into evopt's vehicles table, with a per-row report of what was refused or changed and why.
"""

from .trip_logs import EVOPT_LOG, TUM_I3, LogColumns, TripLog, list_trip_logs, load_trip_log, reduce_log, read_trip_log

from .sessions import SessionLog, read_acn, read_dundee

__all__ = ["SessionLog", "read_acn", "read_dundee", "LogColumns", "TUM_I3", "EVOPT_LOG", "TripLog", "read_trip_log", "reduce_log", "list_trip_logs", "load_trip_log"]
