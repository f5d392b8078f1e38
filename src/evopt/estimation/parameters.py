"""Parameter estimation: road load, mass, and energy-only estimation (thesis 2.3, 3.4, Fig. 4.3).

From the estimated states (torque T, mean wheel speed w, wheel radius r_d of each step k-1 -> k)
the drivetrain model's force balance of every step is

    T_k / r_d - m g sin(theta_k) = sigma m a_k + f_rc m g (1 + 0.036 vbar_k) cos(theta_k)
                                   + f_aero 0.5 (vbar_k + wind_k)|vbar_k + wind_k|

with vbar_k = w_k r_d the step's mean speed and a_k = (v_k - v_{k-1}) / dt_k. Only the mean
speeds are estimated, and differencing them per step is doubly wrong: it is not a_k (the
central difference of mean speeds averages two steps' accelerations), and its noise (sd ~0.08
m/s^2 at logger-grade sensors) sits in a regressor, which attenuates sigma by var(noise)/var(a):
-2.3 % at the default noise on WLTC. Both are removed exactly by summing the balance over a
window of consecutive moving steps a..b with weights c = 1/2 at the window's ends and 1 inside:

    sum c_k a_k dt_k = vbar_b - vbar_a          (exact, any dt)

so each window gives one regression row whose inertial regressor m (vbar_b - vbar_a) carries the
noise of two speeds against a signal of a whole acceleration phase (default 10 steps: bias
< 0.1 % of sigma, below a quarter of its standard error). Windows never span a standstill
(estimated speed below ``MOVING_MPS``), where the model's resistances switch off and the torque is
unobservable. Rows are weighted by 1/variance propagated from the state estimate.

Each stage is a cvxpy problem (`evopt.estimation.lsq`): stage A linear in (sigma, f_rc, f_aero) with
mass known; stage B in (m, f_rc) with sigma and f_aero known, solved as the thesis's sequence of
linear LS problems (Gauss-Newton on the product m f_rc) and, exactly, as the linear problem in
(m, q = m f_rc); stage C from trip energies only, by Gauss-Newton on E_i(p) through the
drivetrain model. Every result carries estimates, standard errors, covariance, confidence
intervals, residual statistics, the solver status and flags for what the data cannot support.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
import pandas as pd
from scipy import stats

from .lsq import RANK_TOL, Fit, normal_matrix, solve_weighted
from ..vehicles.cycles import grade_from_altitude
from ..vehicles.drivetrain import trip_arrays, simulate_arrays
from ..errors import InputError
from .measurements import Measurements, check_measurements
from .state_estimation import MOVING_MPS, StateEstimate, estimate_states
from ..units import G_MPS2
from ..vehicles.vehicle import Vehicle, load_vehicle

#: default regression window, in steps
WINDOW_STEPS = 10
#: a parameter whose standard error exceeds this share of its value is flagged as not identified
MAX_REL_SE = 0.5

#: lower bounds used with ``bounds=True`` (physics: sigma adds rotating mass; drag is not negative)
LOWER_BOUNDS = {"sigma": 1.0, "f_rc": 0.0, "f_aero": 0.0, "mass_kg": 1.0, "q": 0.0, "aux_power_w": 0.0,
                "hvac_heating_w_per_k": 0.0, "hvac_cooling_w_per_k": 0.0}


class IdentifiabilityWarning(UserWarning):
    """A parameter estimate the data barely support (flagged in the result)."""


@dataclass(frozen=True)
class ParameterEstimate:
    """Result of a parameter estimator.

    Attributes
    ----------
    estimates, std_errors
        Series by parameter name (``sigma``, ``f_rc``, ``f_aero``, ``mass_kg``).
    covariance
        DataFrame over the parameters (``ci``: a DataFrame with ``low``/``high`` at ``confidence``).
    J, dof, chi2_threshold
        Weighted residual sum of squares, its degrees of freedom and the 99 % chi-square bound (J
        beyond it means the noise model or the data are wrong).
    rows
        Per regression row (or trip): start/end time, residual, normalised residual.
    removed
        Rows removed as bad data (with their largest normalised residual).
    flags
        Parameter -> reason, for estimates the data cannot support (at a bound, huge standard error,
        near-collinear); empty when every estimate stands.
    vehicle
        The input vehicle with the estimates put in.
    """

    stage: str
    estimates: pd.Series
    std_errors: pd.Series
    covariance: pd.DataFrame
    confidence: float
    J: float
    dof: float
    chi2_threshold: float
    rows: pd.DataFrame
    removed: pd.DataFrame
    status: str
    solver: str
    loss: str
    iterations: int
    condition_number: float
    rank: int
    flags: dict[str, str]
    vehicle: Vehicle
    details: dict = field(default_factory=dict, repr=False)

    @property
    def ci(self) -> pd.DataFrame:
        """Confidence intervals (normal, at ``confidence``) of every estimate."""
        z = float(stats.norm.ppf(0.5 + self.confidence / 2))
        return pd.DataFrame({"low": self.estimates - z * self.std_errors,
                             "high": self.estimates + z * self.std_errors})

    def table(self) -> pd.DataFrame:
        """Estimates, standard errors, intervals and flags as one table."""
        ci = self.ci
        return pd.DataFrame({"estimate": self.estimates, "std_error": self.std_errors,
                             "ci_low": ci["low"], "ci_high": ci["high"],
                             "flag": pd.Series(self.flags, dtype=object).reindex(self.estimates.index).fillna("")})

    def __getitem__(self, name: str) -> float:
        return float(self.estimates[name])

    def to_dict(self) -> dict:
        """Plain-Python summary (for ``--json``)."""
        return {
            "stage": self.stage, "loss": self.loss, "status": self.status, "solver": self.solver,
            "iterations": self.iterations, "confidence": self.confidence,
            "estimates": {k: float(v) for k, v in self.estimates.items()},
            "std_errors": {k: float(v) for k, v in self.std_errors.items()},
            "ci": {k: [float(lo), float(hi)] for k, lo, hi in zip(self.ci.index, self.ci["low"], self.ci["high"])},
            "J": self.J, "dof": self.dof, "chi2_threshold": self.chi2_threshold,
            "condition_number": self.condition_number, "rank": self.rank,
            "removed": self.removed.to_dict(orient="records"), "flags": dict(self.flags),
        }

    def __repr__(self) -> str:
        lines = [f"ParameterEstimate(stage {self.stage}, {self.loss} loss, {self.status}, J/dof = "
                 f"{self.J:.1f}/{self.dof:.0f}, {len(self.removed)} rows removed)"]
        t = self.table()
        for name, row in t.iterrows():
            flag = f"  [{row['flag']}]" if row["flag"] else ""
            lines.append(f"  {name:8s} {row['estimate']:.6g} +/- {row['std_error']:.2g} "
                         f"({self.confidence:.0%} CI {row['ci_low']:.6g} .. {row['ci_high']:.6g}){flag}")
        return "\n".join(lines)


# Regression rows --------------------------------------------------------------------------
@dataclass(frozen=True)
class RoadLoadRows:
    """Window sums of the force balance (see module docstring); one row per window.

    Per row: ``force_ns`` = sum c T/r_d dt [N s]; ``dv_mps`` = vbar_b - vbar_a; ``rolling_s`` =
    sum c g (1 + 0.036 vbar) cos(theta) dt [m/s]; ``grade_mps`` = sum c g sin(theta) dt [m/s];
    ``aero_m`` = sum c 0.5 (vbar + wind)|vbar + wind| dt [m^2/s]; ``force_var`` and ``dv_var`` are
    the propagated variances of force_ns and dv_mps; start_s/end_s bound the window.
    """

    frame: pd.DataFrame

    def __len__(self) -> int:
        return len(self.frame)


def road_load_rows(states: StateEstimate, grade: np.ndarray | None = None, wind_mps: np.ndarray | None = None,
                   *, window_steps: int = WINDOW_STEPS, moving_mps: float = MOVING_MPS) -> RoadLoadRows:
    """Build the windowed regression rows from a state estimate (vectorised, O(N))."""
    if not (isinstance(window_steps, (int, np.integer)) and window_steps >= 2):
        raise InputError(f"window_steps = {window_steps!r} must be an integer >= 2")
    s = states.states
    t = s["time_s"].to_numpy(dtype=float)
    n = len(t)
    r = states.wheel_radius_m
    vb = s["speed_mps"].to_numpy(dtype=float)
    force = s["torque_nm"].to_numpy(dtype=float) / r
    force_sd = s["torque_sd_nm"].to_numpy(dtype=float) / r
    speed_sd = s["wheel_speed_sd_radps"].to_numpy(dtype=float) * r
    grade = np.zeros(n) if grade is None else np.asarray(grade, dtype=float)
    wind = np.zeros(n) if wind_mps is None else np.asarray(wind_mps, dtype=float)
    dt = np.empty(n)
    dt[0] = np.nan
    dt[1:] = np.diff(t)
    theta = np.empty(n)
    theta[0] = 0.0
    theta[1:] = np.arctan(0.5 * (grade[:-1] + grade[1:]))
    wstep = np.empty(n)
    wstep[0] = 0.0
    wstep[1:] = 0.5 * (wind[:-1] + wind[1:])

    moving = vb > moving_mps
    moving[0] = False  # sample 0 closes no step
    idx = np.flatnonzero(moving)
    if len(idx) == 0:
        return RoadLoadRows(pd.DataFrame(columns=["start_s", "end_s", "first", "last", "force_ns", "dv_mps",
                                                  "rolling_s", "grade_mps", "aero_m", "force_var", "dv_var"]))
    seg_start = np.r_[True, np.diff(idx) > 1]
    seg_first = np.flatnonzero(seg_start)
    seg_id = np.cumsum(seg_start) - 1
    pos = np.arange(len(idx)) - seg_first[seg_id]
    chunk_start = seg_start | (pos % window_steps == 0)
    chunk = np.cumsum(chunk_start) - 1
    size = np.bincount(chunk)
    first = idx[np.flatnonzero(chunk_start)]
    last = first + size - 1
    keep_chunk = size >= 2  # a lone step has no pair to difference
    c = np.ones(len(idx))
    c[chunk_start] = 0.5
    c[np.r_[chunk_start[1:], True]] = 0.5
    d = dt[idx]
    air = vb[idx] + wstep[idx]

    def wsum(x: np.ndarray) -> np.ndarray:
        return np.bincount(chunk, weights=c * x * d, minlength=len(size))

    frame = pd.DataFrame({
        "start_s": t[first - 1], "end_s": t[last], "first": first, "last": last,
        "force_ns": wsum(force[idx]),
        "dv_mps": vb[last] - vb[first],
        "rolling_s": wsum(G_MPS2 * np.cos(theta[idx]) * (1.0 + 0.036 * vb[idx])),
        "grade_mps": wsum(G_MPS2 * np.sin(theta[idx])),
        "aero_m": wsum(0.5 * air * np.abs(air)),
        "force_var": np.bincount(chunk, weights=(c * d * force_sd[idx]) ** 2, minlength=len(size)),
        "dv_var": speed_sd[first] ** 2 + speed_sd[last] ** 2,
    })
    return RoadLoadRows(frame[keep_chunk].reset_index(drop=True))


# Shared helpers ---------------------------------------------------------------------------
def _states_and_trip(measurements: Measurements | pd.DataFrame, states: StateEstimate | None,
                     context: str) -> tuple[StateEstimate, np.ndarray | None, np.ndarray | None]:
    if isinstance(measurements, StateEstimate):
        raise InputError(f"{context}: pass the measurements (and optionally states=...), not a StateEstimate")
    if isinstance(measurements, pd.DataFrame):
        measurements = Measurements(table=measurements)
    if not isinstance(measurements, Measurements):
        raise InputError(f"{context}: expected Measurements or a measurement DataFrame, got {type(measurements).__name__}")
    table = check_measurements(measurements.table, context)
    grade = wind = None
    cols = ["grade", "wind_mps"] + (["altitude_m"] if "grade" not in table.columns else [])
    for col in cols:
        if col in table.columns:
            vals = pd.to_numeric(table[col], errors="coerce").to_numpy(dtype=float)
            if not np.isfinite(vals).all():
                k = int(np.flatnonzero(~np.isfinite(vals))[0])
                raise InputError(f"{context}: column {col!r} is NaN or not a number at row {table.index[k]}")
            if col == "grade":
                grade = vals
            elif col == "wind_mps":
                wind = vals
            else:  # altitude: grade over the GPS distance (the states are not known yet)
                t = table["time_s"].to_numpy(dtype=float)
                v = np.clip(table["speed_mps"].to_numpy(dtype=float), 0.0, None)
                grade = grade_from_altitude(t, v, vals)
    if states is None:
        states = estimate_states(measurements)
    elif len(states.states) != len(table):
        raise InputError(f"{context}: states have {len(states.states)} samples, measurements {len(table)}")
    if "wheel_radius_m" in states.flags:
        raise InputError(f"{context}: the state estimate is unusable: wheel radius {states.flags['wheel_radius_m']}")
    return states, grade, wind


def _interval_flags(names: Sequence[str], p: np.ndarray, se: np.ndarray, fit: Fit | None,
                    max_rel_se: float, prior: Vehicle | None = None, lower: np.ndarray | None = None) -> dict[str, str]:
    flags: dict[str, str] = {}
    for j, name in enumerate(names):
        if fit is not None and fit.at_bound[j]:
            lo = float(lower[j]) if lower is not None else LOWER_BOUNDS.get(name, 0.0)
            flags[name] = f"at its lower bound {lo:g}: the standard error is not valid"
        elif not np.isfinite(se[j]) or se[j] > max_rel_se * abs(p[j]):
            flags[name] = (f"not identified by these data: standard error {se[j]:.3g} is more than "
                           f"{max_rel_se:.0%} of the estimate {p[j]:.3g}")
        else:
            why = implausible(name, float(p[j]), prior)
            if why:
                flags[name] = why
    for name, why in flags.items():
        warnings.warn(f"{name}: {why}", IdentifiabilityWarning, stacklevel=4)
    return flags


def known_params(veh: Vehicle) -> dict[str, float]:
    """A vehicle's sigma, f_rc, f_aero [kg/m] and mass [kg] in the thesis form the estimators use.

    A coast-down road load (A, B, C) is projected onto the thesis form
    ([`Vehicle.thesis_form`][evopt.vehicles.vehicle.Vehicle.thesis_form]),
    so that a parameter held known, a start and a plausibility prior all describe the same road load.
    """
    if veh.has_coastdown:
        tf = veh.thesis_form()
        f_rc, f_aero = tf["f_rc"], tf["f_aero"]
    else:
        f_rc, f_aero = veh.f_rc, veh.f_aero
    return {"sigma": float(veh.sigma), "f_rc": float(f_rc), "f_aero": float(f_aero), "mass_kg": float(veh.mass_kg)}


#: what cars have: sigma (absolute), f_rc (absolute), f_aero and mass (relative to the vehicle's nominal)
PLAUSIBLE_ESTIMATES = {"sigma": (1.0, 1.2), "f_rc": (0.0005, 0.03), "f_aero_ratio": (1 / 3, 3.0),
                       "mass_ratio": (0.5, 2.0)}


def implausible(name: str, value: float, prior: Vehicle | None) -> str:
    """Why an estimate is physically implausible ('' if it is not); see `PLAUSIBLE_ESTIMATES`."""
    hint = "(the wrong vehicle's log, a wrong mass, or a speed or power channel in the wrong unit or sign?)"
    if name == "sigma":
        lo, hi = PLAUSIBLE_ESTIMATES["sigma"]
        if not lo <= value <= hi:
            return f"implausible: sigma {value:.3g} is outside [{lo:g}, {hi:g}], the range of cars {hint}"
    elif name == "f_rc":
        lo, hi = PLAUSIBLE_ESTIMATES["f_rc"]
        if not lo <= value <= hi:
            return f"implausible: f_rc {value:.3g} is outside [{lo:g}, {hi:g}], the range of road tyres {hint}"
    elif name == "f_aero" and prior is not None:
        lo, hi = PLAUSIBLE_ESTIMATES["f_aero_ratio"]
        nominal = known_params(prior)["f_aero"]
        if not lo <= value / nominal <= hi:
            return (f"implausible: f_aero {value:.3g} kg/m is {value / nominal:.2g} x the vehicle's nominal "
                    f"{nominal:.3g} (allowed {lo:.2g}-{hi:g} x) {hint}")
    elif name == "mass_kg" and prior is not None:
        lo, hi = PLAUSIBLE_ESTIMATES["mass_ratio"]
        if not lo <= value / prior.mass_kg <= hi:
            return (f"implausible: mass {value:.0f} kg is {value / prior.mass_kg:.2g} x the vehicle's nominal "
                    f"{prior.mass_kg:.0f} kg (allowed {lo:g}-{hi:g} x) {hint}")
    return ""


def _robust_fit(A: np.ndarray, y: np.ndarray, var: np.ndarray, names: tuple[str, ...], *, lower, loss, huber_m,
                solver, bad_data: bool, lnr_threshold: float, context: str, rows: pd.DataFrame,
                col_var: np.ndarray | None = None, max_removals: int = 50,
                prior: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> tuple[Fit, np.ndarray, pd.DataFrame]:
    """Solve; with ``bad_data`` remove the row of largest normalised residual while chi2 fails.

    ``col_var`` (rows x parameters): noise variance of each regressor, for the errors-in-variables
    correction of the squared loss. ``prior`` (P, mean, sd): rows P p ~ mean +- sd appended to every
    solve (never removed as bad data); the returned fit's residuals, leverage and J are the data's.
    """
    keep = np.ones(len(y), dtype=bool)
    removed = []
    while True:
        stopped = False
        correction = None
        if col_var is not None and loss == "squared":
            correction = np.diag(np.sum(col_var[keep] / var[keep][:, None], axis=0))
        A_k, y_k, w_k = A[keep], y[keep], 1.0 / np.sqrt(var[keep])
        if prior is not None:
            A_k, y_k, w_k = np.vstack([A_k, prior[0]]), np.concatenate([y_k, prior[1]]), np.concatenate([w_k, 1 / prior[2]])
        fit = solve_weighted(A_k, y_k, w_k, names=names, lower=lower, loss=loss,
                             huber_m=huber_m, solver=solver, context=context, correction=correction,
                             leverage=bad_data and loss == "squared")
        if prior is not None:
            n = int(keep.sum())
            normalised = fit.normalised[:n]
            fit = replace(fit, residuals=fit.residuals[:n], normalised=normalised, leverage=fit.leverage[:n],
                          J=float(normalised @ normalised))
        dof = keep.sum() - len(names)
        threshold = float(stats.chi2.ppf(0.99, max(dof, 1)))
        if not bad_data or loss != "squared" or fit.J <= threshold:
            break
        if len(removed) >= max_removals:
            stopped = True
            break
        lnr = np.abs(fit.normalised) / np.sqrt(np.clip(1.0 - fit.leverage, 1e-12, None))
        worst = int(np.argmax(lnr))
        if lnr[worst] <= lnr_threshold:
            break
        row = np.flatnonzero(keep)[worst]
        removed.append({"start_s": float(rows["start_s"].iloc[row]), "end_s": float(rows["end_s"].iloc[row]),
                        "normalised_residual": float(lnr[worst])})
        keep[row] = False
    frame = pd.DataFrame(removed, columns=["start_s", "end_s", "normalised_residual"])
    # the bad-data loop says when it gave up with the chi-square test still failing: at its row
    # limit, or with no single row standing out (the noise is larger than the sensors' sds say)
    note = ""
    if stopped:
        note = (f"stopped after removing {max_removals} rows with J = {fit.J:.0f} still above its bound "
                f"{threshold:.0f}: the noise model or the log is wrong")
    elif bad_data and loss == "squared" and fit.J > threshold:
        note = (f"the chi-square test fails (J/dof = {fit.J / max(dof, 1):.2f}) with no single row standing out: "
                "the noise is larger than the sensors' standard deviations say")
    frame.attrs["stopped_at_limit"] = note
    return fit, keep, frame


def _result(stage: str, names: tuple[str, ...], p: np.ndarray, cov: np.ndarray, fit: Fit, keep: np.ndarray,
            rows: pd.DataFrame, removed: pd.DataFrame, vehicle: Vehicle, *, loss: str, confidence: float,
            iterations: int, max_rel_se: float, details: dict | None = None,
            lower: np.ndarray | None = None) -> ParameterEstimate:
    if not 0 < confidence < 1:
        raise InputError(f"confidence = {confidence!r} must be in (0, 1)")
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    dof = float(keep.sum() - len(names))
    out_rows = rows[["start_s", "end_s"]].copy()
    out_rows["residual"] = np.nan
    out_rows["normalised_residual"] = np.nan
    out_rows.loc[keep, "residual"] = fit.residuals
    out_rows.loc[keep, "normalised_residual"] = fit.normalised
    out_rows["used"] = keep
    flags = _interval_flags(names, p, se, fit, max_rel_se, prior=vehicle, lower=lower)
    if removed.attrs.get("stopped_at_limit"):
        flags["bad_data"] = removed.attrs["stopped_at_limit"]
        warnings.warn(f"bad data: {flags['bad_data']}", IdentifiabilityWarning, stacklevel=3)
    est = pd.Series(p, index=list(names), name="estimate")
    return ParameterEstimate(
        stage=stage, estimates=est, std_errors=pd.Series(se, index=list(names), name="std_error"),
        covariance=pd.DataFrame(cov, index=list(names), columns=list(names)), confidence=confidence,
        J=fit.J, dof=dof, chi2_threshold=float(stats.chi2.ppf(0.99, max(dof, 1))), rows=out_rows, removed=removed,
        status=fit.status, solver=fit.solver, loss=loss, iterations=iterations,
        condition_number=fit.condition_number, rank=int(np.sum(fit.singular_values >= 1e-7)), flags=flags,
        vehicle=apply_estimates(vehicle, est), details=details or {},
    )


def apply_estimates(vehicle: Vehicle, estimates: pd.Series | dict) -> Vehicle:
    """A copy of ``vehicle`` with estimated parameters put in: sigma, f_rc, f_aero, mass_kg and the
    auxiliary and HVAC terms (aux_power_w, hvac_heating_w_per_k, hvac_cooling_w_per_k)."""
    est = dict(estimates)
    changes = {k: float(est[k]) for k in ("sigma", "f_rc", "mass_kg", "aux_power_w", "hvac_heating_w_per_k",
                                          "hvac_cooling_w_per_k") if k in est}
    for k in ("aux_power_w", "hvac_heating_w_per_k", "hvac_cooling_w_per_k"):
        if k in changes:
            changes[k] = max(changes[k], 0.0)
    if "sigma" in changes:
        changes["sigma"] = max(changes["sigma"], 1.0)  # an estimate a hair below 1 is rounding
    if "f_rc" in changes:
        changes["f_rc"] = max(changes["f_rc"], 0.0)
    if veh_has_abc := vehicle.has_coastdown and ({"f_rc", "f_aero"} & set(est)):
        # estimates in the thesis form replace a coast-down road load: it would override them
        changes.update(road_load_a_n=None, road_load_b_n_per_mps=None, road_load_c_n_per_mps2=None)
    veh = vehicle.replace(**changes) if changes else vehicle
    if veh_has_abc and "f_rc" not in est:
        veh = veh.replace(f_rc=vehicle.thesis_form()["f_rc"])
    if veh_has_abc and "f_aero" not in est:
        veh = veh.with_f_aero(vehicle.thesis_form()["f_aero"])
    if "f_aero" in est:
        veh = veh.with_f_aero(max(float(est["f_aero"]), 1e-9))
    return veh


def _lower(names: Sequence[str], bounds: bool | dict) -> np.ndarray | None:
    if bounds is False or bounds is None:
        return None
    table = LOWER_BOUNDS if bounds is True else {**{k: -np.inf for k in names}, **bounds}
    unknown = set(table) - set(LOWER_BOUNDS) - set(names) if isinstance(bounds, dict) else set()
    if unknown:
        raise InputError(f"bounds: unknown parameters {sorted(unknown)}; known {list(names)}")
    return np.array([table.get(k, -np.inf) for k in names], dtype=float)


def _scale(J: float, dof: float, scale: str) -> float:
    """Factor on the covariance: 1 (the sensor sds are trusted) or J/dof (estimated)."""
    if scale == "known":
        return 1.0
    if scale == "estimated":
        return J / dof if dof > 0 else np.inf
    raise InputError(f"scale must be 'estimated' or 'known', got {scale!r}")


# Stage A ----------------------------------------------------------------------------------
def estimate_road_load(measurements: Measurements | pd.DataFrame, vehicle: Vehicle | str, *,
                       states: StateEstimate | None = None, bounds: bool | dict = True, loss: str = "squared",
                       huber_m: float = 1.345, bad_data: bool = True, lnr_threshold: float = 3.0,
                       solver: str | None = None, window_steps: int = WINDOW_STEPS, confidence: float = 0.95,
                       scale: str = "estimated", max_rel_se: float = MAX_REL_SE,
                       prior: dict[str, tuple[float, float]] | str | None = None) -> ParameterEstimate:
    """Stage A: sigma, f_rc and f_aero [kg/m] of one trip, with the vehicle's mass known.

    With ``prior`` (``"default"``: [`stage_c_prior`][evopt.estimation.parameters.stage_c_prior]'s sigma, f_rc and
    f_aero; or name -> (mean,
    sd)) the estimate is the maximum a posteriori one: one more row per prior in the same LS problem,
    the rows' noise scale estimated first when ``scale="estimated"``; ``details["prior_weight"]``
    says how much of each estimate is the prior's (0-1).

    Parameters
    ----------
    measurements
        The trip's measurement table (or `Measurements` with its sensor noise); ``grade``
        [rise/run] (or ``altitude_m``, turned into grade over the GPS distance) and ``wind_mps``
        columns are used when present.
    vehicle
        Supplies the known mass ``mass_kg`` [kg] (and sigma as the prior for row weights).
    states
        A state estimate of these measurements (else
        [`estimate_states`][evopt.estimation.state_estimation.estimate_states] is run).
    loss
        ``"squared"`` (weighted LS with the bad-data loop) or ``"huber"`` (robust, one full-data cvxpy
        problem, sandwich covariance).
    huber_m
        The Huber knee in standard deviations (default 1.345: 95 % efficiency under Gaussian noise).
    bounds
        ``True`` for sigma >= 1, f_rc >= 0, f_aero >= 0 (m >= 0); ``False``; or a dict of lower bounds.
    bad_data
        Remove, while the chi-square test fails, the window with the largest normalised residual
        above ``lnr_threshold`` (in standard deviations, default 3).
    lnr_threshold
        See ``bad_data``.
    solver
        The cvxpy solver (default Clarabel, with SCS as the fallback).
    window_steps
        Samples per regression window (default 10: one second at 10 Hz).
    confidence
        Of the confidence intervals (default 0.95).
    scale
        ``"estimated"`` multiplies the covariance by J/dof; ``"known"`` trusts the sensor sds.
    max_rel_se
        An estimate whose standard error exceeds this share of it is flagged (default 0.5).
    prior
        None (default: the trip alone, as the thesis), ``"default"`` or name -> (mean, sd): see above.

    Returns
    -------
    ParameterEstimate
        Estimates, standard errors, 95 % intervals, flags and the vehicle with the estimates applied.
    """
    veh = load_vehicle(vehicle)
    states, grade, wind = _states_and_trip(measurements, states, "estimate_road_load")
    rows = road_load_rows(states, grade, wind, window_steps=window_steps).frame
    names = ("sigma", "f_rc", "f_aero")
    _check_rows(rows, names, "stage A (sigma, f_rc, f_aero)")
    m = veh.mass_kg
    A = np.column_stack([m * rows["dv_mps"], m * rows["rolling_s"], rows["aero_m"]])
    y = (rows["force_ns"] - m * rows["grade_mps"]).to_numpy()
    var = (rows["force_var"] + (veh.sigma * m) ** 2 * rows["dv_var"]).to_numpy()
    col_var = np.zeros_like(A)
    col_var[:, 0] = m * m * rows["dv_var"].to_numpy()
    prior_rows, weights = _prior_rows(prior, names, veh), {}
    options = dict(lower=_lower(names, bounds), loss=loss, huber_m=huber_m, solver=solver, bad_data=bad_data,
                   lnr_threshold=lnr_threshold, context="stage A (sigma, f_rc, f_aero)", rows=rows)
    fit, keep, removed = _robust_fit(A, y, var, names, col_var=col_var, prior=prior_rows, **options)
    dof = keep.sum() - len(names)
    if prior_rows is None:
        cov = fit.cov_unscaled * (_scale(fit.J, dof, scale) if loss == "squared" else 1.0)
    else:
        if scale == "estimated" and loss == "squared":
            # the rows' noise scale from the data, then the MAP with the rows weighed by it (the prior's
            # sd is absolute)
            s2 = _scale(fit.J, dof + len(prior_rows[1]), scale)
            fit, keep, removed = _robust_fit(A, y, var * s2, names, col_var=col_var * s2, prior=prior_rows, **options)
        cov = fit.cov_unscaled
        picked = np.argmax(prior_rows[0], axis=1)
        weights = {names[j]: float(min(cov[j, j] / sd ** 2, 1.0)) for j, sd in zip(picked, prior_rows[2])}
    return _result("A", names, fit.p, cov, fit, keep, rows, removed, veh, loss=loss, confidence=confidence,
                   iterations=1, max_rel_se=max_rel_se,
                   details={"known": {"mass_kg": m}, "prior_weight": weights}, lower=_lower(names, bounds))


def _prior_rows(prior: dict | str | None, names: Sequence[str], veh: Vehicle
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(P, mean, sd) of the priors on ``names`` (``"default"``:
    [`stage_c_prior`][evopt.estimation.parameters.stage_c_prior]), or None."""
    if prior is None:
        return None
    if isinstance(prior, str):
        if prior != "default":
            raise InputError(f"prior = {prior!r} must be 'default', a dict name -> (mean, sd) or None")
        prior = {k: v for k, v in stage_c_prior(veh).items() if k in names}
    extra = sorted(set(prior) - set(names))
    if extra:
        raise InputError(f"prior: unknown parameters {extra}; this stage estimates {list(names)}")
    if not prior:
        return None
    picked = [j for j, n in enumerate(names) if n in prior]
    mean = np.array([float(prior[names[j]][0]) for j in picked])
    sd = np.array([float(prior[names[j]][1]) for j in picked])
    if not (np.isfinite(mean).all() and np.isfinite(sd).all() and (sd > 0).all()):
        raise InputError("prior: every (mean, sd) must be finite with sd > 0")
    return np.eye(len(names))[picked], mean, sd


