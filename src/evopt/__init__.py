"""evopt: energy requirement prediction and charging-station scheduling for electric vehicles.

The public API (the names that docs, the problem zoo and users call):

- vehicles: :class:`Vehicle`, :func:`load_vehicle`, :func:`list_vehicles`
- trips: :func:`load_cycle`, :func:`list_cycles`, :func:`as_trip`, :func:`trip_from_gps`
- drivetrain: :func:`simulate`, :func:`simulate_many`, :class:`SimulationResult`
- validation: :func:`validate_table`, :func:`cycle_consumption_table`
- measurements and state estimation: :func:`synthesize_measurements`, :func:`estimate_states`
"""

from .cycles import as_trip, list_cycles, load_cycle, trip_from_gps
from .drivetrain import SimulationResult, simulate, simulate_many, totals_table
from .errors import EvoptError, InputError, SolverError
from .measurements import GrossError, Measurements, SensorNoise, synthesize_measurements
from .state_estimation import StateEstimate, estimate_states
from .validation import cycle_consumption_table, validate_table
from .vehicle import SHARED_DEFAULTS, Vehicle, list_vehicles, load_vehicle

__version__ = "0.1.0"

__all__ = [
    "Vehicle", "load_vehicle", "list_vehicles", "SHARED_DEFAULTS",
    "load_cycle", "list_cycles", "as_trip", "trip_from_gps",
    "simulate", "simulate_many", "totals_table", "SimulationResult",
    "validate_table", "cycle_consumption_table",
    "synthesize_measurements", "Measurements", "SensorNoise", "GrossError",
    "estimate_states", "StateEstimate",
    "EvoptError", "InputError", "SolverError",
]
