"""The energy a driver needs: kWh from a range demand (with its uncertainty or interval), and a
session's energy and departure from what the driver said and the site's past (session predictors)."""

from .prediction import consumption_kwh_per_km, mean_trip, predict_demand
from .sessions import (Blend, RangeBased, SessionPredictor, SiteHistory, StatedInputs, UserHistory, get_predictor,
                       prediction_errors, rolling_predictions)

__all__ = ["predict_demand", "consumption_kwh_per_km", "mean_trip", "SessionPredictor", "StatedInputs", "SiteHistory",
           "UserHistory", "RangeBased", "Blend", "get_predictor", "rolling_predictions", "prediction_errors"]