# Stage B ----------------------------------------------------------------------------------
def estimate_mass(measurements: Measurements | pd.DataFrame, vehicle: Vehicle | str, *,
                  states: StateEstimate | None = None, method: str = "sequential", initial: tuple[float, float] | None = None,
                  bounds: bool | dict = True, bad_data: bool = True, lnr_threshold: float = 3.0,
                  solver: str | None = None, window_steps: int = WINDOW_STEPS, confidence: float = 0.95,
                  scale: str = "estimated", tol: float = 1e-12, max_iter: int = 50,
                  max_rel_se: float = MAX_REL_SE, prior: dict[str, tuple[float, float]] | str | None = None
                  ) -> ParameterEstimate:
    """Stage B: mass m [kg] and f_rc of one trip, with sigma and f_aero known (from ``vehicle``).

    ``prior`` on the mass (``"default"``: the vehicle's mass +- 100 kg, or ``{"mass_kg": (mean, sd)}``)
    makes the estimate the maximum a posteriori one; it is exact in the linear form only (a prior on m
    is one row there), so it needs ``method="linear"``; ``details["prior_weight"]`` says its share.

    Parameters
    ----------
    measurements
        The trip's measurement table or `Measurements`, as for
        [`estimate_road_load`][evopt.estimation.parameters.estimate_road_load].
    vehicle
        Supplies sigma, f_aero and the starting point.
    states
        A state estimate of these measurements (else
        [`estimate_states`][evopt.estimation.state_estimation.estimate_states] is run).
    method
        ``"sequential"`` (the thesis's sequence of linear LS problems: Gauss-Newton on the model
        y = m x1 + m f_rc x2, each step a cvxpy problem) or ``"linear"`` (exact: the model is linear
        in (m, q = m f_rc); f_rc = q / m, its standard error by the delta method). Both minimise the
        same weighted sum of squares, so they agree to rounding; the tests hold them to 1e-6.
    initial
        (m [kg], f_rc) to start the sequential method from (default the vehicle's).
    tol, max_iter
        The sequential method stops when a step changes m and f_rc by less than ``tol`` relative;
        not converging in ``max_iter`` steps is an error (``method="linear"`` is the exact form).
    bounds, bad_data, lnr_threshold, solver, window_steps, confidence, scale, max_rel_se
        As for [`estimate_road_load`][evopt.estimation.parameters.estimate_road_load].
    prior
        None (default), ``"default"`` or ``{"mass_kg": (mean, sd)}``: see above.

    Returns
    -------
    ParameterEstimate
        Estimates, standard errors, 95 % intervals, flags and the vehicle with the estimates applied.
    """
    veh = load_vehicle(vehicle)
    states, grade, wind = _states_and_trip(measurements, states, "estimate_mass")
    rows = road_load_rows(states, grade, wind, window_steps=window_steps).frame
    _check_rows(rows, ("mass_kg", "f_rc"), "stage B (mass, f_rc)")
    x1 = (veh.sigma * rows["dv_mps"] + rows["grade_mps"]).to_numpy()
    x2 = rows["rolling_s"].to_numpy()
    known = known_params(veh)
    y = (rows["force_ns"] - known["f_aero"] * rows["aero_m"]).to_numpy()
    # weights from the prior mass, fixed, so that both methods minimise the same function
    var = (rows["force_var"] + (veh.sigma * veh.mass_kg) ** 2 * rows["dv_var"]).to_numpy()
    names = ("mass_kg", "f_rc")
    lower = _lower(names, bounds)
    context = "stage B (mass, f_rc)"
    # the linear form in (m, q = m (f_rc - f_lo)), exact: the bound f_rc >= f_lo is q >= 0 (the exact reformulation:
    # q >= f_lo m), and y = m (x1 + f_lo x2) + q x2. It also gives the rows kept after bad-data removal.
    f_lo = float(lower[1]) if lower is not None and np.isfinite(lower[1]) else 0.0
    lin_lower = None if lower is None else np.array([lower[0], 0.0 if np.isfinite(lower[1]) else -np.inf])
    col_var = np.zeros((len(y), 2))
    col_var[:, 0] = veh.sigma ** 2 * rows["dv_var"].to_numpy()
    if isinstance(prior, str) and prior == "default":
        prior = {"mass_kg": stage_c_prior(veh)["mass_kg"]}
    prior_rows = _prior_rows(prior, names, veh)
    if prior_rows is not None:
        if method != "linear":
            raise InputError(f"{context}: a prior needs method='linear' (the exact form, where a prior on the "
                             "mass is one row)")
        if prior_rows[0][:, 1].any():
            raise InputError(f"{context}: stage B takes a prior on mass_kg only (f_rc = q / m is not linear)")
    B = np.column_stack([x1 + f_lo * x2, x2])
    options = dict(lower=lin_lower, loss="squared", huber_m=1.345, solver=solver, bad_data=bad_data,
                   lnr_threshold=lnr_threshold, context=context, rows=rows)
    fit, keep, removed = _robust_fit(B, y, var, ("mass_kg", "q"), col_var=col_var, prior=prior_rows, **options)
    dof = keep.sum() - 2
    s2 = _scale(fit.J, dof, scale)
    weights = {}
    if prior_rows is not None:
        if scale == "estimated":  # the rows' scale first; the prior's sd is absolute
            fit, keep, removed = _robust_fit(B, y, var * s2, ("mass_kg", "q"), col_var=col_var * s2, prior=prior_rows,
                                             **options)
        s2 = 1.0
        weights = {"mass_kg": float(min(fit.cov_unscaled[0, 0] / prior_rows[2][0] ** 2, 1.0))}
    if method == "linear":
        m_hat, q_hat = fit.p
        jac = np.array([[1.0, 0.0], [-q_hat / m_hat ** 2, 1.0 / m_hat]])  # d(m, f_rc)/d(m, q)
        p = np.array([m_hat, q_hat / m_hat + f_lo])
        cov = jac @ (fit.cov_unscaled * s2) @ jac.T
        iterations = 1
        at_bound_fit = fit
    elif method == "sequential":
        p, cov, iterations, at_bound_fit = _sequential_mass(
            x1[keep], x2[keep], y[keep], var[keep], col_var[keep], np.array(
                initial if initial is not None else (veh.mass_kg, known["f_rc"]), dtype=float),
            lower, solver, context, tol, max_iter, s2)
        fit = replace(fit, p=p, at_bound=at_bound_fit.at_bound)
    else:
        raise InputError(f"method must be 'sequential' or 'linear', got {method!r}")
    return _result("B", names, p, cov, at_bound_fit if method == "linear" else fit, keep, rows, removed, veh,
                   loss="squared", confidence=confidence, iterations=iterations, max_rel_se=max_rel_se,
                   details={"known": {"sigma": veh.sigma, "f_aero": known["f_aero"]}, "method": method,
                            "q": float(p[0] * p[1]), "prior_weight": weights}, lower=lower)


