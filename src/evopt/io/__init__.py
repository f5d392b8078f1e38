"""Real data in: battery-side trip logs (any sample rate), reduced honestly to the model's grid.

- :func:`read_trip_log`: a trip log (CSV, any delimiter and encoding) with time, speed, battery
  voltage and current (or power), and optionally altitude, ambient temperature and HVAC power,
  mapped by a :class:`LogColumns` (the TUM BMW i3 preset is :data:`TUM_I3`).
- :func:`reduce_log`: a fast log (10-20 Hz) onto a slower grid by block means, which conserve the
  battery energy and the distance exactly.
- :func:`read_acn`, :func:`read_dundee`: real charging-session logs (ACN-Data JSON, the Dundee
  CSV) into evopt's vehicles table, with a per-row report of what was refused or changed and why.
"""

from .trip_logs import EVOPT_LOG, TUM_I3, LogColumns, TripLog, list_trip_logs, load_trip_log, reduce_log, read_trip_log

from .sessions import SessionLog, read_acn, read_dundee

__all__ = ["SessionLog", "read_acn", "read_dundee", "LogColumns", "TUM_I3", "EVOPT_LOG", "TripLog", "read_trip_log", "reduce_log", "list_trip_logs", "load_trip_log"]
