"""Energy requirement prediction: a driver's range demand in km -> kWh (thesis 4.2, 4.6.1, Fig. 4.4).

demand [kWh] = range [km] x consumption [kWh/km], the consumption from the drivetrain model:

- with history: the vehicle's parameters estimated from its own trips
([`evopt.characterise`][evopt.estimation.parameters.characterise])
  and its typical trip built from those trips;
- without history: a typical trip of the trips recorded near the station, simulated with generic
  parameters (``generic-compact-ev``, the median of the bundled compact cars).

Two ways to turn several trips into one consumption figure:

- ``"profile"`` (the thesis's): average the speed profiles sample by sample, then simulate the
  mean trip once. Averaging smooths the accelerations of every trip (their peaks do not line up
  in time), so the mean trip needs less inertial and braking work and the figure is *lower* than
  what the trips themselves use: on the four bundled cycles WLTC, UDDS, HWFET and NEDC with the
  generic car 0.082 against 0.136 kWh/km (-39 %; dissimilar trips of unequal length are the worst
  case, repeated drives of one route smooth less).
- ``"per_trip"``: simulate every trip and average their kWh/km (distance-weighted: total energy
  over total distance, which is what a day of such trips uses per km). This is the unbiased one
  and the default; ``"profile"`` is there to reproduce the thesis.

The output is the vehicles table the station schedule takes: ``vehicle_id``, ``range_km``,
``kwh_per_km``, ``energy_kwh`` and, with ``uncertainty=True``, ``energy_sd_kwh`` (from the
estimated parameters' covariance, propagated through the model, and the trip-to-trip spread).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from ..vehicles.drivetrain import trip_arrays, simulate_arrays
from ..errors import InputError
from ..estimation.measurements import Measurements
from ..estimation.parameters import Characterisation, apply_estimates, characterise, known_params
from ..estimation.state_estimation import estimate_states
from ..units import M_PER_KM
from ..vehicles.population import spread_for, unfitted_interval
from ..vehicles.vehicle import Vehicle, load_vehicle

GENERIC_VEHICLE = "generic-compact-ev"
METHODS = ("per_trip", "profile")


def mean_trip(trips: Sequence[pd.DataFrame | str], dt_s: float = 1.0) -> pd.DataFrame:
    """The averaged speed profile of several trips (thesis 4.2): mean speed at each time step.

    Trips are aligned at their start and resampled to ``dt_s``; a trip that has ended counts as
    standing (speed 0) for the rest, so the mean trip lasts as long as the longest and covers
    the mean distance. Grade and wind are averaged the same way.
    """
    if len(trips) == 0:
        raise InputError("mean_trip: no trips given")
    if not dt_s > 0:
        raise InputError(f"mean_trip: dt_s = {dt_s!r} must be > 0")
    arrays = [trip_arrays(t, origin=f"trip {i}") for i, t in enumerate(trips)]
    duration = max(a[0][-1] - a[0][0] for a in arrays)
    grid = np.arange(0.0, duration + 0.5 * dt_s, dt_s)
    cols = np.zeros((3, len(grid)))
    for t, v, g, w in arrays:
        rel = t - t[0]
        inside = grid <= rel[-1]
        for c, x in enumerate((v, g, w)):
            cols[c] += np.where(inside, np.interp(grid, rel, x), 0.0)
    cols /= len(arrays)
    return pd.DataFrame({"time_s": grid, "speed_mps": cols[0], "grade": cols[1], "wind_mps": cols[2]})


def consumption_kwh_per_km(vehicle: Vehicle | str, trips: Sequence[pd.DataFrame | str], *,
                           method: str = "per_trip", ambient_c: float | None = None) -> float:
    """Battery energy per distance [kWh/km] of ``vehicle`` over ``trips`` (see module docstring).

    ``ambient_c`` [degC]: the expected ambient temperature, which adds the vehicle's HVAC load;
    None leaves HVAC off."""
    veh = load_vehicle(vehicle)
    if method not in METHODS:
        raise InputError(f"method must be one of {METHODS}, got {method!r}")
    if ambient_c is not None and not (isinstance(ambient_c, (int, float, np.floating)) and -60 < ambient_c < 60):
        raise InputError(f"ambient_c = {ambient_c!r} must be a temperature in degC within (-60, 60)")
    if method == "profile":
        res = simulate_arrays(veh, *trip_arrays(mean_trip(trips)), ambient_c=ambient_c)
        if res.distance_m <= 0:
            raise InputError("the mean trip covers no distance")
        return res.kwh_per_km
    runs = [simulate_arrays(veh, *trip_arrays(t, origin=f"trip {i}"), ambient_c=ambient_c) for i, t in enumerate(trips)]
    distance = sum(r.distance_m for r in runs)
    if not len(runs) or distance <= 0:
        raise InputError("the trips cover no distance")
    return sum(r.energy_kwh for r in runs) / (distance / M_PER_KM)


def _trip_of(item) -> pd.DataFrame | str:
    """The speed trace of a history item: a Measurements' *estimated* speed (GPS and wheel speed
    combined by the state estimator; the raw GPS speed's noise adds acceleration work, +1.1 % kWh/km
    on WLTC at logger noise against +0.3 % from the estimate), or a trip itself."""
    if isinstance(item, pd.DataFrame) and {"power_w", "wheel_speed_radps"} <= set(item.columns):
        item = Measurements(table=item)
    if isinstance(item, Measurements):
        table = item.table
        speed = estimate_states(item).states["speed_mps"].to_numpy()
        trip = pd.DataFrame({"time_s": table["time_s"], "speed_mps": np.clip(speed, 0.0, None)})
        if "grade" in table.columns:
            trip["grade"] = table["grade"]
        return trip
    return item


def _consumption_sd(veh: Vehicle, trips, method: str, cov: pd.DataFrame | None) -> float:
    """Standard deviation of kWh/km from the parameters' covariance (delta method, central differences)."""
    if cov is None or cov.empty:
        return 0.0
    names = list(cov.index)
    base = known_params(veh)
    grad = np.empty(len(names))
    for j, n in enumerate(names):
        h = 1e-4 * max(abs(base[n]), 1e-3)
        up = apply_estimates(veh, {n: base[n] + h})
        dn = apply_estimates(veh, {n: max(base[n] - h, 1.0 if n == "sigma" else 0.0)})
        step = (base[n] + h) - max(base[n] - h, 1.0 if n == "sigma" else 0.0)
        grad[j] = (consumption_kwh_per_km(up, trips, method=method)
                   - consumption_kwh_per_km(dn, trips, method=method)) / step
    return float(np.sqrt(max(grad @ cov.to_numpy() @ grad, 0.0)))