def _sequential_mass(xa, xb, yk, var, col_var, p, lower, solver, context, tol, max_iter, s2):
    """Stage B's sequential LS in (m, f_rc): linearised steps with the bounds on each new iterate and
    the errors-in-variables correction; returns the estimate, its covariance, the iterations and the last step."""
    names = ("mass_kg", "f_rc")
    wk = 1.0 / np.sqrt(var)
    corr = np.diag(np.sum(col_var / var[:, None], axis=0))
    iterations, converged = 0, False
    for iterations in range(1, max_iter + 1):
        resid = yk - p[0] * xa - p[0] * p[1] * xb
        jac_rows = np.column_stack([xa + p[1] * xb, p[0] * xb])
        # the linearised step, with bounds on the new iterate: dp >= lower - p
        step = solve_weighted(jac_rows, resid, wk, names=names, lower=None if lower is None else lower - p,
                              solver=solver, context=context, correction=corr, center=p)
        p = p + step.p
        if np.all(np.abs(step.p) <= tol * np.maximum(np.abs(p), 1e-300)):
            converged = True
            break
    if not converged:
        raise InputError(f"{context}: sequential LS did not converge in {max_iter} iterations "
                         "(use method='linear', the exact reformulation)")
    # the covariance at the converged point needs the normal matrix only, not another solve
    jac_rows = np.column_stack([xa + p[1] * xb, p[0] * xb])
    cov = normal_matrix(jac_rows * wk[:, None], names, context, corr).covariance * s2
    return p, cov, iterations, step


