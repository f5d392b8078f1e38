"""Battery-side consumption: a vehicle's parameters from what users log, and a trip's energy with its interval.

What real users log is speed, battery voltage x current, altitude and ambient temperature, not
wheel power. The battery power of a step (mean speed v, acceleration a, grade theta, ambient T) is

    P_batt = v (sigma (m + dm) a + f_r (A + B v) + f_a C v^2 + (m + dm) g sin(theta))   wheel power
             + k1 T_m^2                                            copper losses (motor torque T_m)
             + (c_conv + c_cold max(20 - T, 0)) |P_wheel|          conversion losses, more in the cold
             + p0 + h_heat max(T_heat - T, 0) + h_cool max(T - T_cool, 0)   auxiliaries and HVAC
             + w_up max(T_heat - T, 0) / 600 s in a trip's first 600 s         the cabin's warm-up [J/K]

with m known, a payload dm beyond it, and the road load at the ambient temperature (f_r, f_a: the
simulation's ISO 28580 tyre and air-density factors). It is linear in p = (sigma, A, B, C, k1,
c_conv, p0, h_heat, h_cool, w_up, c_cold, dm) once the torque and the payload's inertia are taken at
the previous iterate, so the estimator is one
weighted linear least-squares problem (a cvxpy problem, `evopt.estimation.lsq.solve_weighted`) over
windows of consecutive steps (sums of the balance over ``window_s``, so that the time alignment of
power and speed does not matter inside a window). Losses linear in motor speed (k2 w, k3 w^2: bearing
and iron losses) are proportional to v and v^2 and so are the same columns as A and B: they are
part of the road load *as seen from the battery*, which is what the battery pays. Friction braking
is handled explicitly: steps where the wheel power is below the regeneration limit (``regen_cap_w``,
the largest recuperation the logs show) or the deceleration beyond ``friction_decel_mps2`` are left
out of the windows, and the prediction caps the recuperated power at the limit. The motor torque is
the model's own (F_wheel r / i_g, iterated to a fixed point), so that training and prediction use the
same inputs: a trip to predict has no power or torque signal.

Stage B on the same inputs, [`estimate_battery_mass`][evopt.estimation.battery_model.estimate_battery_mass], estimates
one trip's mass (load,
passengers) with the rest of the model known.

A trip's predicted energy carries a prediction interval from the parameters' covariance (the
energy is linear in them) and the trip-to-trip model error, estimated by leaving each training
trip out in turn (the spread of those trips' relative errors).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
import pandas as pd
from scipy import stats

from .lsq import solve_weighted
from ..errors import InputError
from ..io import TripLog
from ..units import G_MPS2, J_PER_KWH
from ..vehicles.drivetrain import road_load_factors
from ..vehicles.vehicle import Vehicle, load_vehicle

PARAMETERS = ("sigma", "road_load_a_n", "road_load_b_n_per_mps", "road_load_c_n_per_mps2", "copper_w_per_nm2",
              "conversion_loss", "base_w", "heating_w_per_k", "cooling_w_per_k", "warmup_j_per_k", "cold_loss_per_k", "payload_kg")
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
        Series over `PARAMETERS`
    covariance
        Their covariance
    trip_rel_sd
        The trip-level model error (relative sd of a trip's energy) from leave-one-trip-out
    regen_cap_w
        The largest recuperated battery power [W]
    flags
        Parameter -> reason (implausible, not identified, the prior's).
    prior_weight
        Per parameter, the share of its posterior precision from the prior (0: the data alone; NaN: no
        prior or fixed).
    prior, fixed
        The prior used (None: plain least squares) and the parameters held at given values.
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
    prior_weight: pd.Series | None = field(default=None, repr=False)
    prior: "BatteryPrior | None" = field(default=None, repr=False)
    fixed: dict[str, float] = field(default_factory=dict, repr=False)

    def columns(self, s: Steps, params: pd.Series | None = None) -> np.ndarray:
        """The regressors of each step (W per unit of each parameter), torque from ``params``."""
        return regressor_columns(s, self.vehicle, self.params if params is None else params)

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
        """Estimates, standard errors, the prior (mean, sd, weight) and flags; a fixed parameter says so."""
        se = np.sqrt(np.diag(self.covariance.to_numpy()))
        idx = self.params.index
        prior_mean = self.prior.mean.reindex(idx) if self.prior is not None else pd.Series(np.nan, index=idx)
        prior_sd = self.prior.sd.reindex(idx) if self.prior is not None else pd.Series(np.nan, index=idx)
        weight = self.prior_weight.reindex(idx) if self.prior_weight is not None else pd.Series(np.nan, index=idx)
        flags = pd.Series(self.flags, dtype=object).reindex(idx).fillna("")
        for name in self.fixed:
            flags[name] = "fixed"
        return pd.DataFrame({"estimate": self.params, "std_error": se, "prior_mean": prior_mean,
                             "prior_sd": prior_sd, "prior_weight": weight, "flag": flags})


def regressor_columns(s: Steps, veh: Vehicle, params: pd.Series) -> np.ndarray:
    """The battery model's regressors at each step (one column per `PARAMETERS` entry, in W
    per unit of the parameter): the battery power is ``regressor_columns(...) @ params`` plus the
    grade's work."""
    m, r, ig = veh.mass_kg, veh.wheel_radius_m, veh.gear_ratio
    load = float(params.get("payload_kg", 0.0))
    # the road load at the ambient temperature, as the simulation takes it (tyres by ISO 28580, air by density)
    f_roll, f_air = road_load_factors(veh, s.ambient)
    force = (params["sigma"] * (m + load) * s.a + f_roll * (params["road_load_a_n"] + params["road_load_b_n_per_mps"] * s.v)
             + f_air * params["road_load_c_n_per_mps2"] * s.v ** 2 + (m + load) * G_MPS2 * s.sin)
    torque = np.where(s.v > 0.1, force * r / ig, 0.0)
    moving = s.v > 0.1
    elapsed = np.cumsum(s.dt)
    warm = np.where(elapsed <= WARMUP_S, np.maximum(HEAT_BELOW_C - s.ambient, 0.0) / WARMUP_S, 0.0)
    return np.column_stack([
        m * s.a * s.v, f_roll * np.where(moving, s.v, 0.0), f_roll * s.v ** 2, f_air * s.v ** 3, torque ** 2,
        np.abs(force * s.v) * moving,
        np.ones_like(s.v),
        np.maximum(HEAT_BELOW_C - s.ambient, 0.0), np.maximum(s.ambient - COOL_ABOVE_C, 0.0), warm,
        # the drive's own losses grow in the cold (battery resistance, lubricants): per kelvin below 20 degC
        np.abs(force * s.v) * moving * np.maximum(20.0 - s.ambient, 0.0),
        # the payload beyond the vehicle's mass: its inertia (at the current sigma) and its weight on the grade
        (params["sigma"] * s.a + G_MPS2 * s.sin) * s.v])