def predict_demand(range_km: float | Sequence[float] | pd.DataFrame, vehicle: Vehicle | str | None = None, *,
                   history: Sequence | Mapping[str, Sequence] | None = None,
                   station_trips: Sequence[pd.DataFrame | str] | None = None,
                   kwh_per_km: float | None = None, method: str = "per_trip", uncertainty: bool = False,
                   ambient_c: float | None = None, battery_model=None, confidence: float = 0.95,
                   vehicle_ids: Sequence[str] | None = None, **estimation) -> pd.DataFrame:
    """Energy each driver needs for their range demand [kWh], as a vehicles table.

    Parameters
    ----------
    range_km
        One range [km], a list, or a DataFrame with ``vehicle_id``, ``range_km`` and optionally
        ``vehicle`` (a bundled vehicle name or file per row).
    vehicle
        The vehicle (or generic parameters) when the table has no ``vehicle`` column; default
        ``generic-compact-ev``.
    history
        The vehicle's own trips (power-measured `Measurements`: characterised with the
        two-stage strategy, their speed traces are its typical trip), or a mapping vehicle_id -> such
        trips.
    station_trips
        Trips recorded near the station (DataFrames or cycle names), the typical trips of vehicles
        without history; default the WLTC class 3b.
    kwh_per_km
        A known consumption [kWh/km] instead of simulating (e.g. the thesis's 0.1275).
    method
        ``"per_trip"`` (the mean of each typical trip's consumption) or ``"profile"`` (one mean speed
        profile simulated; the thesis's form).
    uncertainty
        Add ``energy_sd_kwh`` and ``kwh_per_km_sd`` (parameter covariance and trip-to-trip spread,
        combined in quadrature).
    ambient_c
        The expected ambient temperature [degC]: adds the vehicle's HVAC load.
    battery_model
        A [`evopt.estimation.battery_model.BatteryModel`][evopt.estimation.battery_model.BatteryModel] estimated from
        the vehicle's own
        battery-side logs: the energy of ``station_trips`` (at ``ambient_c``) is predicted by it and
        the table gets ``energy_low_kwh`` / ``energy_high_kwh``, the prediction interval at
        ``confidence`` for one drive of that range.
    confidence
        Of the prediction interval (default 0.95): with ``battery_model``, from its parameters and
        trip-level error; for a vehicle with no history (``source == "station_trips"``), from the
        spread of the US EPA population around evopt's unfitted defaults on makes they were not
        fitted on ([`evopt.vehicles.population.unfitted_interval`][evopt.vehicles.population.unfitted_interval]),
        narrower for a vehicle
        calibrated to one published figure
        ([`evopt.vehicles.population.calibrate_to_figure`][evopt.vehicles.population.calibrate_to_figure]).
    vehicle_ids
        Names for the ranges when ``range_km`` is a number or a list (default ``ev0``, ``ev1``, ...).
    **estimation
        Passed to [`evopt.characterise`][evopt.estimation.parameters.characterise] for vehicles with ``history``.

    Returns
    -------
    DataFrame
        ``vehicle_id``, ``range_km``, ``kwh_per_km``, ``energy_kwh``, ``source``, ``method``;
        ``energy_low_kwh`` / ``energy_high_kwh`` (the interval at ``confidence``; NaN where the
        source gives none: a given kWh/km), plus the uncertainty columns; ready to be a station day's
        vehicles table once arrival and departure are added.
    """
    if not 0 < confidence < 1:
        raise InputError(f"confidence = {confidence!r} must be in (0, 1)")
    if battery_model is not None:
        return _predict_with_battery_model(range_km, battery_model, station_trips, ambient_c, confidence, vehicle_ids)
    if method not in METHODS:
        raise InputError(f"method must be one of {METHODS}, got {method!r}")
    table = _demand_table(range_km, vehicle_ids)
    if "vehicle" not in table.columns:
        table["vehicle"] = [vehicle if vehicle is not None else GENERIC_VEHICLE] * len(table)
    histories: Mapping[str, Sequence] = {}
    if isinstance(history, Mapping):
        histories = history
        unknown = sorted(set(map(str, history)) - set(table["vehicle_id"]))
        if unknown:
            raise InputError(f"history given for vehicles {unknown} that are not in the demand table")
    elif history is not None:
        if len(table) != 1:
            raise InputError("a single history needs a single vehicle; pass a mapping vehicle_id -> trips")
        histories = {table["vehicle_id"].iloc[0]: history}

    out = []
    cache: dict = {}
    for _, row in table.iterrows():
        vid = row["vehicle_id"]
        veh = load_vehicle(row["vehicle"])
        cov = None
        trips_hist = histories.get(vid)
        if kwh_per_km is not None:
            if not (np.isfinite(kwh_per_km) and kwh_per_km > 0):
                raise InputError(f"kwh_per_km = {kwh_per_km!r} must be a positive number")
            rate, source, spread, trips = float(kwh_per_km), "given", 0.0, None
        elif trips_hist:
            char: Characterisation = characterise(veh, list(trips_hist), **estimation)
            veh = char.vehicle
            trips = [_trip_of(t) for t in trips_hist]
            rate, source = consumption_kwh_per_km(veh, trips, method=method, ambient_c=ambient_c), "history"
            if uncertainty:
                cov = _fused_covariance(char)
        else:
            if not station_trips:
                raise InputError(f"vehicle {vid!r}: no history and no station_trips to build a typical trip from "
                                 "(or pass kwh_per_km)")
            trips, source = list(station_trips), "station_trips"
            key = (row["vehicle"] if isinstance(row["vehicle"], str) else id(row["vehicle"]), method)
            if key not in cache:
                cache[key] = consumption_kwh_per_km(veh, trips, method=method, ambient_c=ambient_c)
            rate = cache[key]
        rec = {"vehicle_id": vid, "range_km": float(row["range_km"]), "kwh_per_km": rate,
               "energy_kwh": rate * float(row["range_km"]), "source": source,
               "method": "given" if source == "given" else method}
        if source == "station_trips":
            # no logs of this car: how far cars of makes the defaults never saw fall from them
            low, high = unfitted_interval(rec["energy_kwh"], confidence, spread_for(veh))
            rec["energy_low_kwh"], rec["energy_high_kwh"] = float(low), float(high)
        if uncertainty:
            sd_param = _consumption_sd(veh, trips, method, cov) if trips is not None else 0.0
            if source == "station_trips":
                sd_param = float(np.hypot(sd_param, spread_for(veh)["robust_sd"] * rate))
            spread = _trip_spread(veh, trips) if trips is not None and len(trips) > 1 else 0.0
            rec["kwh_per_km_sd"] = float(np.hypot(sd_param, spread))
            rec["energy_sd_kwh"] = rec["kwh_per_km_sd"] * rec["range_km"]
        out.append(rec)
    return pd.DataFrame(out)