def _check_rows(rows: pd.DataFrame, names: Sequence[str], context: str) -> None:
    """Enough moving windows to fit ``names``: a trip that never moves has none."""
    if len(rows) <= len(names):
        raise InputError(f"{context}: the trip has {len(rows)} moving windows (estimated speed above {MOVING_MPS:g} m/s "
                         f"for 2 or more samples); {len(names) + 1} or more are needed. Does the vehicle move in this "
                         "log, and is speed in the speed_mps column?")


# Stage C ----------------------------------------------------------------------------------
_STAGE_C_PARAMS = ("sigma", "f_rc", "f_aero", "mass_kg", "aux_power_w", "hvac_heating_w_per_k", "hvac_cooling_w_per_k")


def _with(veh: Vehicle, names: Sequence[str], p: np.ndarray) -> Vehicle:
    changes = {n: float(v) for n, v in zip(names, p) if n != "f_aero"}
    out = veh.replace(**changes) if changes else veh
    if "f_aero" in names:
        out = out.with_f_aero(float(p[list(names).index("f_aero")]))
    return out


def stage_c_prior(vehicle: Vehicle) -> dict[str, tuple[float, float]]:
    """Stage C's priors, name -> (mean, sd), centred on the vehicle's own values: sigma 1.065 +- 0.035;
    f_rc and f_aero (thesis form) with the US EPA population's spread of A and C (21 %, 24 %); the mass
    +- 100 kg; the standby draw +- 200 W; the HVAC slopes +- 100 % (at least 50 W/K)."""
    from .battery_model import (POPULATION_SPREAD, PRIOR_HVAC_MIN_SD_W_PER_K, PRIOR_MASS_SD_KG, PRIOR_SIGMA,
                                PRIOR_STANDBY_SD_W)

    k = known_params(vehicle)
    low = PRIOR_HVAC_MIN_SD_W_PER_K
    return {"sigma": PRIOR_SIGMA, "f_rc": (k["f_rc"], POPULATION_SPREAD["a_rel_sd"] * k["f_rc"]),
            "f_aero": (k["f_aero"], POPULATION_SPREAD["c_rel_sd"] * k["f_aero"]),
            "mass_kg": (k["mass_kg"], PRIOR_MASS_SD_KG), "aux_power_w": (vehicle.aux_power_w, PRIOR_STANDBY_SD_W),
            "hvac_heating_w_per_k": (vehicle.hvac_heating_w_per_k, max(vehicle.hvac_heating_w_per_k, low)),
            "hvac_cooling_w_per_k": (vehicle.hvac_cooling_w_per_k, max(vehicle.hvac_cooling_w_per_k, low))}


