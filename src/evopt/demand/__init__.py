"""The energy a driver needs for a range demand: kWh from km, with its uncertainty or interval."""

from .prediction import consumption_kwh_per_km, mean_trip, predict_demand

__all__ = ["predict_demand", "consumption_kwh_per_km", "mean_trip"]