def nominal_params(vehicle: Vehicle) -> pd.Series:
    """The vehicle's own parameters in the battery-side form (the start of the fixed point)."""
    a, b, c = vehicle.road_load  # coast-down coefficients, or the thesis form's exact image
    return pd.Series({"sigma": vehicle.sigma, "road_load_a_n": a,
                      "road_load_b_n_per_mps": b, "road_load_c_n_per_mps2": c,
                      "copper_w_per_nm2": 0.0, "conversion_loss": 0.0, "base_w": vehicle.aux_power_w, "heating_w_per_k": 0.0,
                      "cooling_w_per_k": 0.0, "warmup_j_per_k": 0.0, "cold_loss_per_k": 0.0, "payload_kg": 0.0})


#: the US EPA battery-electric population bundled with evopt (365 unflagged configurations): robust
#: relative spread of the coast-down A and C, and the spread of B / (m g) (median 1.4e-4, 2.5-97.5 %
#: -4e-5 .. 3e-4 s/m); tools/fit_population_defaults.py prints them
POPULATION_SPREAD = {"a_rel_sd": 0.21, "b_sd_per_mg": 1.5e-4, "c_rel_sd": 0.24}
#: the priors every estimator shares: sigma (single-reduction EVs, 1.03-1.10), the standby draw's and the
#: mass's (or payload's) sd, and the HVAC slopes' sd (+-100 %, at least this)
PRIOR_SIGMA = (1.065, 0.035)
PRIOR_STANDBY_SD_W = 200.0
PRIOR_MASS_SD_KG = 100.0
PRIOR_HVAC_MIN_SD_W_PER_K = 50.0