def trip_energies_kwh(vehicle: Vehicle, trips: Sequence[tuple], ambient_c: Sequence[float | None] | None = None) -> np.ndarray:
    """Battery energy of each trip [kWh] (trips as checked arrays from `as_trip`; an ambient
    temperature per trip [degC] adds the HVAC load)."""
    amb = [None] * len(trips) if ambient_c is None else list(ambient_c)
    return np.array([simulate_arrays(vehicle, *arrs, ambient_c=a).energy_kwh for arrs, a in zip(trips, amb)])


def estimate_from_energy(trips: Sequence[pd.DataFrame | str], energies_kwh: Sequence[float], vehicle: Vehicle | str, *,
                         parameters: Sequence[str] = ("sigma", "f_rc", "f_aero"), initial: dict | None = None,
                         energy_sd_kwh: Sequence[float] | float | None = None, bounds: bool | dict = True,
                         solver: str | None = None, confidence: float = 0.95, tol: float = 1e-9,
                         max_iter: int = 50, scale: str = "known", max_rel_se: float = MAX_REL_SE,
                         ambient_c: Sequence[float] | None = None, hvac: str = "on",
                         ftol: float = 1e-10, prior: dict[str, tuple[float, float]] | str | None = None
                         ) -> ParameterEstimate:
    """Stage C: parameters from trips' speed traces and the battery energy each used [kWh].

    Gauss-Newton on E_i(p) (the drivetrain model's battery energy of trip i), with H = dE/dp by central
    differences; each step is a cvxpy LS problem with the bounds on the new iterate. The weighted
    Jacobian's rank and condition number are reported; a parameter combination the trips cannot
    identify (relative singular value below `evopt.estimation.lsq.RANK_TOL`) raises an error
    naming the parameters involved, and one they identify only weakly is flagged.

    A vehicle with a coast-down road load is projected onto the thesis form first when f_rc or
    f_aero is estimated ([`known_params`][evopt.estimation.parameters.known_params]), so that the estimates are what
    the returned vehicle
    uses. A Gauss-Newton that stops at ``max_iter`` without converging says so in ``flags``
    (key ``"convergence"``) and with an
    [`IdentifiabilityWarning`][evopt.estimation.parameters.IdentifiabilityWarning].

    Parameters
    ----------
    trips
        Speed traces (DataFrames, cycle names, or [`evopt.io.TripLog`][evopt.io.trip_logs.TripLog], whose speed and
        altitude
        are used).
    energies_kwh
        The battery energy each trip used [kWh].
    vehicle
        The vehicle's prior: the parameters not estimated are held at its values.
    parameters
        Which to estimate, among sigma, f_rc, f_aero, mass_kg, aux_power_w, hvac_heating_w_per_k and
        hvac_cooling_w_per_k (default sigma, f_rc, f_aero).
    initial
        Starting values by name (default the vehicle's).
    energy_sd_kwh
        Sd of each energy reading [kWh] (default 1 % of the reading + 0.05 kWh: state of charge read
        to 0.1 % of a ~50 kWh pack).
    bounds
        ``True`` for the physical lower bounds, ``False``, or a dict of lower bounds.
    solver
        The cvxpy solver (default Clarabel).
    confidence
        Of the confidence intervals (default 0.95).
    tol, ftol, max_iter
        Gauss-Newton stops when a step changes every parameter by less than ``tol`` relative, or when
        two steps running lower the weighted cost by less than ``ftol`` relative; it gives up after
        ``max_iter`` steps (and says so).
    scale
        ``"known"`` (default: trust ``energy_sd_kwh``; with a handful of trips J/dof is too noisy to
        estimate the scale) or ``"estimated"``.
    max_rel_se
        An estimate whose standard error exceeds this share of it is flagged (default 0.5).
    ambient_c
        Each trip's ambient temperature [degC] (a TripLog's own mean by default), which adds the HVAC
        load; then the auxiliary and HVAC coefficients can be estimated too.
    hvac
        ``"on"`` (default: the HVAC load at each trip's ambient temperature, its coefficients held at
        the vehicle's unless estimated) or ``"off"`` (no HVAC load and the road load at its reference
        temperature, whatever the ambient: a dynamometer test, or logs whose HVAC draw is not in the
        energy).
    prior
        None (default: the trips alone, as the thesis), ``"default"``
        ([`stage_c_prior`][evopt.estimation.parameters.stage_c_prior]), or
        name -> (mean, sd) Gaussian priors: the estimate is then the maximum a posteriori one, each
        prior one more row (p - mean) / sd in every Gauss-Newton step, and
        ``details["prior_weight"]`` says how much of each estimate is the prior's (0-1).


    Returns
    -------
    ParameterEstimate
        ``vehicle`` carries every estimated value, the auxiliary and HVAC terms included.
    """
    veh, names, arrays, ambient_c, e, w, p, lower = _stage_c_inputs(trips, energies_kwh, vehicle, parameters,
                                                                    initial, energy_sd_kwh, bounds, ambient_c, hvac)
    gn = _StageC(veh, names, arrays, ambient_c, e, lower, prior, solver, tol, ftol, max_iter)
    p, e_hat, cost, it, converged, step, moved = gn.solve(p, w)
    if gn.with_prior and scale == "estimated":
        # the trips' noise scale from their residuals, then the MAP again with the trips weighed by it:
        # the prior's sd is absolute, the trips' is relative to the scale
        dof0 = len(e) - len(names) + len(gn.with_prior)
        if dof0 > 0:
            s2 = max(float(np.sum((w * (e - e_hat)) ** 2)) / dof0, 1e-12)
            w = w / np.sqrt(s2)
            p, e_hat, cost, it2, converged, step, moved = gn.solve(p, w)
            it += it2
    res = _stage_c_result(gn, p, e_hat, cost, it, converged, step, w, scale, confidence, max_rel_se)
    if not converged:
        last = float(np.max(moved / np.maximum(np.abs(p), 1e-12)))
        why = (f"did not converge in {max_iter} Gauss-Newton steps (the last moved a parameter by {last:.2g} "
               f"relative, tol {tol:g}, and still lowered the cost by more than ftol {ftol:g}): the estimates "
               "are the last iterate; raise max_iter or check the trips")
        warnings.warn(f"{gn.context}: {why}", IdentifiabilityWarning, stacklevel=2)
        res = replace(res, flags={**res.flags, "convergence": why})
    return res


