"""Every kind of zoo instance: its name and the function that runs it (a scenario and its folder in,
metrics out)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from .inputs import Metrics
from .vehicles import run_demand, run_drivetrain, run_epa_dyno, run_epa_population, run_real_trips, run_table_3_2, run_thesis_gap
from .estimation import run_battery_side, run_fleet, run_least_squares, run_parameter_estimation, run_state_estimation
from .station import run_live_day, run_load_sensitivity, run_queue_kind, run_real_day, run_rolling_day, run_rolling_window, run_session_day, run_session_predictors, run_station_lp

KINDS: dict[str, Callable[[dict[str, Any], Path], Metrics]] = {
    "epa_population": run_epa_population,
    "thesis_gap": run_thesis_gap,
    "drivetrain": run_drivetrain,
    "table_3_2": run_table_3_2,
    "state_estimation": run_state_estimation,
    "parameter_estimation": run_parameter_estimation,
    "least_squares": run_least_squares,
    "demand": run_demand,
    "station_lp": run_station_lp,
    "rolling_day": run_rolling_day,
    "queue": run_queue_kind,
    "load_sensitivity": run_load_sensitivity,
    "real_trips": run_real_trips,
    "epa_dyno": run_epa_dyno,
    "real_day": run_real_day,
    "battery_side": run_battery_side,
    "fleet": run_fleet,
    "session_predictors": run_session_predictors,
    "session_day": run_session_day,
    "live_day": run_live_day,
    "rolling_window": run_rolling_window,
}