@dataclass(frozen=True)
class BatteryPrior:
    """Gaussian priors on the battery-side parameters: a mean and a standard deviation each.

    A parameter whose sd is ``inf`` (or that is not in ``sd``) has no prior. ``source`` says where
    each came from. [`default_prior`][evopt.estimation.battery_model.default_prior] gives the one evopt uses.
    """

    mean: pd.Series
    sd: pd.Series
    source: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in self.sd.index:
            if name not in PARAMETERS:
                raise InputError(f"BatteryPrior: unknown parameter {name!r}; known: {list(PARAMETERS)}")
            sd = float(self.sd[name])
            if not sd > 0:
                raise InputError(f"BatteryPrior: {name} sd = {sd!r} must be > 0 (inf: no prior)")
            if np.isfinite(sd) and not np.isfinite(float(self.mean.get(name, np.nan))):
                raise InputError(f"BatteryPrior: {name} needs a finite mean")


def default_prior(vehicle: Vehicle) -> BatteryPrior:
    """evopt's priors for a vehicle: what cars in general have, centred on this vehicle's own values.

    sigma 1.065 +- 0.035 (single-reduction EVs: 1.03-1.10); A, B, C the vehicle's road load (its
    coast-down, or the thesis form's image) with the US EPA population's spread
    (`POPULATION_SPREAD`); the copper loss of the operating-point model scaled to this motor
    (+- 100 %); a conversion loss 0.15 +- 0.10 of |wheel power| (the chain defaults: 11.7 % on
    traction, 29 % on recuperation); the standby draw ``aux_power_w`` +- 200 W; the HVAC slopes of
    `evopt.SHARED_DEFAULTS` +- 100 %; no prior on the warm-up; a payload beyond the vehicle's
    mass of 0 +- 100 kg (passengers, luggage, a logger), which keeps sigma from absorbing a wrong mass.
    """
    a, b, c = vehicle.road_load
    mg = vehicle.mass_kg * G_MPS2
    k_cu = vehicle.loss_copper_share * vehicle.motor_max_power_w / vehicle.motor_max_torque_nm ** 2
    mean = pd.Series({"sigma": PRIOR_SIGMA[0], "road_load_a_n": a, "road_load_b_n_per_mps": b, "road_load_c_n_per_mps2": c,
                      "copper_w_per_nm2": k_cu, "conversion_loss": 0.15, "base_w": vehicle.aux_power_w,
                      "heating_w_per_k": vehicle.hvac_heating_w_per_k, "cooling_w_per_k": vehicle.hvac_cooling_w_per_k,
                      "warmup_j_per_k": 0.0, "cold_loss_per_k": 0.0, "payload_kg": 0.0})
    sd = pd.Series({"sigma": PRIOR_SIGMA[1], "road_load_a_n": POPULATION_SPREAD["a_rel_sd"] * a,
                    "road_load_b_n_per_mps": POPULATION_SPREAD["b_sd_per_mg"] * mg,
                    "road_load_c_n_per_mps2": POPULATION_SPREAD["c_rel_sd"] * c, "copper_w_per_nm2": max(k_cu, 1e-3),
                    "conversion_loss": 0.10, "base_w": PRIOR_STANDBY_SD_W,
                    "heating_w_per_k": max(vehicle.hvac_heating_w_per_k, PRIOR_HVAC_MIN_SD_W_PER_K),
                    "cooling_w_per_k": max(vehicle.hvac_cooling_w_per_k, PRIOR_HVAC_MIN_SD_W_PER_K),
                    "warmup_j_per_k": np.inf,
                    "cold_loss_per_k": 0.005, "payload_kg": PRIOR_MASS_SD_KG})
    source = {"sigma": "single-reduction EVs (1.03-1.10)",
              "road_load_a_n": "the vehicle's road load, US EPA population spread",
              "road_load_b_n_per_mps": "the vehicle's road load, US EPA population spread",
              "road_load_c_n_per_mps2": "the vehicle's road load, US EPA population spread",
              "copper_w_per_nm2": "operating-point copper loss scaled to the motor (BMW i3 logs)",
              "conversion_loss": "chain defaults (US EPA population)", "base_w": "aux_power_w (BMW i3 standstill)",
              "heating_w_per_k": "SHARED_DEFAULTS (BMW i3 HVAC logs)", "cooling_w_per_k": "SHARED_DEFAULTS (BMW i3 HVAC logs)",
              "warmup_j_per_k": "none", "cold_loss_per_k": "0 +- 0.5 %/K (cells and lubricants in the cold)",
              "payload_kg": "the vehicle's mass, +- a passenger or luggage"}
    return BatteryPrior(mean=mean, sd=sd, source=source)