def _predict_with_battery_model(range_km, model, station_trips, ambient_c, confidence, vehicle_ids) -> pd.DataFrame:
    if not station_trips:
        raise InputError("battery_model needs station_trips: the typical trips whose energy it predicts")
    if ambient_c is None:
        raise InputError("battery_model needs ambient_c: the expected ambient temperature [degC]")
    table = _demand_table(range_km, vehicle_ids)
    preds = []
    for i, trip in enumerate(station_trips):
        frame = _trip_table(trip, i)
        preds.append(model.predict(frame, ambient_c=float(ambient_c), confidence=confidence))
    energy = sum(p["energy_kwh"] for p in preds)
    distance = sum(p["distance_km"] for p in preds)
    if distance <= 0:
        raise InputError("the station trips cover no distance")
    rate = energy / distance
    # one drive of the range: the trip-level error is relative, the parameters' error scales with it
    rel_sd = float(np.sqrt(sum(p["energy_sd_kwh"] ** 2 for p in preds)) / energy)
    from scipy import stats

    z = float(stats.norm.ppf(0.5 + confidence / 2))
    out = table[["vehicle_id", "range_km"]].copy()
    out["kwh_per_km"] = rate
    out["energy_kwh"] = rate * out["range_km"]
    out["energy_sd_kwh"] = out["energy_kwh"] * rel_sd
    out["energy_low_kwh"] = out["energy_kwh"] - z * out["energy_sd_kwh"]
    out["energy_high_kwh"] = out["energy_kwh"] + z * out["energy_sd_kwh"]
    out["source"] = "battery_model"
    out["method"] = "per_trip"
    return out


