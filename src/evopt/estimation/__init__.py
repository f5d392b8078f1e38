"""Learning a car's parameters from its logs, each estimator a cvxpy least-squares problem.

- wheel-side logs (power, GPS and wheel speed): `synthesize_measurements` (known truth),
  [`estimate_states`][evopt.estimation.state_estimation.estimate_states] (Gauss-Newton states, bad data), stage A
  [`estimate_road_load`][evopt.estimation.parameters.estimate_road_load],
  stage B [`estimate_mass`][evopt.estimation.parameters.estimate_mass], stage C
  [`estimate_from_energy`][evopt.estimation.parameters.estimate_from_energy], the strategy
  [`characterise`][evopt.estimation.parameters.characterise]
- battery-side logs (voltage x current, speed, altitude, ambient):
[`estimate_battery_model`][evopt.estimation.battery_model.estimate_battery_model]
  (road load, losses, HVAC, with trip prediction intervals),
  [`estimate_battery_mass`][evopt.estimation.battery_model.estimate_battery_mass] (stage B)
- the least-squares core: `evopt.estimation.lsq`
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