def _windows(s: Steps, veh: Vehicle, params: pd.Series, regen_cap_w: float, friction_decel: float,
             window_s: float) -> tuple[np.ndarray, np.ndarray]:
    X = regressor_columns(s, veh, params)
    m = veh.mass_kg
    y = s.power - m * G_MPS2 * s.sin * s.v
    # wheel power: the first 4 columns, the grade and the payload
    wheel = X[:, :4] @ params.to_numpy()[:4] + m * G_MPS2 * s.sin * s.v + X[:, -1] * float(params["payload_kg"])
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
                           confidence: float = 0.95, trip_weights: str = "equal",
                           prior: BatteryPrior | str | None = "default", fixed: dict[str, float] | None = None,
                           hvac: str = "on") -> BatteryModel:
    """Estimate the battery-side model of a vehicle from its trip logs (module docstring).

    With a prior (the default, [`default_prior`][evopt.estimation.battery_model.default_prior]) the estimate is the
    maximum a posteriori one:
    one weighted least-squares problem (a cvxpy problem) whose rows are the logs' windows and, for
    each parameter with a prior, one row (p_j - mean_j) / sd_j, the windows' noise scale estimated
    from their residuals. ``BatteryModel.prior_weight`` says how much of each estimate is the prior
    (the share of its posterior precision that the prior gives: 0 = the data alone, 1 = the prior).

    Parameters
    ----------
    logs
        [`evopt.io.TripLog`][evopt.io.trip_logs.TripLog] with battery power, speed, ambient temperature (altitude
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
    prior
        ``"default"`` ([`default_prior`][evopt.estimation.battery_model.default_prior] of ``vehicle``), a
        [`BatteryPrior`][evopt.estimation.battery_model.BatteryPrior], or None (plain
        least squares: every parameter from the data alone).
    fixed
        Parameters held at given values, by name (`PARAMETERS`), e.g. ``{"warmup_j_per_k": 0}``.
    hvac
        ``"on"`` (default: the HVAC terms are estimated, the drive's own cold loss held at 0: the heating
        slope carries it) or ``"off"`` (heating, cooling and warm-up held at 0: a dynamometer log, logs
        at one ambient temperature, or logs whose HVAC power is taken out; the drive's cold loss
        ``cold_loss_per_k`` is then estimated).

    Returns
    -------
    BatteryModel
        The fitted battery-side parameters with their covariance, the per-trip spread, flags and (if asked) the leave-one-out errors.
    """
    veh = load_vehicle(vehicle)
    logs = list(logs)
    if hvac not in ("on", "off"):
        raise InputError(f"hvac = {hvac!r} must be 'on' or 'off'")
    fixed = dict(fixed or {})
    unknown = sorted(set(fixed) - set(PARAMETERS))
    if unknown:
        raise InputError(f"fixed: unknown parameters {unknown}; known: {list(PARAMETERS)}")
    for name, value in fixed.items():
        if not (isinstance(value, (int, float, np.floating)) and np.isfinite(value)):
            raise InputError(f"fixed: {name} = {value!r} must be a finite number")
    if hvac == "off":
        for name in HVAC_PARAMETERS:
            fixed.setdefault(name, 0.0)
    else:
        # with the HVAC from the ambient temperature the cold's cost to the drive and to the cabin are one
        # column up to the drive's power: the heating slope carries both (the logs cannot part them)
        fixed.setdefault("cold_loss_per_k", 0.0)
    if len(fixed) == len(PARAMETERS):
        raise InputError("fixed: every parameter is fixed; nothing is left to estimate")
    if isinstance(prior, str):
        if prior != "default":
            raise InputError(f"prior = {prior!r} must be 'default', a BatteryPrior or None")
        prior = default_prior(veh)
    elif prior is not None and not isinstance(prior, BatteryPrior):
        raise InputError(f"prior: expected a BatteryPrior, 'default' or None, got {type(prior).__name__}")
    if len(logs) < (1 if prior is not None else 2):
        raise InputError(f"estimate_battery_model: {len(logs)} trip logs; at least 2 (at different ambient "
                         "temperatures, for the HVAC terms) are needed without a prior, 1 with one")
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
    args = (veh, regen_cap_w, friction_decel_mps2, window_s, iterations, solver, trip_weights, prior, fixed)
    fit, params, cov, J, dof, n, weight = _fit(steps, *args)
    flags = _flags(params, cov, veh, fit, fixed, weight)
    common = dict(vehicle=veh, regen_cap_w=regen_cap_w, friction_decel_mps2=friction_decel_mps2, prior=prior,
                  fixed=fixed)
    model = BatteryModel(params=params, covariance=cov, trip_rel_sd=0.0, J=J, dof=dof, windows=n, trips=len(logs),
                         flags=flags, prior_weight=weight, **common)
    if not leave_one_out or len(logs) < 3:
        return model
    rows = []
    for i, log in enumerate(logs):
        _, p_i, c_i, *_ = _fit(steps[:i] + steps[i + 1:], *args)
        sub = BatteryModel(params=p_i, covariance=c_i, trip_rel_sd=0.0, J=0.0, dof=0.0, windows=0,
                           trips=len(logs) - 1, **common)
        pred = sub.predict(log, confidence=confidence)
        rows.append({"trip": log.name, "energy_kwh": log.energy_kwh, "predicted_kwh": pred["energy_kwh"],
                     "param_sd_kwh": pred["param_sd_kwh"]})
    loo = pd.DataFrame(rows)
    loo["rel_error"] = loo.predicted_kwh / loo.energy_kwh - 1
    # the trip-level model error beyond what the parameters' uncertainty explains
    extra = np.maximum(loo.rel_error ** 2 - (loo.param_sd_kwh / loo.energy_kwh) ** 2, 0.0)
    rel_sd = float(np.sqrt(np.mean(extra)))
    return replace(model, trip_rel_sd=rel_sd, loo=loo)


