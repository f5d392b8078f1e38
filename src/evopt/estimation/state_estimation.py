"""Weighted least-squares state estimation of a trip (thesis 2.2, 3.3).

States: wheel torque T[t] and wheel speed w[t] for every sample, and one wheel radius r_d for the
trip (2N + 1). Measurements: power P[t] = T w, GPS speed v[t] = w r_d, wheel speed w_meas[t] = w
(3N), weighted by 1/variance. Gauss-Newton from a flat start (T = 0, w = 1 rad/s, r_d = 0.3 m), converged on max |dx|;
the mismatch is dz = z - h(x) (thesis Eq. 3.13 prints z + z_hat).

The normal matrix H^T W H is block-diagonal in (T[t], w[t]) with one arrow row and column for r_d,
so each Gauss-Newton step is solved exactly in O(N) by eliminating the 2x2 blocks (a Schur
complement on r_d); the same structure gives the state covariance and the residual covariance
needed for normalised residuals without forming any dense matrix. ``StateEstimate.jacobian()``
returns H as a scipy.sparse matrix, and the tests check the step against a sparse direct solve.

Redundancy, and what bad data can be seen: each T[t] is measured by P[t] alone, so P[t] is a
*critical* measurement: its residual is zero whatever its error, and a gross error in power (the
thesis's +500 N m) passes into T[t] unseen at this stage. It is detectable only where the vehicle
model adds redundancy, in the parameter estimation that regresses T on the road-load equation.
Errors in GPS speed and wheel speed, which are redundant (two measurements of each w[t] plus the
shared r_d), are detected here by the chi-square test and identified by the largest normalised
residual.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import scipy.sparse as sp
from scipy import stats

from ..errors import InputError
from .measurements import Measurements, check_measurements

SENSORS = ("power_w", "speed_mps", "wheel_speed_radps")
#: below this speed a vehicle is at a standstill [m/s] (a GPS sample here; a regression window's
#: estimated mean speed in [`evopt.estimation.parameters`][evopt.estimation.parameters])
MOVING_MPS = 0.5
#: the moving samples a trip needs to estimate anything from (one second at the 10 Hz of the loggers)
MIN_MOVING_SAMPLES = 10
#: default sd of the pseudo-measurement T = 0 [N m]; see estimate_states
TORQUE_PRIOR_SD_NM = 3e3


@dataclass(frozen=True)
class StateEstimate:
    """Result of [`estimate_states`][evopt.estimation.state_estimation.estimate_states].

    Attributes
    ----------
    states
        DataFrame time_s, torque_nm, wheel_speed_radps, speed_mps (= w r_d), with sd columns.
    wheel_radius_m, wheel_radius_sd_m
        R_d and its standard error [m].
    residuals, normalised_residuals
        DataFrames (one column per sensor); normalised residuals of critical measurements (zero
        residual variance) are NaN.
    J, dof, chi2_threshold
        Weighted sum of squared residuals, its degrees of freedom, and the chi-square bound at the
        test's confidence.
    flagged
        Measurements removed as bad data, as (row, sensor) pairs.
    flags
        Name -> reason for what is physically implausible (a wheel radius no car has, a reversed
        wheel-speed sign) or unfinished (the bad-data loop stopped at its limit).
    """

    states: pd.DataFrame
    wheel_radius_m: float
    wheel_radius_sd_m: float
    residuals: pd.DataFrame
    normalised_residuals: pd.DataFrame
    J: float
    dof: float
    chi2_threshold: float
    iterations: int
    converged: bool
    flagged: list[tuple[int, str]] = field(default_factory=list)
    flags: dict[str, str] = field(default_factory=dict)  #: what makes the estimate implausible, and why
    _x: tuple[np.ndarray, np.ndarray, float] = field(default=None, repr=False)  # type: ignore[assignment]

    @property
    def status(self) -> str:
        """``"converged"`` or ``"max_iterations"``."""
        return "converged" if self.converged else "max_iterations"

    @property
    def bad_data_suspected(self) -> bool:
        """Whether J(x) still exceeds its chi-square bound."""
        return self.J > self.chi2_threshold

    def jacobian(self) -> sp.csr_matrix:
        """Measurement Jacobian H (3N x 2N+1, rows P, v, w_meas; columns T, w, r_d) at the estimate."""
        torque, w, r = self._x
        return _jacobian(torque, w, r)


def _jacobian(torque: np.ndarray, w: np.ndarray, r: float) -> sp.csr_matrix:
    n = len(w)
    idx = np.arange(n)
    rows = np.concatenate([idx, idx, n + idx, n + idx, 2 * n + idx])
    cols = np.concatenate([idx, n + idx, n + idx, np.full(n, 2 * n), n + idx])
    vals = np.concatenate([w, torque, np.full(n, r), w, np.ones(n)])
    return sp.csr_matrix((vals, (rows, cols)), shape=(3 * n, 2 * n + 1))


@dataclass
class _Blocks:
    """The normal matrix in its block-arrow form, with its factorisation."""

    d_tt: np.ndarray
    d_tw: np.ndarray
    d_ww: np.ndarray
    e: np.ndarray  # coupling of w[t] with r_d
    g_rr: float

    def __post_init__(self) -> None:
        det = self.d_tt * self.d_ww - self.d_tw ** 2
        self.i_tt, self.i_tw, self.i_ww = self.d_ww / det, -self.d_tw / det, self.d_tt / det
        # u = D^-1 b with b = (0, e): the r_d column eliminated from each block
        self.u_t, self.u_w = self.i_tw * self.e, self.i_ww * self.e
        self.schur = self.g_rr - float(np.dot(self.e, self.u_w))

    def solve(self, g_t: np.ndarray, g_w: np.ndarray, g_r: float) -> tuple[np.ndarray, np.ndarray, float]:
        y_t = self.i_tt * g_t + self.i_tw * g_w
        y_w = self.i_tw * g_t + self.i_ww * g_w
        dr = (g_r - float(np.dot(self.e, y_w))) / self.schur
        return y_t - self.u_t * dr, y_w - self.u_w * dr, dr

    def covariance_blocks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """Entries of G^-1: (TT, Tw, ww) per sample, (T r, w r) per sample, r r."""
        s = self.schur
        return (self.i_tt + self.u_t ** 2 / s, self.i_tw + self.u_t * self.u_w / s, self.i_ww + self.u_w ** 2 / s,
                -self.u_t / s, -self.u_w / s, 1.0 / s)


def _blocks(torque, w, r, wp, wv, ww, prior, rp=None) -> _Blocks:
    d_tt, d_tw, d_ww = wp * w * w + prior, wp * w * torque, wp * torque ** 2 + wv * r * r + ww
    if rp is not None:
        # the power residual's curvature (d2(T w)/dT dw = 1): Newton's term, kept in the blocks
        # where it leaves them positive definite. GN alone converges only linearly at standstill,
        # where the prior keeps the power residual large.
        newton = d_tw - wp * rp
        keep = d_tt * d_ww - newton ** 2 > 0.5 * d_tt * d_ww
        d_tw = np.where(keep, newton, d_tw)
    return _Blocks(d_tt=d_tt, d_tw=d_tw, d_ww=d_ww, e=wv * r * w, g_rr=float(np.dot(wv, w * w)))


def _gauss_newton(p, v, wm, wp, wv, ww, prior, tol, max_iter):
    n = len(p)
    torque, w, r = np.zeros(n), np.ones(n), 0.3
    for it in range(1, max_iter + 1):
        rp, rv, rw = p - torque * w, v - w * r, wm - w
        blocks = _blocks(torque, w, r, wp, wv, ww, prior, rp if it > 3 else None)
        g_t = wp * w * rp - prior * torque
        g_w = wp * torque * rp + wv * r * rv + ww * rw
        g_r = float(np.dot(wv * w, rv))
        d_t, d_w, d_r = blocks.solve(g_t, g_w, g_r)
        torque, w, r = torque + d_t, w + d_w, r + d_r
        # step size in standard errors of each state, so that one tolerance fits N m, rad/s and m
        c_tt, _, c_ww, _, _, c_rr = _blocks(torque, w, r, wp, wv, ww, prior).covariance_blocks()
        step = max(float(np.max(np.abs(d_t) / np.sqrt(c_tt))), float(np.max(np.abs(d_w) / np.sqrt(c_ww))),
                   abs(d_r) / np.sqrt(c_rr))
        if step < tol:
            return torque, w, r, it, True
    return torque, w, r, max_iter, False


def _huber_steps(p, v, wm, sd, prior, torque, w, r, huber_m, solver, max_iter, tol):
    """Gauss-Newton with a Huber loss: each linearised step is a cvxpy problem on the sparse H."""
    import cvxpy as cp

    from .lsq import solve_cvxpy

    n = len(p)
    z = np.concatenate([p, v, wm])
    inv_sd = 1.0 / np.concatenate([sd[s].to_numpy() for s in SENSORS])
    sq_prior = np.sqrt(prior)
    for it in range(1, max_iter + 1):
        H = sp.diags(inv_sd) @ _jacobian(torque, w, r)
        dz = inv_sd * (z - np.concatenate([torque * w, w * r, w]))
        dx = cp.Variable(2 * n + 1)
        problem = cp.Problem(cp.Minimize(cp.sum(cp.huber(dz - H @ dx, huber_m))
                                         + cp.sum_squares(sq_prior * (torque + dx[:n]))))
        solve_cvxpy(problem, solver)
        d = np.asarray(dx.value)
        torque, w, r = torque + d[:n], w + d[n:2 * n], r + float(d[2 * n])
        if np.max(np.abs(d[n:2 * n])) < tol * 1e-2 and abs(d[2 * n]) < tol * 1e-4:
            return torque, w, r, it, True
    return torque, w, r, max_iter, False


#: dynamic wheel radii of road vehicles [m]
WHEEL_RADIUS_RANGE_M = (0.15, 0.8)


def _fit_statistics(torque, w, r, wp, wv, ww, prior, sd, inv_var, active, res):
    """The states' variances, the effective degrees of freedom and the normalised residuals of a fit."""
    blocks = _blocks(torque, w, r, wp, wv, ww, prior)
    c_tt, c_tw, c_ww, c_tr, c_wr, c_rr = blocks.covariance_blocks()
    # leverages h_i G^-1 h_i^T; residual variances Omega_ii = R_ii - leverage (active rows)
    hgh = {
        "power_w": w * w * c_tt + 2 * w * torque * c_tw + torque ** 2 * c_ww,
        "speed_mps": r * r * c_ww + 2 * r * w * c_wr + w * w * c_rr,
        "wheel_speed_radps": c_ww,
    }
    dof = float(sum(np.sum(np.clip(1.0 - hgh[s] * inv_var[s], 0.0, 1.0)[active[s]]) for s in SENSORS))
    if dof < 1.0:
        raise InputError(f"state estimation: effective degrees of freedom {dof:.2f} < 1: the measurements are not redundant")
    normalised = {}
    for s in SENSORS:
        omega = sd[s].to_numpy() ** 2 - hgh[s]
        # a critical measurement (leverage ~1; only the weak torque prior keeps it off exactly 1)
        # has no meaningful normalised residual
        ok = active[s] & (omega > 1e-4 * sd[s].to_numpy() ** 2)
        normalised[s] = np.where(ok, np.abs(res[s]) / np.sqrt(np.where(ok, omega, 1.0)), np.nan)
    return c_tt, c_ww, c_rr, dof, normalised