def _stage_c_inputs(trips, energies_kwh, vehicle, parameters, initial, energy_sd_kwh, bounds, ambient_c, hvac):
    """Stage C's inputs checked: the vehicle (projected onto the thesis form where f_rc or f_aero is
    estimated), the names, the trips' arrays and ambient temperatures, the energies, their weights, the
    starting point and the lower bounds."""
    from ..io import TripLog

    veh = load_vehicle(vehicle)
    names = tuple(parameters)
    bad = [n for n in names if n not in _STAGE_C_PARAMS]
    if bad or not names or len(set(names)) != len(names):
        raise InputError(f"parameters {list(names)}: choose distinct names among {list(_STAGE_C_PARAMS)}")
    if hvac not in ("on", "off"):
        raise InputError(f"hvac = {hvac!r} must be 'on' or 'off'")
    hvac_terms = [n for n in names if n.startswith("hvac_")]
    if hvac == "off" and hvac_terms:
        raise InputError(f"hvac='off' leaves no HVAC load to estimate {hvac_terms}; drop them or use hvac='on'")
    if veh.has_coastdown and {"f_rc", "f_aero"} & set(names):
        tf = known_params(veh)
        veh = apply_estimates(veh, {"f_rc": tf["f_rc"], "f_aero": tf["f_aero"]})
    if hvac == "off":
        ambient_c = None
    elif ambient_c is None and trips and all(isinstance(t, TripLog) for t in trips):
        ambient_c = [t.mean_ambient_c for t in trips]
    trips = [t.trip() if isinstance(t, TripLog) else t for t in trips]
    arrays = [trip_arrays(trip, origin=f"trip {i}") for i, trip in enumerate(trips)]
    if ambient_c is not None and len(ambient_c) != len(arrays):
        raise InputError(f"ambient_c has {len(ambient_c)} values for {len(arrays)} trips")
    e = np.asarray(energies_kwh, dtype=float)
    if e.ndim != 1 or len(e) != len(arrays):
        raise InputError(f"energies_kwh has {e.size} values for {len(arrays)} trips")
    if not np.isfinite(e).all():
        raise InputError(f"energies_kwh is NaN or infinite for trip {int(np.flatnonzero(~np.isfinite(e))[0])}")
    if len(arrays) < len(names):
        raise InputError(f"stage C: {len(arrays)} trips cannot identify {len(names)} parameters {list(names)}")
    sd = 0.01 * np.abs(e) + 0.05 if energy_sd_kwh is None else np.broadcast_to(np.asarray(energy_sd_kwh, float), e.shape)
    if not (np.isfinite(sd).all() and (sd > 0).all()):
        raise InputError("energy_sd_kwh must be finite and > 0 for every trip")
    thesis = known_params(veh)
    defaults = {n: (thesis[n] if n in thesis else float(getattr(veh, n))) for n in _STAGE_C_PARAMS}
    init = {**defaults, **(initial or {})}
    p = np.array([init[n] for n in names], dtype=float)
    return veh, names, arrays, ambient_c, e, 1.0 / sd, p, _lower(names, bounds)