def _fit(steps, veh, regen_cap_w, friction_decel, window_s, iterations, solver, trip_weights="equal", prior=None,
         fixed=None):
    """The (MAP) fit: parameters, covariance, J of the windows, dof, windows, prior weights."""
    fixed = fixed or {}
    names = [n for n in PARAMETERS if n not in fixed]
    free = np.array([PARAMETERS.index(n) for n in names])
    held = np.array([PARAMETERS.index(n) for n in fixed], dtype=int)
    held_values = np.array([float(fixed[n]) for n in fixed])
    params = nominal_params(veh)
    if prior is not None:
        for n in names:
            if n in prior.sd.index and np.isfinite(prior.sd[n]):
                params[n] = float(prior.mean[n])
    for n, value in fixed.items():
        params[n] = float(value)
    has_prior = np.array([prior is not None and n in prior.sd.index and bool(np.isfinite(prior.sd[n])) for n in names])
    mu = np.array([float(prior.mean[n]) if h else 0.0 for n, h in zip(names, has_prior)])
    sd = np.array([float(prior.sd[n]) if h else np.inf for n, h in zip(names, has_prior)])
    k = len(names)
    noise_var = None
    for _ in range(max(1, iterations)):
        parts = [_windows(s, veh, params, regen_cap_w, friction_decel, window_s) for s in steps]
        X = np.vstack([p[0] for p in parts])
        y = np.concatenate([p[1] for p in parts])
        if len(held):
            y = y - X[:, held] @ held_values
        X = X[:, free]
        if trip_weights == "equal":
            # every trip weighs the same, whatever its length: a trip, not a window, is what is
            # predicted (measured on the 60 real drives: 9.3 % against 9.5 % error, 95 % against
            # 93 % coverage, two-fold)
            w = np.concatenate([np.full(len(p[1]), 1.0 / np.sqrt(max(len(p[1]), 1))) for p in parts])
        else:
            w = np.ones(len(y))
        if not has_prior.any():
            # the noise scale is estimated from the residuals (J / dof)
            fit = solve_weighted(X, y, w, names=tuple(names), solver=solver, context="battery-side stage A")
            p_free, cov_u, J = fit.p, fit.cov_unscaled, fit.J
            noise_var = J / (len(y) - k) if len(y) > k else np.inf
            weight = np.full(k, np.nan)
        else:
            if noise_var is None:  # a start for the windows' noise scale: 1 % of their rms
                noise_var = float(np.mean((w * y) ** 2)) * 1e-4
            P = np.eye(k)[has_prior]
            for _ in range(4):  # the prior rows weigh sqrt(noise var) / sd: MAP in the windows' units
                wp = np.sqrt(noise_var) / sd[has_prior]
                fit = solve_weighted(np.vstack([X, P]), np.concatenate([y, mu[has_prior]]), np.concatenate([w, wp]),
                                     names=tuple(names), solver=solver, context="battery-side stage A (MAP)")
                p_free, cov_u = fit.p, fit.cov_unscaled
                r = w * (y - X @ p_free)
                J = float(r @ r)
                weight = np.full(k, np.nan)
                weight[has_prior] = noise_var * np.diag(cov_u)[has_prior] / sd[has_prior] ** 2
                p_eff = k - float(np.nansum(weight))
                # floored: logs the model fits exactly must not switch the prior off
                noise_var = max(J / max(len(y) - p_eff, 1.0), 1e-8 * float(np.mean((w * y) ** 2)))
        params = params.copy()
        params.iloc[free] = p_free
    dof = float(len(y) - (k - np.nansum(weight)))
    full = np.zeros((len(PARAMETERS), len(PARAMETERS)))
    full[np.ix_(free, free)] = cov_u * noise_var
    cov = pd.DataFrame(full, index=list(PARAMETERS), columns=list(PARAMETERS))
    weights = pd.Series(np.nan, index=list(PARAMETERS), dtype=float)
    weights.iloc[free] = weight
    return fit, params, cov, J, dof, len(y), weights