def _trip_table(trip, i: int) -> pd.DataFrame:
    from ..vehicles.cycles import as_trip, load_cycle

    frame = load_cycle(trip) if isinstance(trip, str) else as_trip(trip, origin=f"trip {i}")
    out = frame[["time_s", "speed_mps"]].copy()
    if "altitude_m" in (trip.columns if isinstance(trip, pd.DataFrame) else []):
        out["altitude_m"] = trip["altitude_m"].to_numpy()
    return out


def _fused_covariance(char: Characterisation) -> pd.DataFrame | None:
    """Covariance of the parameters the vehicle now carries (last stage B, fused stage A)."""
    last = char.results[-1]
    cov = last.covariance.copy()
    if last.stage == "B" and char.road_load is not None:
        # sigma and f_aero from the fused stage A; mass and f_rc from this trip's stage B
        sd = char.road_load["std_error"]
        idx = list(cov.index) + ["sigma", "f_aero"]
        full = pd.DataFrame(0.0, index=idx, columns=idx)
        full.loc[cov.index, cov.columns] = cov
        full.loc["sigma", "sigma"] = sd["sigma"] ** 2
        full.loc["f_aero", "f_aero"] = sd["f_aero"] ** 2
        return full
    return cov


def _trip_spread(veh: Vehicle, trips) -> float:
    """Standard error of the mean kWh/km from the spread of the trips' own kWh/km."""
    rates = np.array([simulate_arrays(veh, *trip_arrays(t)).kwh_per_km for t in trips])
    return float(np.std(rates, ddof=1) / np.sqrt(len(rates)))


def _demand_table(range_km, vehicle_ids) -> pd.DataFrame:
    if isinstance(range_km, pd.DataFrame):
        table = range_km.copy()
        missing = [c for c in ("vehicle_id", "range_km") if c not in table.columns]
        if missing:
            raise InputError(f"demand table: missing columns {missing}; found {list(table.columns)}")
    else:
        ranges = np.atleast_1d(np.asarray(range_km, dtype=float))
        ids = list(vehicle_ids) if vehicle_ids is not None else [f"ev{i}" for i in range(len(ranges))]
        if len(ids) != len(ranges):
            raise InputError(f"vehicle_ids has {len(ids)} names for {len(ranges)} ranges")
        table = pd.DataFrame({"vehicle_id": ids, "range_km": ranges})
    table["vehicle_id"] = table["vehicle_id"].astype(str)
    dup = table["vehicle_id"][table["vehicle_id"].duplicated()]
    if len(dup):
        raise InputError(f"demand table: duplicate vehicle_id {dup.iloc[0]!r}")
    r = pd.to_numeric(table["range_km"], errors="coerce")
    bad = ~(np.isfinite(r) & (r >= 0))
    if bad.any():
        k = int(np.flatnonzero(bad.to_numpy())[0])
        raise InputError(f"demand table: range_km of vehicle {table['vehicle_id'].iloc[k]!r} is "
                         f"{table['range_km'].tolist()[k]!r}; it must be a number >= 0")
    table["range_km"] = r.astype(float)
    return table.reset_index(drop=True)