class _StageC:
    """Stage C's Gauss-Newton: the model's trip energies, their Jacobian by central differences, the
    prior's rows, and the damped iteration (each step a cvxpy LS problem)."""

    def __init__(self, veh, names, arrays, ambient_c, e, lower, prior, solver, tol, ftol, max_iter):
        self.veh, self.names, self.arrays, self.ambient_c, self.e = veh, names, arrays, ambient_c, e
        self.lower, self.solver, self.tol, self.ftol, self.max_iter = lower, solver, tol, ftol, max_iter
        self.lo_valid = np.array([LOWER_BOUNDS[n] for n in names])  # the vehicle itself refuses values below these
        self.context = f"stage C ({', '.join(names)})"
        if isinstance(prior, dict):
            extra = sorted(set(prior) - set(_STAGE_C_PARAMS))
            if extra:
                raise InputError(f"prior: unknown parameters {extra}; known: {list(_STAGE_C_PARAMS)}")
            prior = {k: v for k, v in prior.items() if k in names}  # a prior on a held parameter has no row
        rows_p = _prior_rows(prior, names, veh)
        self.P, self.mu, self.sd_p = rows_p if rows_p is not None else (np.zeros((0, len(names))), np.zeros(0),
                                                                        np.zeros(0))
        self.with_prior = [int(j) for j in np.argmax(self.P, axis=1)] if len(self.mu) else []
        self.prior = {names[j]: (float(m), float(sd)) for j, m, sd in zip(self.with_prior, self.mu, self.sd_p)}

    def prior_cost(self, q: np.ndarray) -> float:
        return float(np.sum(((q[self.with_prior] - self.mu) / self.sd_p) ** 2)) if self.with_prior else 0.0

    def model(self, q: np.ndarray) -> np.ndarray:
        return trip_energies_kwh(_with(self.veh, self.names, q), self.arrays, self.ambient_c)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        H = np.empty((len(self.arrays), len(self.names)))
        for j in range(len(self.names)):
            h = 1e-5 * max(abs(q[j]), 1e-3 if self.names[j] == "f_rc" else 1e-2)
            up, dn = q.copy(), q.copy()
            up[j] += h
            dn[j] -= h
            if dn[j] < self.lo_valid[j]:  # one-sided at the physical bound
                dn[j] = q[j]
            H[:, j] = (self.model(up) - self.model(dn)) / (up[j] - dn[j])
        return H

    def augmented(self, H: np.ndarray, r: np.ndarray, q: np.ndarray, w: np.ndarray):
        if not self.with_prior:
            return H, r, w
        return (np.vstack([H, self.P]), np.concatenate([r, self.mu - q[self.with_prior]]),
                np.concatenate([w, 1.0 / self.sd_p]))

    def solve(self, p: np.ndarray, w: np.ndarray):
        e = self.e
        e_hat = self.model(p)
        cost = float(np.sum((w * (e - e_hat)) ** 2)) + self.prior_cost(p)
        converged = was_stalled = False
        for it in range(1, self.max_iter + 1):
            H = self.jacobian(p)
            Ha, ra, wa = self.augmented(H, e - e_hat, p, w)
            step = solve_weighted(Ha, ra, wa, names=self.names, lower=None if self.lower is None else self.lower - p,
                                  solver=self.solver, context=self.context)
            lam = 1.0
            while True:
                trial = np.maximum(p + lam * step.p, self.lo_valid)
                e_trial = self.model(trial)
                c_trial = float(np.sum((w * (e - e_trial)) ** 2)) + self.prior_cost(trial)
                if c_trial <= cost * (1 + 1e-12) or lam < 1e-6:
                    break
                lam *= 0.5
            moved = np.abs(trial - p)
            gain = cost - c_trial
            p, e_hat, cost = trial, e_trial, c_trial
            # converged: the step no longer moves the parameters, or twice running no longer lowers the
            # cost (a model with caps and thresholds is not smooth at the 1e-5 level: steps then dither)
            stalled = gain <= self.ftol * max(cost, 1e-300)
            if np.all(moved <= self.tol * np.maximum(np.abs(p), 1e-12)) or (stalled and was_stalled):
                converged = True
                break
            was_stalled = stalled
        return p, e_hat, cost, it, converged, step, moved