#: the HVAC terms, held at 0 with ``hvac="off"``
HVAC_PARAMETERS = ("heating_w_per_k", "cooling_w_per_k", "warmup_j_per_k")
#: what road cars have, battery side: sigma; A, C relative to the vehicle's nominal; B / (m g) [s/m]
#: (the US EPA population: -1.5e-4 .. 5.6e-4, widened); copper and base loads; the conversion loss
#: (1 - it is the recuperation efficiency the fit implies: 0.6-1)
PLAUSIBLE = {"sigma": (1.0, 1.2), "road_load_a_n": (0.3, 3.0), "road_load_b_n_per_mps": (-5e-4, 1.5e-3),
             "road_load_c_n_per_mps2": (0.5, 2.0), "copper_w_per_nm2": (0.0, 5.0), "conversion_loss": (0.0, 0.4),
             "base_w": (0.0, 3000.0), "heating_w_per_k": (0.0, 1000.0), "cooling_w_per_k": (0.0, 1000.0),
             "warmup_j_per_k": (0.0, 1e6), "cold_loss_per_k": (-0.002, 0.02), "payload_kg": (-0.3, 0.6)}
#: why a value outside PLAUSIBLE is not physical
_REASONS = {"sigma": "rotating parts add 3-10 % to a car's inertia, never less than nothing",
            "road_load_a_n": "tyres and driveline drag of cars",
            "road_load_b_n_per_mps": "B / (m g) of the US EPA population, widened",
            "road_load_c_n_per_mps2": "air drag of cars against the vehicle's own drag area",
            "copper_w_per_nm2": "copper losses of traction motors",
            "conversion_loss": "a recuperation efficiency of 0.6-1 (1 - conversion loss)",
            "base_w": "standby draws of cars", "heating_w_per_k": "a cabin heater's slope",
            "cooling_w_per_k": "an air conditioner's slope", "warmup_j_per_k": "the heat capacity of a cabin",
            "cold_loss_per_k": "a drive losing up to 2 % more of its power per kelvin of cold",
            "payload_kg": "a payload of -0.3 to 0.6 x the vehicle's mass: is the mass right?"}


