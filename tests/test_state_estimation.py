"""State estimator on synthetic trips with known truth (issue 4, first part)."""

import numpy as np
import pytest

import evopt
from evopt.estimation.measurements import GrossError, SensorNoise, synthesize_measurements
from evopt.estimation.state_estimation import estimate_states


@pytest.fixture(scope="module")
def clean():
    m = synthesize_measurements("bmw-i3-120ah", "wltc_3b", seed=7)
    return m, estimate_states(m)


def test_converges_and_recovers_the_truth(clean):
    m, est = clean
    assert est.converged and est.iterations < 20 and est.flagged == []
    r_true = m.vehicle.wheel_radius_m
    assert abs(est.wheel_radius_m - r_true) < 3 * est.wheel_radius_sd_m
    # wheel-speed errors are calibrated against their standard errors
    z = (est.states.wheel_speed_radps - m.truth.wheel_speed_radps) / est.states.wheel_speed_sd_radps
    assert 0.9 < float(np.sqrt(np.mean(z ** 2))) < 1.1


def test_the_solution_is_stationary_on_the_sparse_jacobian(clean):
    # second formulation: the optimality condition H^T W (z - h(x)) = 0 built with scipy.sparse
    m, est = clean
    H = est.jacobian()
    sd = m.sd
    res = np.concatenate([est.residuals[c].to_numpy() for c in ("power_w", "speed_mps", "wheel_speed_radps")])
    w = np.concatenate([1 / sd[c].to_numpy() ** 2 for c in ("power_w", "speed_mps", "wheel_speed_radps")])
    grad = H.T @ (w * res)
    scale = np.abs(H.T) @ np.abs(w * res)
    # the torque prior (sd 3000 N m) is the only other term: |grad_T| = T / 3000^2
    torque = est.states.torque_nm.to_numpy()
    n = len(torque)
    np.testing.assert_allclose(grad[:n], torque / 3e3 ** 2, rtol=1e-6, atol=1e-9 * scale[:n].max())
    assert np.abs(grad[n:]).max() <= 1e-8 * scale[n:].max()


def test_chi_square_is_calibrated_on_clean_trips():
    # J ~ chi2(dof): over 20 seeds, J exceeds its 99 % bound rarely and sits near dof on average
    ratios, exceed = [], 0
    for seed in range(20):
        est = estimate_states(synthesize_measurements("renault-zoe-ze50-r135", "udds", seed=100 + seed), bad_data=False)
        ratios.append(est.J / est.dof)
        exceed += est.J > est.chi2_threshold
    assert exceed <= 2
    assert abs(np.mean(ratios) - 1) < 3 * np.sqrt(2 / 1370) + 0.02


def test_a_gps_gross_error_is_detected_and_identified():
    m = synthesize_measurements("bmw-i3-120ah", "wltc_3b", seed=3)
    m.table.loc[500, "speed_mps"] += 3.0
    est = estimate_states(m)
    assert est.flagged == [(500, "speed_mps")]
    assert not est.bad_data_suspected


def test_a_power_gross_error_is_invisible_here_because_power_is_critical():
    # each T[t] is measured by P[t] alone: its residual is zero whatever the error;
    # the +500 N m of thesis Fig. 3.15 must be caught by the parameter stage instead
    m = synthesize_measurements("bmw-i3-120ah", "wltc_3b", seed=3, gross_errors=[GrossError(44, 50, 500.0)])
    est = estimate_states(m)
    moving = m.truth.wheel_speed_radps.to_numpy() > 1.0
    bad = m.corrupted & moving
    # critical (NaN) or, where the weak torque prior leaves a trace of redundancy, far below 3
    assert (np.nan_to_num(est.normalised_residuals.power_w.to_numpy()[bad]) < 1e-2).all()
    assert all(sensor != "power_w" for _, sensor in est.flagged)
    np.testing.assert_allclose(est.states.torque_nm[bad] - m.truth.torque_nm[bad], 500.0, rtol=0.2)


def test_bad_measurement_tables_are_named():
    m = synthesize_measurements("bmw-i3-120ah", "udds", seed=0)
    with pytest.raises(evopt.InputError, match=r"missing sensor columns \['power_w'\]"):
        estimate_states(m.table.drop(columns="power_w"))
    table = m.table.copy()
    table.loc[10, "wheel_speed_radps"] = np.nan
    with pytest.raises(evopt.InputError, match="'wheel_speed_radps' is NaN.*row 10"):
        estimate_states(table)
    with pytest.raises(evopt.InputError, match="power_abs_sd_w"):
        SensorNoise(power_abs_sd_w=-1.0)


def test_huber_state_estimation_absorbs_a_gps_spike_without_removal():
    # second formulation of the robust estimator: cvxpy Huber steps on the sparse linearised model
    m = synthesize_measurements("bmw-i3-120ah", "wltc_3b", seed=3)
    m.table.loc[500, "speed_mps"] += 3.0
    robust = estimate_states(m, loss="huber")
    # the same robust estimator on the clean trip (Huber also tempers the clean data's own tails)
    clean = estimate_states(synthesize_measurements("bmw-i3-120ah", "wltc_3b", seed=3), loss="huber")
    assert robust.converged and robust.flagged == []
    # the spike's residual stays (it is not fitted); elsewhere the states are the clean trip's
    assert robust.residuals.speed_mps[500] > 2.5
    def shift(est):
        return (np.abs(est.states.wheel_speed_radps - clean.states.wheel_speed_radps)
                / clean.states.wheel_speed_sd_radps).to_numpy()

    dw = shift(robust)
    assert np.delete(dw, 500).max() < 0.5
    # at the spike the Huber influence is bounded (~1.345 sd of GPS pulls w by about 1 sd);
    # least squares without removal is dragged by ~25 sd
    naive = shift(estimate_states(m, bad_data=False))
    assert dw[500] < 2.0 and naive[500] > 10 * dw[500]
    assert abs(robust.wheel_radius_m - m.vehicle.wheel_radius_m) < 3.5 * clean.wheel_radius_sd_m
