"""What a car is and what a trip costs it: vehicles, road load, losses, the drivetrain, cycles and trips.

- [`Vehicle`][evopt.vehicles.vehicle.Vehicle] (validated SI record; coast-down road load
[`Vehicle.from_coastdown`][evopt.vehicles.vehicle.Vehicle.from_coastdown]),
  [`load_vehicle`][evopt.vehicles.vehicle.load_vehicle], [`list_vehicles`][evopt.vehicles.vehicle.list_vehicles],
  `SHARED_DEFAULTS`
- [`simulate`][evopt.vehicles.drivetrain.simulate], [`simulate_many`][evopt.vehicles.drivetrain.simulate_many],
[`simulate_arrays`][evopt.vehicles.drivetrain.simulate_arrays],
[`SimulationResult`][evopt.vehicles.drivetrain.SimulationResult];
  the force, loss and HVAC laws [`wheel_force_terms`][evopt.vehicles.drivetrain.wheel_force_terms],
  [`motor_loss_w`][evopt.vehicles.losses.motor_loss_w], [`hvac_power_w`][evopt.vehicles.losses.hvac_power_w]
- `load_cycle`, `list_cycles`, `as_trip`, `trip_from_gps`
- cars in general ([`evopt.vehicles.population`][evopt.vehicles.population]): the US EPA population the defaults are
fitted
  on, [`calibrate_to_figure`][evopt.vehicles.population.calibrate_to_figure] (one published figure),
  [`unfitted_interval`][evopt.vehicles.population.unfitted_interval]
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