def _flags(params: pd.Series, cov: pd.DataFrame, veh: Vehicle, fit, fixed=None,
           prior_weight: pd.Series | None = None) -> dict[str, str]:
    nominal = nominal_params(veh)
    se = np.sqrt(np.diag(cov.to_numpy()))
    mg = veh.mass_kg * G_MPS2
    flags = {}
    for j, name in enumerate(PARAMETERS):
        if fixed and name in fixed:
            continue
        value = float(params[name])
        lo, hi = PLAUSIBLE[name]
        if name in ("road_load_a_n", "road_load_c_n_per_mps2"):
            x, what = value / float(nominal[name]), f"{value / float(nominal[name]):.3g} x the vehicle's nominal"
        elif name == "road_load_b_n_per_mps":
            x, what = value / mg, f"{value:.3g} N/(m/s) = {value / mg:.2g} x m g"
        elif name == "payload_kg":
            x, what = value / veh.mass_kg, f"{value:.0f} kg = {value / veh.mass_kg:.2g} x the vehicle's mass"
        else:
            x, what = value, f"{value:.4g}"
        if not lo <= x <= hi:
            flags[name] = f"implausible: {name} = {what}, outside [{lo:g}, {hi:g}] ({_REASONS[name]})"
            continue
        weight = np.nan if prior_weight is None else float(prior_weight.get(name, np.nan))
        if np.isfinite(weight):  # with a prior, the prior's weight says how far the logs identify it
            if weight > 0.5:
                flags[name] = f"mostly the prior's: the logs moved it little (prior weight {weight:.2f})"
            continue
        if se[j] > 0.5 * abs(value) and name not in ("heating_w_per_k", "cooling_w_per_k", "road_load_b_n_per_mps",
                                                     "warmup_j_per_k", "payload_kg", "cold_loss_per_k"):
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
    as in [`estimate_battery_model`][evopt.estimation.battery_model.estimate_battery_model]. The standard error holds
    the windows' noise and the
    model's own sigma uncertainty (the mass is read through sigma where the trip accelerates).
    """
    if not isinstance(model, BatteryModel):
        raise InputError(f"estimate_battery_mass: expected a BatteryModel, got {type(model).__name__}")
    s = trip_steps(log)
    if s.power is None:
        raise InputError(f"{log.name}: no battery_power_w column: a battery-side estimate needs the battery power")
    mass = model.vehicle.mass_kg + float(model.params.get("payload_kg", 0.0))
    p = model.params
    p = p.copy()
    p["payload_kg"] = 0.0  # the trip's mass is the whole moving mass, the model's payload included
    for _ in range(max(1, iterations)):
        veh = model.vehicle.replace(mass_kg=mass)
        X = regressor_columns(s, veh, p)
        per_kg = p["sigma"] * s.a * s.v + G_MPS2 * s.sin * s.v
        rest = X[:, 1:-1] @ p.to_numpy()[1:-1]  # every term but the inertial one and the payload (mass carries them)
        wheel = mass * per_kg + X[:, 1:4] @ p.to_numpy()[1:4]
        keep = (wheel > -model.regen_cap_w) & (s.a > -model.friction_decel_mps2)
        zw, yw = _window_sums(s, per_kg[:, None], s.power - rest, keep, window_s)
        fit = solve_weighted(zw, yw, np.ones(len(yw)), names=("mass_kg",), solver=solver,
                             context=f"battery-side stage B ({log.name})")
        mass = float(fit.p[0])
    dof = max(len(yw) - 1, 1)
    se = float(np.sqrt(fit.cov_unscaled[0, 0] * fit.J / dof))
    # the model's own sigma is uncertain, and the trip's mass is read through it where the trip
    # accelerates: m sigma is what acceleration fixes (delta method on the acceleration's share)
    sd_sigma = float(np.sqrt(model.covariance.loc["sigma", "sigma"]))
    inertial, _ = _window_sums(s, (p["sigma"] * s.a * s.v)[:, None], np.zeros(len(s.v)), keep, window_s)
    share = float(np.sum(inertial[:, 0] * zw[:, 0]) / np.sum(zw[:, 0] ** 2))
    se = float(np.hypot(se, mass * share * sd_sigma / p["sigma"]))
    flags = {}
    ratio = mass / model.vehicle.mass_kg
    if not 0.5 <= ratio <= 2.0:
        flags["mass_kg"] = (f"implausible: mass {mass:.0f} kg is {ratio:.2g} x the vehicle's nominal "
                            f"{model.vehicle.mass_kg:.0f} kg (allowed 0.5-2 x)")
    elif se > 0.2 * mass:
        flags["mass_kg"] = f"not identified by this trip: standard error {se:.0f} kg (too little acceleration or grade)"
    return MassEstimate(trip=log.name, mass_kg=mass, std_error_kg=se, windows=len(yw), flags=flags)
