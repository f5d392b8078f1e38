"""evopt: energy requirement prediction and charging-station scheduling for electric vehicles.

The public API (the names that docs, the problem zoo and users call):

- vehicles: [`Vehicle`][evopt.vehicles.vehicle.Vehicle], [`load_vehicle`][evopt.vehicles.vehicle.load_vehicle],
[`list_vehicles`][evopt.vehicles.vehicle.list_vehicles]
- trips: `load_cycle`, `list_cycles`, `as_trip`, `trip_from_gps`
- drivetrain: [`simulate`][evopt.vehicles.drivetrain.simulate],
[`simulate_many`][evopt.vehicles.drivetrain.simulate_many],
[`SimulationResult`][evopt.vehicles.drivetrain.SimulationResult]
- validation: `validate_table`, `cycle_consumption_table`
- measurements and state estimation: `synthesize_measurements`,
[`estimate_states`][evopt.estimation.state_estimation.estimate_states]
- parameter estimation: [`estimate_road_load`][evopt.estimation.parameters.estimate_road_load] (stage A),
[`estimate_mass`][evopt.estimation.parameters.estimate_mass] (stage B),
  [`estimate_from_energy`][evopt.estimation.parameters.estimate_from_energy] (stage C),
  [`characterise`][evopt.estimation.parameters.characterise] (the two-stage strategy)
- energy requirement: [`predict_demand`][evopt.demand.prediction.predict_demand],
[`consumption_kwh_per_km`][evopt.demand.prediction.consumption_kwh_per_km],
[`mean_trip`][evopt.demand.prediction.mean_trip]
- station schedule: [`Station`][evopt.station.model.Station], [`Storage`][evopt.station.model.Storage],
[`schedule_day`][evopt.station.schedule.schedule_day], [`uncontrolled_day`][evopt.station.schedule.uncontrolled_day],
  `cost_analysis` (thesis Table 4.3), `thesis_day`; policies and builders in `evopt.station`
- charging queue: [`run_queue`][evopt.run_queue], `compare_queue_with_lp`
"""

from .vehicles.cycles import as_trip, list_cycles, load_cycle, trip_from_gps
from .vehicles.drivetrain import SimulationResult, simulate, simulate_many, totals_table
from .errors import EvoptError, InputError, SolverError
from .estimation.measurements import GrossError, Measurements, SensorNoise, synthesize_measurements
from .estimation.parameters import (Characterisation, IdentifiabilityWarning, ParameterEstimate, characterise,
                         estimate_from_energy, estimate_mass, estimate_road_load)
from .demand.prediction import consumption_kwh_per_km, mean_trip, predict_demand
from .station.queue import QueueResult, run_queue
from .station.schedule import ScheduleResult, schedule_day, uncontrolled_day
from .station.scenarios import Scenario, compare_queue_with_lp, cost_analysis, thesis_day
from .estimation.state_estimation import StateEstimate, estimate_states
from .station.model import PortGroup, Station, Storage
from .validation import cycle_consumption_table, validate_table
from .vehicles.vehicle import SHARED_DEFAULTS, Vehicle, list_vehicles, load_vehicle

__version__ = "0.1.0"

__all__ = [
    "Vehicle", "load_vehicle", "list_vehicles", "SHARED_DEFAULTS",
    "load_cycle", "list_cycles", "as_trip", "trip_from_gps",
    "simulate", "simulate_many", "totals_table", "SimulationResult",
    "validate_table", "cycle_consumption_table",
    "synthesize_measurements", "Measurements", "SensorNoise", "GrossError",
    "estimate_states", "StateEstimate",
    "estimate_road_load", "estimate_mass", "estimate_from_energy", "characterise",
    "ParameterEstimate", "Characterisation", "IdentifiabilityWarning",
    "predict_demand", "consumption_kwh_per_km", "mean_trip",
    "Station", "Storage", "PortGroup", "schedule_day", "uncontrolled_day", "ScheduleResult", "cost_analysis", "thesis_day",
    "Scenario", "run_queue", "QueueResult", "compare_queue_with_lp",
    "EvoptError", "InputError", "SolverError",
]
