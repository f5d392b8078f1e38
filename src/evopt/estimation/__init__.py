"""Learning a car's parameters from its logs, each estimator a cvxpy least-squares problem.

- wheel-side logs (power, GPS and wheel speed): :func:`synthesize_measurements` (known truth),
  :func:`estimate_states` (Gauss-Newton states, bad data), stage A :func:`estimate_road_load`,
  stage B :func:`estimate_mass`, stage C :func:`estimate_from_energy`, the strategy :func:`characterise`
- battery-side logs (voltage x current, speed, altitude, ambient): :func:`estimate_battery_model`
  (road load, losses, HVAC, with trip prediction intervals), :func:`estimate_battery_mass` (stage B)
- the least-squares core: :mod:`evopt.estimation.lsq`
"""

from .battery_model import BatteryModel, MassEstimate, estimate_battery_mass, estimate_battery_model
from .measurements import GrossError, Measurements, SensorNoise, read_measurements, synthesize_measurements
from .parameters import (Characterisation, IdentifiabilityWarning, ParameterEstimate, apply_estimates, characterise,
                         estimate_from_energy, estimate_mass, estimate_road_load)
from .state_estimation import StateEstimate, estimate_states

__all__ = ["synthesize_measurements", "read_measurements", "Measurements", "SensorNoise", "GrossError",
           "estimate_states", "StateEstimate", "estimate_road_load", "estimate_mass", "estimate_from_energy",
           "characterise", "apply_estimates", "ParameterEstimate", "Characterisation", "IdentifiabilityWarning",
           "estimate_battery_model", "estimate_battery_mass", "BatteryModel", "MassEstimate"]
