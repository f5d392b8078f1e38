"""What a car is and what a trip costs it: vehicles, road load, losses, the drivetrain, cycles and trips.

- :class:`Vehicle` (validated SI record; coast-down road load :meth:`Vehicle.from_coastdown`),
  :func:`load_vehicle`, :func:`list_vehicles`, :data:`SHARED_DEFAULTS`
- :func:`simulate`, :func:`simulate_many`, :func:`simulate_arrays`, :class:`SimulationResult`;
  the force, loss and HVAC laws :func:`wheel_force_terms`, :func:`motor_loss_w`, :func:`hvac_power_w`
- :func:`load_cycle`, :func:`list_cycles`, :func:`as_trip`, :func:`trip_from_gps`
- cars in general (:mod:`evopt.vehicles.population`): the US EPA population the defaults are fitted
  on, :func:`calibrate_to_figure` (one published figure), :func:`unfitted_interval`
"""

from .cycles import as_trip, grade_from_altitude, list_cycles, load_cycle, trip_from_gps
from .drivetrain import (SimulationResult, simulate, simulate_arrays, simulate_many, totals_table, trip_arrays,
                         wheel_force_terms)
from .losses import hvac_power_w, motor_loss_w
from .population import calibrate_to_figure, unfitted_interval
from .vehicle import PLAUSIBLE, SHARED_DEFAULTS, Vehicle, list_vehicles, load_vehicle

__all__ = ["Vehicle", "load_vehicle", "list_vehicles", "SHARED_DEFAULTS", "PLAUSIBLE",
           "simulate", "simulate_many", "simulate_arrays", "SimulationResult", "totals_table", "trip_arrays",
           "wheel_force_terms", "motor_loss_w", "hvac_power_w", "calibrate_to_figure", "unfitted_interval",
           "load_cycle", "list_cycles", "as_trip", "trip_from_gps", "grade_from_altitude"]