def _radius_flags(v: np.ndarray, r: float) -> dict[str, str]:
    """What the wheel radius says of the log: not observable, a reversed sign, or a unit slip."""
    flags: dict[str, str] = {}
    if np.count_nonzero(np.abs(v) > 0.5) < 10:
        flags["motion"] = "the vehicle barely moves (GPS speed above 0.5 m/s in fewer than 10 samples): r_d is not observable"
    elif r <= 0:
        flags["wheel_radius_m"] = (f"negative ({r:.3f} m): GPS speed and wheel speed have opposite signs; is "
                                   "wheel_speed_radps reversed (multiply it by -1)?")
    elif not WHEEL_RADIUS_RANGE_M[0] <= r <= WHEEL_RADIUS_RANGE_M[1]:
        flags["wheel_radius_m"] = (f"implausible ({r:.3f} m, cars have {WHEEL_RADIUS_RANGE_M[0]:g}-"
                                   f"{WHEEL_RADIUS_RANGE_M[1]:g} m): is wheel speed in rpm, or GPS speed in km/h?")
    return flags


def estimate_states(measurements: Measurements | pd.DataFrame, *, tol: float = 1e-6, max_iter: int = 50,
                    bad_data: bool = True, confidence: float = 0.99, lnr_threshold: float = 3.0,
                    max_removals: int = 100, torque_prior_sd_nm: float = TORQUE_PRIOR_SD_NM,
                    loss: str = "squared", huber_m: float = 1.345, solver: str | None = None) -> StateEstimate:
    """Estimate torque, wheel speed and wheel radius from a trip's measurements (weighted LS,
    Gauss-Newton; thesis 3.2).

    Parameters
    ----------
    measurements
        A `Measurements` (table + sensor noise), or a bare table
        (default sensor noise).
    tol
        Convergence when max |dx| of a Gauss-Newton step is below ``tol`` standard errors of each state
        (one dimensionless tolerance for N m, rad/s and m).
    max_iter
        Gauss-Newton steps at most (the result's ``status`` says ``"max_iterations"`` if reached).
    bad_data
        Run the chi-square test and remove the measurement with the largest normalised residual above
        ``lnr_threshold`` until J(x) passes (at most ``max_removals``).
    confidence
        Of the chi-square test (0.99: J beyond the 99th percentile of chi2(dof)).
    lnr_threshold
        The largest normalised residual [standard deviations] a measurement may have (default 3).
    max_removals
        Measurements the bad-data loop may remove at most (the result says when it stops there).
    torque_prior_sd_nm
        Sd of a pseudo-measurement T[t] = 0 [N m]. At standstill w[t] ~ 0 and T[t] is unobservable
        (P = T w); without it Gauss-Newton wanders along T w = P. Its weight is ~2e-6 of the power
        measurement's while the vehicle moves (bias of that order); 3000 N m is a passenger car's
        wheel-torque range. With a looser prior (1e4) Gauss-Newton needs ~140 iterations. J and dof
        count only real measurements; dof is the effective sum of (1 - leverage), so a standstill power
        reading, made redundant by the prior, counts, and a critical one does not.
    loss
        ``"squared"`` (weighted LS with the bad-data loop) or ``"huber"``: from the LS estimate,
        Gauss-Newton steps each solved as a cvxpy problem with the Huber loss on the sparse linearised
        measurements, so a gross error in a redundant measurement is down-weighted by construction (no
        removal loop). Slower (a cvxpy solve per iteration, ~0.3 s at 1800 samples) and, like any
        estimator here, blind to errors in the critical power readings.
    huber_m
        The Huber knee [standard deviations] (default 1.345).
    solver
        The cvxpy solver of the Huber steps (default Clarabel).

    Returns
    -------
    StateEstimate
        The estimated states per step, the wheel radius with its standard deviation, the residuals, J against its chi-square threshold and the flagged rows.
    """
    if loss not in ("squared", "huber"):
        raise InputError(f"loss must be 'squared' or 'huber', got {loss!r}")
    if isinstance(measurements, pd.DataFrame):
        measurements = Measurements(table=measurements)
    table = check_measurements(measurements.table)
    sd = measurements.sd
    p, v, wm = (table[c].to_numpy(dtype=float) for c in SENSORS)
    n = len(p)
    moving = int(np.sum(np.abs(v) > MOVING_MPS))
    if moving < MIN_MOVING_SAMPLES:
        # at a standstill the wheel radius (speed = radius x wheel speed) is not observable: nothing is
        raise InputError(f"measurements: the vehicle barely moves ({moving} of {n} samples above "
                         f"{MOVING_MPS} m/s, at least {MIN_MOVING_SAMPLES} needed): no state or parameter can be "
                         "estimated from a standstill")
    active = {s: np.ones(n, dtype=bool) for s in SENSORS}
    flagged: list[tuple[int, str]] = []
    inv_var = {s: 1.0 / sd[s].to_numpy() ** 2 for s in SENSORS}
    if not torque_prior_sd_nm > 0:
        raise InputError(f"torque_prior_sd_nm = {torque_prior_sd_nm!r} must be > 0")
    prior = 1.0 / torque_prior_sd_nm ** 2

    while True:
        wp, wv, ww = (inv_var[s] * active[s] for s in SENSORS)
        torque, w, r, iters, converged = _gauss_newton(p, v, wm, wp, wv, ww, prior, tol, max_iter)
        if loss == "huber":
            torque, w, r, extra, converged = _huber_steps(p, v, wm, sd, prior, torque, w, r, huber_m, solver,
                                                          max_iter, tol)
            iters += extra
        res = {"power_w": p - torque * w, "speed_mps": v - w * r, "wheel_speed_radps": wm - w}
        J = float(sum(np.dot(inv_var[s] * active[s], res[s] ** 2) for s in SENSORS))
        c_tt, c_ww, c_rr, dof, normalised = _fit_statistics(torque, w, r, wp, wv, ww, prior, sd, inv_var, active,
                                                            res)
        threshold = float(stats.chi2.ppf(confidence, dof))
        if loss == "huber" or not bad_data or J <= threshold or len(flagged) >= max_removals:
            break
        worst_sensor, worst_row, worst = None, -1, lnr_threshold
        for s in SENSORS:
            vals = normalised[s]
            if np.isfinite(vals).any():
                k = int(np.nanargmax(vals))
                if vals[k] > worst:
                    worst_sensor, worst_row, worst = s, k, float(vals[k])
        if worst_sensor is None:
            break
        active[worst_sensor][worst_row] = False
        flagged.append((int(table.index[worst_row]), worst_sensor))

    flags = _radius_flags(v, r)
    if loss == "squared" and bad_data and len(flagged) >= max_removals and J > threshold:
        flags["bad_data"] = (f"stopped at max_removals = {max_removals} with J = {J:.0f} still above its bound "
                             f"{threshold:.0f}: the noise model or the log is wrong")
    states = pd.DataFrame({
        "time_s": table["time_s"].to_numpy(dtype=float),
        "torque_nm": torque, "torque_sd_nm": np.sqrt(c_tt),
        "wheel_speed_radps": w, "wheel_speed_sd_radps": np.sqrt(c_ww),
        "speed_mps": w * r,
    }, index=table.index)
    return StateEstimate(
        states=states, wheel_radius_m=float(r), wheel_radius_sd_m=float(np.sqrt(c_rr)),
        residuals=pd.DataFrame(res, index=table.index),
        normalised_residuals=pd.DataFrame(normalised, index=table.index),
        J=J, dof=dof, chi2_threshold=threshold, iterations=iters, converged=converged, flagged=flagged, flags=flags,
        _x=(torque, w, float(r)),
    )