def _stage_c_result(gn: _StageC, p, e_hat, cost, it, converged, step, w, scale, confidence, max_rel_se
                    ) -> ParameterEstimate:
    """Stage C's estimate at its solution: covariance, rank, the prior's share, flags."""
    names, e, lower = gn.names, gn.e, gn.lower
    H = gn.jacobian(p)
    Ha, _, wa = gn.augmented(H, e - e_hat, p, w)
    nm = normal_matrix(Ha * wa[:, None], names, gn.context)  # identifiability and covariance at the solution
    rank = int(np.sum(nm.singular_values >= RANK_TOL))
    data_cost = float(np.sum((w * (e - e_hat)) ** 2))
    # the share of each estimate's posterior precision that its prior gives
    prior_weight = {names[j]: float(nm.covariance[j, j] / gn.sd_p[k] ** 2) for k, j in enumerate(gn.with_prior)}
    dof = len(e) - (len(names) - sum(prior_weight.values()))
    if gn.with_prior:  # the trips are already weighed by their scale (or it is known)
        cov = nm.covariance
    else:
        cov = nm.covariance * (_scale(data_cost, dof, scale) if dof > 0 else 1.0)
    fit = Fit(p=p, cov_unscaled=nm.covariance, residuals=e - e_hat, normalised=w * (e - e_hat),
              leverage=np.full(len(e), np.nan), J=cost, objective=cost, status=step.status, solver=step.solver,
              at_bound=step.at_bound if lower is not None else np.zeros(len(names), bool),
              condition_number=nm.condition_number, singular_values=nm.singular_values, null_vectors=nm.null_vectors)
    rows = pd.DataFrame({"start_s": [a[0][0] for a in gn.arrays], "end_s": [a[0][-1] for a in gn.arrays]})
    res = _result("C", names, p, cov, fit, np.ones(len(e), bool), rows, pd.DataFrame(columns=["start_s", "end_s"]),
                  gn.veh, loss="squared", confidence=confidence, iterations=it, max_rel_se=max_rel_se,
                  details={"converged": converged, "energies_kwh": e_hat, "jacobian": H,
                           "singular_values": nm.singular_values, "prior": gn.prior, "prior_weight": prior_weight},
                  lower=lower)
    res.rows["energy_kwh"] = e
    res.rows["model_kwh"] = e_hat
    for name, weight in prior_weight.items():
        if weight > 0.5 and name not in res.flags:
            res = replace(res, flags={**res.flags, name: f"mostly the prior's: the trips moved it little "
                                                         f"(prior weight {weight:.2f})"})
    return replace(res, rank=rank)


# The two-stage strategy (thesis Fig. 4.3) ---------------------------------------------------
@dataclass(frozen=True)
class Characterisation:
    """Result of [`characterise`][evopt.estimation.parameters.characterise].

    Attributes
    ----------
    vehicle
        The vehicle with its current parameters after the last trip.
    history
        One row per trip: stage used, estimates and standard errors after the trip, J/dof, rows
        removed, flags.
    results
        The per-trip [`ParameterEstimate`][evopt.estimation.parameters.ParameterEstimate] (stage A, B) or one stage C
        result.
    road_load
        The fused stage A estimate (sigma, f_rc, f_aero) over every stage A trip so far, with its
        covariance, or None.
    """

    vehicle: Vehicle
    history: pd.DataFrame
    results: list[ParameterEstimate]
    road_load: pd.DataFrame | None


def characterise(vehicle: Vehicle | str, trips: Sequence, *, road_load_known: bool = False, redo_every: int = 10,
                 energies_kwh: Sequence[float] | None = None, **options) -> Characterisation:
    """Characterise a vehicle from its trips with the two-stage strategy of thesis Fig. 4.3.

    Successive stage A estimates are fused by their information (inverse covariance), so the
    road-load constants sharpen as trips accumulate; the mass is per trip. A flagged trip is not
    fused: the vehicle keeps what earlier trips gave.

    Parameters
    ----------
    vehicle
        The vehicle's prior (a [`Vehicle`][evopt.vehicles.vehicle.Vehicle] or its name), with its known mass.
    trips
        Power-measured trips (`Measurements` or measurement tables), in the order driven; or,
        with ``energies_kwh``, speed traces whose battery energy is all that is known.
    road_load_known
        Whether the vehicle's sigma, f_rc and f_aero are already trusted. If not, the first trip runs
        stage A with the vehicle's mass; later trips run stage B (mass and f_rc, which change with
        load and tyres) with sigma and f_aero known.
    redo_every
        Stage A is run again every this many trips (the vehicle ages, thesis 3.4).
    energies_kwh
        The battery energy of each trip [kWh]: then stage C runs over all trips at once.
    **options
        Passed to the stage estimators (``solver``, ``bounds``, ``loss``, ...).

    Returns
    -------
    Characterisation
        The vehicle with every estimate applied, the history of stages and each stage's result.
    """
    veh = load_vehicle(vehicle)
    if energies_kwh is not None:
        res = estimate_from_energy(trips, energies_kwh, veh, **options)
        hist = pd.DataFrame([{"trip": "all", "stage": "C", **res.estimates.to_dict(),
                              **{f"{k}_se": v for k, v in res.std_errors.items()}, "flags": "; ".join(res.flags)}])
        return Characterisation(vehicle=res.vehicle, history=hist, results=[res], road_load=None)
    if not (isinstance(redo_every, int) and redo_every >= 1):
        raise InputError(f"redo_every = {redo_every!r} must be an integer >= 1")
    if len(trips) == 0:
        raise InputError("characterise: no trips given")
    info = None  # fused stage A: information matrix and information vector
    since_a = 0  # trips since stage A last ran
    results, history = [], []
    for k, trip in enumerate(trips):
        if not road_load_known or since_a >= redo_every:
            res = estimate_road_load(trip, veh, **options)
            cov = res.covariance.to_numpy()
            if res.flags:
                # a flagged trip is reported, not fused: the vehicle keeps what earlier trips gave,
                # or (first trip) takes only the estimates that are not flagged
                if info is not None:
                    fused = np.linalg.solve(info[0], info[1])
                else:
                    current = known_params(veh)
                    fused = np.array([current[n] if n in res.flags else float(res.estimates[n])
                                      for n in res.estimates.index])
            else:
                inv = np.linalg.inv(cov)
                info = (inv, inv @ res.estimates.to_numpy()) if info is None else (
                    info[0] + inv, info[1] + inv @ res.estimates.to_numpy())
                fused = np.linalg.solve(info[0], info[1])
            veh = apply_estimates(veh, pd.Series(fused, index=res.estimates.index))
            road_load_known, since_a, stage = True, 1, "A"
        else:
            res = estimate_mass(trip, veh, **{k_: v for k_, v in options.items() if k_ not in ("loss", "huber_m")})
            veh = apply_estimates(veh, res.estimates.drop([n for n in res.flags if n in res.estimates.index]))
            since_a += 1
            stage = "B"
        results.append(res)
        history.append({"trip": k, "stage": stage, **known_params(veh), **{f"{n}_se": float(v) for n, v in res.std_errors.items()},
                        "J_per_dof": res.J / max(res.dof, 1), "removed": len(res.removed),
                        "flags": "; ".join(f"{n}: {w}" for n, w in res.flags.items())})
    road_load = None
    if info is not None:
        cov = np.linalg.inv(info[0])
        est = np.linalg.solve(info[0], info[1])
        road_load = pd.DataFrame({"estimate": est, "std_error": np.sqrt(np.diag(cov))},
                                 index=["sigma", "f_rc", "f_aero"])
    return Characterisation(vehicle=veh, history=pd.DataFrame(history), results=results, road_load=road_load)
