"""Battery-side consumption: a vehicle's parameters from what users log, and a trip's energy with its interval.

What real users log is speed, battery voltage x current, altitude and ambient temperature, not
wheel power. The battery power of a step (mean speed v, acceleration a, grade theta, ambient T) is

    P_batt = v (sigma m a + A + B v + C v^2 + m g sin(theta))       wheel power, traction and regeneration
             + k1 T_m^2                                            copper losses (motor torque T_m)
             + p0 + h_heat max(T_heat - T, 0) + h_cool max(T - T_cool, 0)   auxiliaries and HVAC
             + w_up max(T_heat - T, 0) / 600 s in a trip's first 600 s         the cabin's warm-up [J/K]

with m known. It is linear in p = (sigma, A, B, C, k1, c_conv, p0, h_heat, h_cool, w_up) (c_conv: a
conversion loss proportional to |wheel power|), so the estimator is one
weighted linear least-squares problem (a cvxpy problem, :func:`evopt.estimation.lsq.solve_weighted`) over
windows of consecutive steps (sums of the balance over ``window_s``, so that the time alignment of
power and speed does not matter inside a window). Losses linear in motor speed (k2 w, k3 w^2: bearing
and iron losses) are proportional to v and v^2 and so are the same columns as A and B: they are
part of the road load *as seen from the battery*, which is what the battery pays. Friction braking
is handled explicitly: steps where the wheel power is below the regeneration limit (``regen_cap_w``,
the largest recuperation the logs show) or the deceleration beyond ``friction_decel_mps2`` are left
out of the windows, and the prediction caps the recuperated power at the limit. The motor torque is
the model's own (F_wheel r / i_g, iterated to a fixed point), so that training and prediction use the
same inputs: a trip to predict has no power or torque signal.

Stage B on the same inputs, :func:`estimate_battery_mass`, estimates one trip's mass (load,
passengers) with the rest of the model known.

A trip's predicted energy carries a prediction interval from the parameters' covariance (the
energy is linear in them) and the trip-to-trip model error, estimated by leaving each training
trip out in turn (the spread of those trips' relative errors).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pandas as pd
from scipy import stats

from .lsq import solve_weighted
from ..errors import InputError
from ..io import TripLog
from ..units import G_MPS2, J_PER_KWH
from ..vehicles.vehicle import Vehicle, load_vehicle

PARAMETERS = ("sigma", "road_load_a_n", "road_load_b_n_per_mps", "road_load_c_n_per_mps2", "copper_w_per_nm2",
              "conversion_loss", "base_w", "heating_w_per_k", "cooling_w_per_k", "warmup_j_per_k")
#: the cabin's warm-up (heating degrees x J/K) is spread over the first WARMUP_S of a trip
WARMUP_S = 600.0
#: heating below, cooling above these ambient temperatures [degC] (cabin comfort band)
HEAT_BELOW_C, COOL_ABOVE_C = 18.0, 24.0


@dataclass(frozen=True)
class Steps:
    """Per-step regressors of a trip (module docstring): one row per step k-1 -> k."""

    dt: np.ndarray
    v: np.ndarray
    a: np.ndarray
    sin: np.ndarray
    ambient: np.ndarray
    power: np.ndarray | None  # battery power [W], when logged


def trip_steps(trip: TripLog | pd.DataFrame, ambient_c: float | None = None, *, smooth_s: float = 30.0) -> Steps:
    """Steps of a trip log (or a trip table with ``time_s``, ``speed_mps``, optional ``altitude_m``).

    Altitude is smoothed over ``smooth_s`` (loggers quantise it to 1 m) before the grade is taken
    over the distance driven. ``ambient_c`` overrides (or supplies) the ambient temperature.
    """
    table = trip.table if isinstance(trip, TripLog) else trip
    name = trip.name if isinstance(trip, TripLog) else "trip"
    for col in ("time_s", "speed_mps"):
        if col not in table:
            raise InputError(f"{name}: missing column {col!r}")
    t = table["time_s"].to_numpy(float)
    v = table["speed_mps"].to_numpy(float)
    if len(t) < 3 or (np.diff(t) <= 0).any():
        raise InputError(f"{name}: time_s must increase over at least 3 rows")
    dt = np.diff(t)
    vb = 0.5 * (v[1:] + v[:-1])
    a = np.diff(v) / dt
    if "altitude_m" in table:
        width = max(1, int(round(smooth_s / float(np.median(dt)))))
        alt = table["altitude_m"].rolling(width, center=True, min_periods=1).mean().to_numpy(float)
        dist = vb * dt
        sin = np.where(dist > 0.5, np.diff(alt) / np.maximum(dist, 0.5), 0.0)
        sin = np.clip(sin, -0.3, 0.3)
    else:
        sin = np.zeros(len(dt))
    if ambient_c is not None:
        amb = np.full(len(dt), float(ambient_c))
    elif "ambient_c" in table:
        amb = table["ambient_c"].to_numpy(float)[1:]
    else:
        raise InputError(f"{name}: no ambient temperature: give ambient_c")
    power = table["battery_power_w"].to_numpy(float)[1:] if "battery_power_w" in table else None
    return Steps(dt=dt, v=vb, a=a, sin=sin, ambient=amb, power=power)


@dataclass(frozen=True)
class BatteryModel:
    """A vehicle's battery-side consumption model (module docstring), with its uncertainty.

    Attributes
    ----------
    params
        Series over :data:`PARAMETERS`
    covariance
        Their covariance
    trip_rel_sd
        The trip-level model error (relative sd of a trip's energy) from leave-one-trip-out
    regen_cap_w
        The largest recuperated battery power [W]
    flags
        Parameter -> reason (implausible, not identified).
    vehicle
        Mass, wheel radius and gear ratio come from it.
    """

    vehicle: Vehicle
    params: pd.Series
    covariance: pd.DataFrame
    trip_rel_sd: float
    regen_cap_w: float
    friction_decel_mps2: float
    J: float
    dof: float
    windows: int
    trips: int
    flags: dict[str, str] = field(default_factory=dict)
    loo: pd.DataFrame | None = field(default=None, repr=False)

    def columns(self, s: Steps, params: pd.Series | None = None) -> np.ndarray:
        """The regressors of each step (W per unit of each parameter), torque from ``params``."""
        return _columns(s, self.vehicle, self.params if params is None else params)

    def power_w(self, s: Steps) -> np.ndarray:
        """Modelled battery power of each step [W], recuperation capped at ``regen_cap_w``."""
        X = self.columns(s)
        m = self.vehicle.mass_kg
        return np.maximum(X @ self.params.to_numpy() + m * G_MPS2 * s.sin * s.v, -self.regen_cap_w)

    def predict(self, trip: TripLog | pd.DataFrame, ambient_c: float | None = None, *,
                confidence: float = 0.95) -> dict:
        """Battery energy of a trip [kWh] from its speed, altitude and ambient temperature only.

        Returns energy_kwh, energy_sd_kwh (parameters and trip-level model error combined),
        low_kwh, high_kwh (the prediction interval at ``confidence``), param_sd_kwh, distance_km.
        """
        if not 0 < confidence < 1:
            raise InputError(f"confidence = {confidence!r} must be in (0, 1)")
        s = trip_steps(trip, ambient_c)
        p = self.power_w(s)
        energy = float(np.sum(p * s.dt) / J_PER_KWH)
        X = self.columns(s)
        free = p > -self.regen_cap_w  # capped steps do not move with the parameters
        g = (X[free] * s.dt[free, None]).sum(axis=0) / J_PER_KWH
        var_p = float(g @ self.covariance.to_numpy() @ g)
        sd = float(np.sqrt(var_p + (self.trip_rel_sd * energy) ** 2))
        z = float(stats.norm.ppf(0.5 + confidence / 2))
        return {"energy_kwh": energy, "energy_sd_kwh": sd, "low_kwh": energy - z * sd, "high_kwh": energy + z * sd,
                "param_sd_kwh": float(np.sqrt(var_p)), "distance_km": float(np.sum(s.v * s.dt) / 1e3)}

    def table(self) -> pd.DataFrame:
        """Estimates, standard errors and flags."""
        se = np.sqrt(np.diag(self.covariance.to_numpy()))
        return pd.DataFrame({"estimate": self.params, "std_error": se,
                             "flag": pd.Series(self.flags, dtype=object).reindex(self.params.index).fillna("")})


def _columns(s: Steps, veh: Vehicle, params: pd.Series) -> np.ndarray:
    m, r, ig = veh.mass_kg, veh.wheel_radius_m, veh.gear_ratio
    force = (params["sigma"] * m * s.a + params["road_load_a_n"] + params["road_load_b_n_per_mps"] * s.v
             + params["road_load_c_n_per_mps2"] * s.v ** 2 + m * G_MPS2 * s.sin)
    torque = np.where(s.v > 0.1, force * r / ig, 0.0)
    moving = s.v > 0.1
    elapsed = np.cumsum(s.dt)
    warm = np.where(elapsed <= WARMUP_S, np.maximum(HEAT_BELOW_C - s.ambient, 0.0) / WARMUP_S, 0.0)
    return np.column_stack([
        m * s.a * s.v, np.where(moving, s.v, 0.0), s.v ** 2, s.v ** 3, torque ** 2, np.abs(force * s.v) * moving,
        np.ones_like(s.v),
        np.maximum(HEAT_BELOW_C - s.ambient, 0.0), np.maximum(s.ambient - COOL_ABOVE_C, 0.0), warm])


def nominal_params(vehicle: Vehicle) -> pd.Series:
    """The vehicle's own parameters in the battery-side form (the start of the fixed point)."""
    a, b, c = vehicle.road_load  # coast-down coefficients, or the thesis form's exact image
    return pd.Series({"sigma": vehicle.sigma, "road_load_a_n": a,
                      "road_load_b_n_per_mps": b, "road_load_c_n_per_mps2": c,
                      "copper_w_per_nm2": 0.0, "conversion_loss": 0.0, "base_w": vehicle.aux_power_w, "heating_w_per_k": 0.0,
                      "cooling_w_per_k": 0.0, "warmup_j_per_k": 0.0})


def _windows(s: Steps, veh: Vehicle, params: pd.Series, regen_cap_w: float, friction_decel: float,
             window_s: float) -> tuple[np.ndarray, np.ndarray]:
    X = _columns(s, veh, params)
    m = veh.mass_kg
    y = s.power - m * G_MPS2 * s.sin * s.v
    wheel = X[:, :4] @ params.to_numpy()[:4] + m * G_MPS2 * s.sin * s.v  # the first 4 columns: wheel power
    keep = (wheel > -regen_cap_w) & (s.a > -friction_decel)
    return _window_sums(s, X, y, keep, window_s)


def _window_sums(s: Steps, X: np.ndarray, y: np.ndarray, keep: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Sums of X dt and y dt over windows of ``window_s``, without the windows holding a step not kept.

    A window with a friction-braking step is dropped whole: cutting the step out would keep the
    window's acceleration and drop its braking, and bias sigma up (selection on the regressor).
    """
    block = np.floor(np.cumsum(s.dt) / window_s).astype(int)
    nb = block.max() + 1
    clean = np.bincount(block, weights=(~keep).astype(float), minlength=nb) == 0
    Xw = np.array([np.bincount(block, weights=X[:, j] * s.dt, minlength=nb) for j in range(X.shape[1])]).T
    yw = np.bincount(block, weights=y * s.dt, minlength=nb)
    return Xw[clean], yw[clean]


def estimate_battery_model(logs: Sequence[TripLog], vehicle: Vehicle | str, *, window_s: float = 30.0,
                           regen_cap_w: float | None = None, friction_decel_mps2: float = 1.3,
                           iterations: int = 3, leave_one_out: bool = True, solver: str | None = None,
                           confidence: float = 0.95, trip_weights: str = "equal") -> BatteryModel:
    """Estimate the battery-side model of a vehicle from its trip logs (module docstring).

    Parameters
    ----------
    logs
        :class:`evopt.io.TripLog` with battery power, speed, ambient temperature (altitude
        optional).
    vehicle
        Gives the mass (known), wheel radius and gear ratio, and the start.
    regen_cap_w
        The largest recuperated power [W]; default: the 0.1 % quantile of the logged battery power
        (the recuperation the car actually reached).
    friction_decel_mps2
        Steps braking harder than this are left out (friction brakes share them).
    trip_weights
        ``"equal"`` (every trip the same total weight) or ``"windows"`` (every window).
    leave_one_out
        Also estimate the trip-level model error by refitting without each trip (needs 3 or more
        trips); otherwise ``trip_rel_sd`` is 0 and intervals hold parameters only.
    window_s
        Length of the regression windows [s] (default 30): the energy balance is summed over each
        window, so that the time alignment of power and speed does not matter inside it.
    iterations
        Fits with the losses re-linearised at the previous fit's parameters (default 3).
    solver
        The cvxpy solver (default Clarabel).
    confidence
        Of the parameters' confidence intervals (default 0.95).

    Returns
    -------
    BatteryModel
    """
    veh = load_vehicle(vehicle)
    logs = list(logs)
    if len(logs) < 2:
        raise InputError(f"estimate_battery_model: {len(logs)} trip logs; at least 2 (at different ambient "
                         "temperatures, for the HVAC terms) are needed")
    steps = []
    for log in logs:
        if not isinstance(log, TripLog):
            raise InputError(f"estimate_battery_model: expected evopt.io.TripLog, got {type(log).__name__}")
        s = trip_steps(log)
        if s.power is None:
            raise InputError(f"{log.name}: no battery_power_w column: a battery-side estimate needs the battery power")
        steps.append(s)
    if regen_cap_w is None:
        regen_cap_w = float(-np.quantile(np.concatenate([s.power for s in steps]), 0.001))
    if not regen_cap_w > 0:
        raise InputError(f"regen_cap_w = {regen_cap_w!r} must be > 0 (the logs show no recuperation)")
    if trip_weights not in ("equal", "windows"):
        raise InputError(f"trip_weights = {trip_weights!r} must be 'equal' or 'windows'")
    fit, params, cov, J, dof, n = _fit(steps, veh, regen_cap_w, friction_decel_mps2, window_s, iterations, solver,
                                       trip_weights)
    flags = _flags(params, cov, veh, fit)
    model = BatteryModel(vehicle=veh, params=params, covariance=cov, trip_rel_sd=0.0, regen_cap_w=regen_cap_w,
                         friction_decel_mps2=friction_decel_mps2, J=J, dof=dof, windows=n, trips=len(logs), flags=flags)
    if not leave_one_out or len(logs) < 3:
        return model
    rows = []
    for i, log in enumerate(logs):
        _, p_i, c_i, *_ = _fit(steps[:i] + steps[i + 1:], veh, regen_cap_w, friction_decel_mps2, window_s,
                               iterations, solver, trip_weights)
        sub = BatteryModel(vehicle=veh, params=p_i, covariance=c_i, trip_rel_sd=0.0, regen_cap_w=regen_cap_w,
                           friction_decel_mps2=friction_decel_mps2, J=0.0, dof=0.0, windows=0, trips=len(logs) - 1)
        pred = sub.predict(log, confidence=confidence)
        rows.append({"trip": log.name, "energy_kwh": log.energy_kwh, "predicted_kwh": pred["energy_kwh"],
                     "param_sd_kwh": pred["param_sd_kwh"]})
    loo = pd.DataFrame(rows)
    loo["rel_error"] = loo.predicted_kwh / loo.energy_kwh - 1
    # the trip-level model error beyond what the parameters' uncertainty explains
    extra = np.maximum(loo.rel_error ** 2 - (loo.param_sd_kwh / loo.energy_kwh) ** 2, 0.0)
    rel_sd = float(np.sqrt(np.mean(extra)))
    return BatteryModel(vehicle=veh, params=params, covariance=cov, trip_rel_sd=rel_sd, regen_cap_w=regen_cap_w,
                        friction_decel_mps2=friction_decel_mps2, J=J, dof=dof, windows=n, trips=len(logs), flags=flags,
                        loo=loo)


def _fit(steps, veh, regen_cap_w, friction_decel, window_s, iterations, solver, trip_weights="equal"):
    params = nominal_params(veh)
    for _ in range(max(1, iterations)):
        parts = [_windows(s, veh, params, regen_cap_w, friction_decel, window_s) for s in steps]
        X = np.vstack([p[0] for p in parts])
        y = np.concatenate([p[1] for p in parts])
        if trip_weights == "equal":
            # every trip weighs the same, whatever its length: a trip, not a window, is what is
            # predicted (measured on the 60 real drives: 9.3 % against 9.5 % error, 95 % against
            # 93 % coverage, two-fold)
            w = np.concatenate([np.full(len(p[1]), 1.0 / np.sqrt(max(len(p[1]), 1))) for p in parts])
        else:
            w = np.ones(len(y))
        # the noise scale is estimated from the residuals (J / dof)
        fit = solve_weighted(X, y, w, names=PARAMETERS, solver=solver, context="battery-side stage A")
        params = pd.Series(fit.p, index=list(PARAMETERS))
    dof = len(y) - len(PARAMETERS)
    scale = fit.J / dof if dof > 0 else np.inf
    cov = pd.DataFrame(fit.cov_unscaled * scale, index=list(PARAMETERS), columns=list(PARAMETERS))
    return fit, params, cov, fit.J, float(dof), len(y)


#: what road cars have, battery side: sigma; A, C relative to the vehicle's nominal; copper and base loads
PLAUSIBLE = {"sigma": (1.0, 1.2), "road_load_a_n": (0.3, 3.0), "road_load_c_n_per_mps2": (0.5, 2.0),
             "copper_w_per_nm2": (0.0, 5.0), "conversion_loss": (0.0, 0.4), "base_w": (0.0, 3000.0), "heating_w_per_k": (0.0, 1000.0),
             "cooling_w_per_k": (0.0, 1000.0), "warmup_j_per_k": (0.0, 1e6)}


def _flags(params: pd.Series, cov: pd.DataFrame, veh: Vehicle, fit) -> dict[str, str]:
    nominal = nominal_params(veh)
    se = np.sqrt(np.diag(cov.to_numpy()))
    flags = {}
    for j, name in enumerate(PARAMETERS):
        value = float(params[name])
        if name in PLAUSIBLE:
            lo, hi = PLAUSIBLE[name]
            relative = name in ("road_load_a_n", "road_load_c_n_per_mps2")
            x = value / float(nominal[name]) if relative else value
            if not lo <= x <= hi:
                what = f"{x:.3g} x the vehicle's nominal" if relative else f"{value:.4g}"
                flags[name] = f"implausible: {name} = {what}, outside [{lo:g}, {hi:g}]"
                continue
        if se[j] > 0.5 * abs(value) and name not in ("heating_w_per_k", "cooling_w_per_k", "road_load_b_n_per_mps",
                                                     "warmup_j_per_k"):
            flags[name] = f"not identified by these logs: standard error {se[j]:.3g} for {value:.3g}"
    return flags


@dataclass(frozen=True)
class MassEstimate:
    """Battery-side stage B: one trip's mass [kg] with its standard error and flags."""

    trip: str
    mass_kg: float
    std_error_kg: float
    windows: int
    flags: dict[str, str] = field(default_factory=dict)

    def ci(self, confidence: float = 0.95) -> tuple[float, float]:
        z = float(stats.norm.ppf(0.5 + confidence / 2))
        return self.mass_kg - z * self.std_error_kg, self.mass_kg + z * self.std_error_kg


def estimate_battery_mass(log: TripLog, model: BatteryModel, *, window_s: float = 10.0, iterations: int = 3,
                          solver: str | None = None) -> MassEstimate:
    """Battery-side stage B: the mass of one trip (load, passengers) with the rest of ``model`` known.

    P_batt = m (sigma a + g sin(theta)) v + the model's other terms, whose copper loss depends on m
    through the motor torque: a one-parameter linear LS (a cvxpy problem) on the windows of the
    trip, iterated to a fixed point from the model's mass. Friction-braking windows are left out
    as in :func:`estimate_battery_model`.
    """
    if not isinstance(model, BatteryModel):
        raise InputError(f"estimate_battery_mass: expected a BatteryModel, got {type(model).__name__}")
    s = trip_steps(log)
    if s.power is None:
        raise InputError(f"{log.name}: no battery_power_w column: a battery-side estimate needs the battery power")
    mass = model.vehicle.mass_kg
    p = model.params
    for _ in range(max(1, iterations)):
        veh = model.vehicle.replace(mass_kg=mass)
        X = _columns(s, veh, p)
        per_kg = p["sigma"] * s.a * s.v + G_MPS2 * s.sin * s.v
        rest = X[:, 1:] @ p.to_numpy()[1:]  # every term but the inertial one (which carries m)
        wheel = mass * per_kg + X[:, 1:4] @ p.to_numpy()[1:4]
        keep = (wheel > -model.regen_cap_w) & (s.a > -model.friction_decel_mps2)
        zw, yw = _window_sums(s, per_kg[:, None], s.power - rest, keep, window_s)
        fit = solve_weighted(zw, yw, np.ones(len(yw)), names=("mass_kg",), solver=solver,
                             context=f"battery-side stage B ({log.name})")
        mass = float(fit.p[0])
    dof = max(len(yw) - 1, 1)
    se = float(np.sqrt(fit.cov_unscaled[0, 0] * fit.J / dof))
    flags = {}
    ratio = mass / model.vehicle.mass_kg
    if not 0.5 <= ratio <= 2.0:
        flags["mass_kg"] = (f"implausible: mass {mass:.0f} kg is {ratio:.2g} x the vehicle's nominal "
                            f"{model.vehicle.mass_kg:.0f} kg (allowed 0.5-2 x)")
    elif se > 0.2 * mass:
        flags["mass_kg"] = f"not identified by this trip: standard error {se:.0f} kg (too little acceleration or grade)"
    return MassEstimate(trip=log.name, mass_kg=mass, std_error_kg=se, windows=len(yw), flags=flags)
