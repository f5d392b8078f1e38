"""Parameter estimators on synthetic trips with known truth (issue 4).

Truth: the BMW i3 with the thesis's sigma 1.10, f_aero 0.7389 and f_rc 0.0010 (and a realistic
0.010). References: the synthetic truth, numpy least squares built here from the rows, the exact
linear reformulation of stage B, scipy.optimize.least_squares for stage C, the thesis's tables.
"""

import warnings

import numpy as np
import pandas as pd
import pytest
from scipy import optimize

import evopt
from evopt.estimation.measurements import GrossError, SensorNoise, synthesize_measurements
from evopt.estimation.parameters import road_load_rows, trip_energies_kwh
from evopt.estimation.state_estimation import estimate_states

THESIS_TRUTH = {"sigma": 1.10, "f_rc": 0.0010, "f_aero": 0.7389}
#: thesis Tables 3.4 / 3.5 / 3.6 relative errors to beat
THESIS_ERR_3_4 = {"sigma": abs(1.11739 / 1.1 - 1), "f_rc": abs(0.00097 / 0.001 - 1), "f_aero": abs(0.73913 / 0.7389 - 1)}
THESIS_ERR_3_5_FRC = abs(0.001081 / 0.001 - 1)
THESIS_ERR_3_6 = {"sigma": abs(1.09 / 1.1 - 1), "f_rc": 0.05, "f_aero": abs(0.7387 / 0.7389 - 1)}
#: the documented "thesis conditions": every sensor 100x better than a logger's (the thesis states
#: no noise level; its 0.03 % on f_aero from one WLTC needs about this)
THESIS_NOISE = SensorNoise(speed_sd_mps=1e-3, wheel_speed_rel_sd=5e-5, power_rel_sd=2e-4, power_abs_sd_w=2.0,
                           wheel_speed_floor_radps=1e-4)


def truth_vehicle(f_rc=0.0010):
    return evopt.load_vehicle("bmw-i3-120ah").replace(sigma=1.10, f_rc=f_rc).with_f_aero(0.7389)


def rel_err(est, name, truth):
    return abs(est[name] / truth[name] - 1)


@pytest.fixture(scope="module")
def logger_trip():
    veh = truth_vehicle(0.010)
    m = synthesize_measurements(veh, "wltc_3b", seed=11)
    return veh, m, estimate_states(m)


def test_stage_a_recovers_the_truth_at_logger_noise(logger_trip):
    veh, m, states = logger_trip
    est = evopt.estimate_road_load(m, veh, states=states)
    truth = {**THESIS_TRUTH, "f_rc": 0.010}
    assert est.status == "optimal" and est.flags == {} and len(est.removed) == 0
    for name in truth:
        lo, hi = est.ci.loc[name]
        assert lo <= truth[name] <= hi, name
    # at the defaults: sigma and the realistic f_rc beat the thesis's 1.6 % and 3 %; f_aero cannot
    # reach 0.03 % from one WLTC at a logger's noise (its standard error is ~1.6 %)
    assert rel_err(est.estimates, "sigma", truth) < THESIS_ERR_3_4["sigma"] / 3
    assert rel_err(est.estimates, "f_rc", truth) < THESIS_ERR_3_4["f_rc"]
    assert est.std_errors["f_aero"] / 0.7389 > 10 * THESIS_ERR_3_4["f_aero"]
    assert 0.7 < est.J / est.dof < 1.3


def test_stage_a_equals_numpy_least_squares_on_the_same_rows(logger_trip):
    # independent reference: the errors-in-variables corrected normal equations solved by numpy
    veh, m, states = logger_trip
    est = evopt.estimate_road_load(m, veh, states=states, bounds=False)
    rows = road_load_rows(states).frame
    mass = veh.mass_kg
    A = np.column_stack([mass * rows.dv_mps, mass * rows.rolling_s, rows.aero_m])
    y = rows.force_ns - mass * rows.grade_mps
    w = 1 / (rows.force_var + (veh.sigma * mass) ** 2 * rows.dv_var)
    G = (A * w.to_numpy()[:, None]).T @ A
    G[0, 0] -= np.sum(w * mass ** 2 * rows.dv_var)
    p = np.linalg.solve(G, (A * w.to_numpy()[:, None]).T @ y)
    np.testing.assert_allclose(est.estimates.to_numpy(), p, rtol=1e-9)
    # and with no errors-in-variables term it is plain weighted lstsq
    sw = np.sqrt(w.to_numpy())
    plain = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)[0]
    fit = evopt.estimation.lsq.solve_weighted(A, y.to_numpy(), sw, names=("a", "b", "c"))
    np.testing.assert_allclose(fit.p, plain, rtol=1e-10)


def test_table_3_4_at_thesis_conditions_beats_every_thesis_figure():
    veh = truth_vehicle()
    est = evopt.estimate_road_load(synthesize_measurements(veh, "wltc_3b", seed=0, noise=THESIS_NOISE), veh)
    for name in THESIS_TRUTH:
        assert rel_err(est.estimates, name, THESIS_TRUTH) < THESIS_ERR_3_4[name], name
        lo, hi = est.ci.loc[name]
        assert lo <= THESIS_TRUTH[name] <= hi, name


def test_table_3_5_stage_b_sequential_equals_the_exact_linear_form(logger_trip):
    veh, m, states = logger_trip
    start = veh.replace(mass_kg=1400.0, f_rc=0.0015)  # the thesis's "before" values
    seq = evopt.estimate_mass(m, start, states=states, method="sequential")
    lin = evopt.estimate_mass(m, start, states=states, method="linear")
    np.testing.assert_allclose(seq.estimates.to_numpy(), lin.estimates.to_numpy(), rtol=1e-6)
    np.testing.assert_allclose(seq.std_errors.to_numpy(), lin.std_errors.to_numpy(), rtol=1e-6)
    assert 2 <= seq.iterations <= 10
    truth = {"mass_kg": veh.mass_kg, "f_rc": 0.010}
    for name in truth:
        lo, hi = seq.ci.loc[name]
        assert lo <= truth[name] <= hi, name
    assert rel_err(seq.estimates, "f_rc", truth) < THESIS_ERR_3_5_FRC
    # the thesis's mass estimate 1425.23 from 1400 kg; ours is within 0.5 % of the truth
    assert rel_err(seq.estimates, "mass_kg", truth) < 0.005


def test_table_3_5_at_thesis_conditions():
    veh = truth_vehicle()
    m = synthesize_measurements(veh, "wltc_3b", seed=0, noise=THESIS_NOISE)
    est = evopt.estimate_mass(m, veh.replace(mass_kg=1400.0, f_rc=0.0015))
    assert rel_err(est.estimates, "f_rc", THESIS_TRUTH) < THESIS_ERR_3_5_FRC / 10
    assert abs(est["mass_kg"] - veh.mass_kg) < 1.0


def test_stage_b_with_a_coastdown_vehicle_holds_its_own_drag():
    """A prior given as coast-down A, B, C (here the truth's exact image, B = 0.036 A) must be held
    known as that road load: stage B then recovers the mass as with the thesis form. The vehicle's
    drag coefficient (0.29 x 2.38 m2 x 1.2 kg/m3 = 0.828 kg/m) is not the road load's 2C = 0.739 kg/m,
    and using it biases the mass by several per cent."""
    veh = truth_vehicle()
    m = synthesize_measurements(veh, "wltc_3b", seed=0, noise=THESIS_NOISE)
    a, b, c = veh.road_load
    prior = evopt.Vehicle.from_coastdown(veh.replace(mass_kg=1400.0).replace(drag_coef=0.29), a, b, c)
    assert abs(prior.f_aero / (2 * c) - 1) > 0.05  # the trap is there
    est = evopt.estimate_mass(m, prior)
    assert abs(est["mass_kg"] - veh.mass_kg) < 1.0
    assert rel_err(est.estimates, "f_rc", THESIS_TRUTH) < THESIS_ERR_3_5_FRC / 10


def test_gross_error_is_detected_identified_and_harmless():
    veh = truth_vehicle()
    clean = evopt.estimate_road_load(synthesize_measurements(veh, "wltc_3b", seed=5), veh)
    bad = synthesize_measurements(veh, "wltc_3b", seed=5, gross_errors=[GrossError(44, 50, 500.0)])
    naive = evopt.estimate_road_load(bad, veh, bad_data=False)
    assert naive.J > naive.chi2_threshold  # detected by the chi-square test
    removed = evopt.estimate_road_load(bad, veh)
    assert len(removed.removed) == 1  # identified: one window, and it holds seconds 44-50
    row = removed.removed.iloc[0]
    assert row.start_s <= 44 and row.end_s >= 50 and row.normalised_residual > 10
    huber = evopt.estimate_road_load(bad, veh, loss="huber")
    ci = clean.ci
    for est in (removed, huber):
        for name in THESIS_TRUTH:
            assert ci.loc[name, "low"] <= est[name] <= ci.loc[name, "high"], (est.loss, name)
    # without either, the error drags f_aero out of the clean interval
    assert not ci.loc["f_aero", "low"] <= naive["f_aero"] <= ci.loc["f_aero", "high"] or \
        not ci.loc["f_rc", "low"] <= naive["f_rc"] <= ci.loc["f_rc", "high"]


def test_intervals_are_calibrated_over_replications():
    # a small Monte Carlo (the 200-replication one is benchmarks/bench_estimation.py --coverage)
    veh = truth_vehicle(0.010)
    truth_a = np.array([1.10, 0.010, 0.7389])
    truth_b = np.array([veh.mass_kg, 0.010])
    hits_a, hits_b, z = np.zeros(3), np.zeros(2), []
    reps = 40
    for seed in range(reps):
        m = synthesize_measurements(veh, "udds", seed=500 + seed)
        states = estimate_states(m)
        a = evopt.estimate_road_load(m, veh, states=states)
        b = evopt.estimate_mass(m, veh, states=states)
        hits_a += (a.ci.low.to_numpy() <= truth_a) & (truth_a <= a.ci.high.to_numpy())
        hits_b += (b.ci.low.to_numpy() <= truth_b) & (truth_b <= b.ci.high.to_numpy())
        z.append((a.estimates.to_numpy() - truth_a) / a.std_errors.to_numpy())
    # 95 % intervals over 40 draws: a binomial 95 % band is 34..40 hits
    assert (hits_a >= 34).all() and (hits_b >= 34).all(), (hits_a, hits_b)
    # and the standard errors are the spread: rms z within the chi-square band for 40 draws
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    assert ((rms > 0.75) & (rms < 1.25)).all(), rms


def test_a_flat_cruise_cannot_identify_sigma():
    veh = truth_vehicle()
    t = np.arange(0, 600.0)
    cruise = pd.DataFrame({"time_s": t, "speed_mps": np.full(t.size, 20.0)})
    for seed in range(3):  # a refusal, whatever the noise draw
        m = synthesize_measurements(veh, cruise, seed=seed)
        with pytest.raises(evopt.InputError, match="'sigma' cannot be identified: the noise in its regressor"):
            evopt.estimate_road_load(m, veh)


def test_one_speed_flags_rolling_and_drag_but_not_sigma():
    veh = truth_vehicle()
    t = np.arange(0, 600.0)
    ramp = pd.DataFrame({"time_s": t, "speed_mps": np.minimum(t / 10, 1.0) * 20.0})
    with pytest.warns(evopt.IdentifiabilityWarning, match="f_aero"):
        est = evopt.estimate_road_load(synthesize_measurements(veh, ramp, seed=1), veh)
    assert set(est.flags) == {"f_rc", "f_aero"}
    assert abs(est["sigma"] - 1.10) < 3.5 * est.std_errors["sigma"]


def test_a_trip_at_standstill_is_an_error_naming_the_problem():
    veh = truth_vehicle()
    m = synthesize_measurements(veh, pd.DataFrame({"time_s": np.arange(100.0), "speed_mps": np.zeros(100)}), seed=0)
    with pytest.raises(evopt.InputError, match=r"barely moves \(0 of 100 samples"):
        evopt.estimate_road_load(m, veh)


def test_mismatched_states_and_bad_tables_are_named(logger_trip):
    veh, m, states = logger_trip
    short = m.table.iloc[:100]
    with pytest.raises(evopt.InputError, match="states have 1801 samples, measurements 100"):
        evopt.estimate_road_load(short, veh, states=states)
    with pytest.raises(evopt.InputError, match=r"missing sensor columns \['power_w'\]"):
        evopt.estimate_mass(m.table.drop(columns="power_w"), veh)
    table = m.table.copy()
    table.loc[7, "grade"] = np.nan
    with pytest.raises(evopt.InputError, match="'grade' is NaN.*row 7"):
        evopt.estimate_road_load(table, veh)
    with pytest.raises(evopt.InputError, match="loss must be"):
        evopt.estimate_road_load(m, veh, states=states, loss="l1")


# Stage C ----------------------------------------------------------------------------------
def wltc_phases():
    """The four WLTC 3b phases as four trips (thesis 3.5: 'cycles generated from the WLTP cycle')."""
    w = evopt.load_cycle("wltc_3b")
    edges = [0, 589, 1022, 1477, 1800]
    return [w[(w.time_s >= a) & (w.time_s <= b)].assign(time_s=lambda d, a=a: d.time_s - a).reset_index(drop=True)
            for a, b in zip(edges[:-1], edges[1:])]


def test_table_3_6_stage_c_recovers_the_truth_from_exact_energies():
    veh = truth_vehicle()
    trips = wltc_phases()
    energies = [evopt.simulate(veh, t).energy_kwh for t in trips]
    start = veh.replace(sigma=1.15, f_rc=0.0015).with_f_aero(1.7389)  # the thesis's "before"
    est = evopt.estimate_from_energy(trips, energies, start, energy_sd_kwh=0.001)
    assert est.details["converged"] and est.rank == 3
    for name in THESIS_TRUTH:
        assert rel_err(est.estimates, name, THESIS_TRUTH) < min(THESIS_ERR_3_6[name], 1e-5), name


def test_stage_c_matches_scipy_least_squares_on_noisy_energies():
    veh = truth_vehicle(0.010)
    trips = wltc_phases() + ["udds", "hwfet"]
    rng = np.random.default_rng(3)
    e_true = np.array([evopt.simulate(veh, t).energy_kwh for t in trips])
    sd = 0.005 * e_true + 0.01
    energies = e_true + rng.normal(0, 1, len(trips)) * sd
    params = ("f_rc", "f_aero")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", evopt.IdentifiabilityWarning)
        est = evopt.estimate_from_energy(trips, energies, veh, parameters=params, energy_sd_kwh=sd)
    arrays = [evopt.vehicles.drivetrain.trip_arrays(t) for t in trips]

    def resid(p):
        return (energies - trip_energies_kwh(veh.replace(f_rc=p[0]).with_f_aero(p[1]), arrays)) / sd

    ref = optimize.least_squares(resid, x0=[0.004, 0.8], x_scale=[0.001, 0.1], xtol=1e-14, ftol=1e-14, gtol=1e-14)
    np.testing.assert_allclose(est.estimates.to_numpy(), ref.x, rtol=1e-5)
    for j, name in enumerate(params):
        lo, hi = est.ci.loc[name]
        assert lo <= [0.010, 0.7389][j] <= hi


def test_stage_c_refuses_what_the_trips_cannot_identify():
    veh = truth_vehicle()
    with pytest.raises(evopt.InputError, match=r"cannot be identified separately"):
        evopt.estimate_from_energy(["udds"] * 3, [1.5, 1.5, 1.5], veh)
    t = np.arange(0, 300.0)
    cruise = [pd.DataFrame({"time_s": t, "speed_mps": np.full(t.size, v)}) for v in (10.0, 20.0, 30.0)]
    energies = [evopt.simulate(veh, c).energy_kwh for c in cruise]
    with pytest.raises(evopt.InputError, match="'sigma' cannot be identified: its regressor is zero"):
        evopt.estimate_from_energy(cruise, energies, veh)
    with pytest.raises(evopt.InputError, match="2 trips cannot identify 3 parameters"):
        evopt.estimate_from_energy(cruise[:2], energies[:2], veh)
    with pytest.raises(evopt.InputError, match="energies_kwh has 2 values for 3 trips"):
        evopt.estimate_from_energy(cruise, energies[:2], veh)


def test_stage_c_flags_sigma_when_energies_are_read_from_a_state_of_charge():
    # trips that start and end at rest see sigma only through the regen asymmetry: with the
    # energies read to 1 % (a state-of-charge gauge) it is not identified, and says so
    veh = truth_vehicle()
    trips = wltc_phases()
    e = np.array([evopt.simulate(veh, t).energy_kwh for t in trips]) * (1 + 0.01 * np.array([1, -1, 0.5, -0.5]))
    with pytest.warns(evopt.IdentifiabilityWarning, match="sigma"):
        est = evopt.estimate_from_energy(trips, e, veh)
    assert "sigma" in est.flags


# The two-stage strategy -------------------------------------------------------------------
def test_characterise_runs_stage_a_then_b_and_redoes_a():
    truth = truth_vehicle(0.010)
    trips = [synthesize_measurements(truth, c, seed=20 + i) for i, c in enumerate(["wltc_3b", "udds", "hwfet", "udds"])]
    prior = truth.replace(sigma=1.2, f_rc=0.006).with_f_aero(0.6)
    char = evopt.characterise(prior, trips, redo_every=2)
    assert list(char.history.stage) == ["A", "B", "A", "B"]
    # the fused road load is sharper than either stage A trip alone, and holds the truth
    se_single = char.results[0].std_errors
    assert (char.road_load["std_error"] < se_single).all()
    for name, value in THESIS_TRUTH.items():
        value = 0.010 if name == "f_rc" else value
        est, se = char.road_load.loc[name]
        assert abs(est - value) < 3 * se, name
    assert abs(char.vehicle.mass_kg - truth.mass_kg) < 3 * char.results[-1].std_errors["mass_kg"]
    known = evopt.characterise(truth, trips[:2], road_load_known=True)
    assert list(known.history.stage) == ["B", "B"]


def test_grade_from_altitude_and_the_solver_choice_do_not_change_the_answer():
    # a graded real trip (NREL TSDC): altitude integrated from the grade must give the same
    # estimate as the grade itself; OSQP and Clarabel agree after polishing
    veh = truth_vehicle(0.010)
    m = synthesize_measurements(veh, "tsdc_42648", seed=4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", evopt.IdentifiabilityWarning)
        by_grade = evopt.estimate_road_load(m, veh, bounds=False)
        t, v, grade = m.table.time_s.to_numpy(), m.truth.speed_mps.to_numpy(), m.table.grade.to_numpy()
        dist = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
        # altitude whose per-step rise over the GPS distance is the grade of that step
        vg = np.clip(m.table.speed_mps.to_numpy(), 0, None)
        dgps = np.diff(np.concatenate([[0.0], np.cumsum(0.5 * (vg[1:] + vg[:-1]) * np.diff(t))]))
        alt = np.concatenate([[100.0], 100.0 + np.cumsum(grade[:-1] * dgps)])
        table = m.table.drop(columns="grade").assign(altitude_m=alt)
        by_alt = evopt.estimate_road_load(evopt.Measurements(table=table, noise=m.noise), veh, bounds=False)
        osqp = evopt.estimate_road_load(m, veh, bounds=False, solver="OSQP")
    assert dist[-1] > 1000
    np.testing.assert_allclose(osqp.estimates.to_numpy(), by_grade.estimates.to_numpy(), rtol=1e-9)
    # the altitude route re-derives grade from noisy GPS distance: same answer within a tenth of an sd
    assert (np.abs(by_alt.estimates - by_grade.estimates) < 0.1 * by_grade.std_errors).all()


def test_noise_the_estimator_was_not_tuned_to():
    # data with twice the assumed sensor noise, and Laplace (heavy-tailed) errors on power, while the
    # estimator assumes the logger defaults: the chi-square statistic says the noise model is wrong,
    # and with the scale estimated from J/dof the intervals still hold the truth
    veh = truth_vehicle(0.010)
    truth = np.array([1.10, 0.010, 0.7389])
    z = []
    for seed in range(5):
        m = synthesize_measurements(veh, "wltc_3b", seed=900 + seed, noise=SensorNoise(0.2, 0.01, 0.02, 200.0))
        rng = np.random.default_rng(seed)
        table = m.table.copy()
        table["power_w"] += rng.laplace(0.0, 300.0, len(table))
        est = evopt.estimate_road_load(evopt.Measurements(table=table), veh)  # default (wrong) noise model
        assert est.J / est.dof > 1.5  # mis-specification is visible
        z.append((est.estimates.to_numpy() - truth) / est.std_errors.to_numpy())
    z = np.array(z)
    assert np.abs(z).max() < 3.5
    assert 0.5 < np.sqrt(np.mean(z ** 2)) < 1.6


def test_stage_b_methods_agree_with_a_custom_f_rc_bound(logger_trip):
    # the exact form: f_rc >= f_lo is q >= f_lo m in the exact form; both methods must honour it
    veh, m, states = logger_trip
    seq = evopt.estimate_mass(m, veh, states=states, method="sequential", bounds={"f_rc": 0.012})
    lin = evopt.estimate_mass(m, veh, states=states, method="linear", bounds={"f_rc": 0.012})
    assert seq["f_rc"] == pytest.approx(0.012, abs=1e-12) and lin["f_rc"] == pytest.approx(0.012, abs=1e-12)
    assert lin["mass_kg"] == pytest.approx(seq["mass_kg"], rel=1e-6)
    assert "at its lower bound 0.012" in lin.flags["f_rc"]
    # the bound binds: the unbounded estimate is below it
    assert evopt.estimate_mass(m, veh, states=states, method="linear")["f_rc"] < 0.012


def test_characterise_does_not_fuse_a_flagged_trip():
    # a good WLTC, then a one-speed trip (f_rc and f_aero not identified): the vehicle keeps the WLTC's
    # road load, which is what the fused estimate reports
    veh = truth_vehicle(0.010)
    t = np.arange(0, 600.0)
    ramp = pd.DataFrame({"time_s": t, "speed_mps": np.minimum(t / 10, 1.0) * 20.0})
    trips = [synthesize_measurements(veh, "wltc_3b", seed=5), synthesize_measurements(veh, ramp, seed=5)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", evopt.IdentifiabilityWarning)
        char = evopt.characterise(veh.replace(sigma=1.05), trips, redo_every=1)
        first = evopt.estimate_road_load(trips[0], veh.replace(sigma=1.05))
    assert char.results[1].flags  # the second trip is flagged...
    assert char.vehicle.f_aero == pytest.approx(first["f_aero"], rel=1e-9)  # ...and not fused
    assert char.road_load.loc["f_aero", "estimate"] == pytest.approx(char.vehicle.f_aero, rel=1e-9)


def test_implausible_estimates_are_flagged_with_a_reason():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", evopt.IdentifiabilityWarning)
        est = evopt.estimate_road_load(synthesize_measurements("tesla-model3-lr-awd", "wltc_3b", seed=1),
                                       "bmw-i3-120ah")
        mass = evopt.estimate_mass(synthesize_measurements(truth_vehicle(0.010).replace(mass_kg=3500.0), "wltc_3b",
                                                           seed=1), truth_vehicle(0.010))
    assert est["sigma"] > 1.2 and est.flags["sigma"].startswith("implausible: sigma")
    assert mass.flags["mass_kg"].startswith("implausible: mass")


def test_the_bad_data_loop_says_when_it_stops_at_its_limit():
    # power noise 5x what the estimator assumes: the chi-square test keeps failing; with a limit of
    # 3 removals the loop must stop and say so, not return as if the data were clean
    veh = truth_vehicle(0.010)
    m = synthesize_measurements(veh, "wltc_3b", seed=4, noise=SensorNoise(power_rel_sd=0.10, power_abs_sd_w=1000.0))
    rows = evopt.estimate_road_load(m.__class__(table=m.table, noise=SensorNoise()), veh)  # the wrong noise model
    from evopt.estimation import parameters as par

    states = estimate_states(m.__class__(table=m.table, noise=SensorNoise()))
    frame = par.road_load_rows(states).frame
    A = np.column_stack([veh.mass_kg * frame.dv_mps, veh.mass_kg * frame.rolling_s, frame.aero_m])
    y = (frame.force_ns - veh.mass_kg * frame.grade_mps).to_numpy()
    var = frame.force_var.to_numpy()
    _, _, removed = par._robust_fit(A, y, var, ("sigma", "f_rc", "f_aero"), lower=None, loss="squared", huber_m=1.345,
                                    solver=None, bad_data=True, lnr_threshold=3.0, context="t", rows=frame,
                                    max_removals=3)
    assert len(removed) == 3 and "stopped after removing 3 rows" in removed.attrs["stopped_at_limit"]
    # with the default limit, 41 rows go and no single row stands out any more, but J/dof is 2.2
    assert rows.J > rows.chi2_threshold
    assert rows.flags["bad_data"].startswith("the chi-square test fails (J/dof = 2.2")


def test_stage_c_with_ambient_temperatures_recovers_the_heating_load():
    # synthetic truth: the same four WLTC phases at four ambient temperatures, exact energies from
    # the model with 120 W/K of heating; stage C must return it (a consistency check)
    truth = truth_vehicle(0.010).replace(hvac_heating_w_per_k=120.0)
    trips = [evopt.load_cycle("wltc_3b").iloc[a:b].assign(time_s=lambda f: f.time_s - f.time_s.iloc[0])
             for a, b in ((0, 590), (589, 1023), (1022, 1478), (1477, 1801))]
    ambient = [-5.0, 3.0, 12.0, 25.0]
    from evopt.estimation.parameters import trip_energies_kwh
    from evopt.vehicles import trip_arrays

    e = trip_energies_kwh(truth, [trip_arrays(t) for t in trips], ambient)
    est = evopt.estimate_from_energy(trips, e, truth.replace(hvac_heating_w_per_k=50.0), ambient_c=ambient,
                                     parameters=("hvac_heating_w_per_k", "f_aero"), energy_sd_kwh=0.001)
    assert est["hvac_heating_w_per_k"] == pytest.approx(120.0, rel=1e-5)
    assert est["f_aero"] == pytest.approx(truth.f_aero, rel=1e-5)


def test_stage_c_on_the_real_i3_logs_agrees_with_the_epa_coast_down():
    # energies only (the logged battery energy of 60 real drives, no power trace): f_rc must cover the
    # thesis-form projection of the EPA's measured coast-down of the i3 (0.00795), an independent reference
    from evopt.io import list_trip_logs, load_trip_log
    from evopt.validation import TUM_I3_MASS_KG

    logs = [load_trip_log(n) for n in list_trip_logs()]
    veh = evopt.load_vehicle("bmw-i3-120ah").replace(mass_kg=TUM_I3_MASS_KG)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", evopt.IdentifiabilityWarning)
        est = evopt.estimate_from_energy(logs, [log.energy_kwh for log in logs], veh, scale="estimated",
                                         parameters=("f_rc", "f_aero", "aux_power_w", "hvac_heating_w_per_k"))
    epa = evopt.Vehicle.from_coastdown(veh, 129.0, 2.9553, 0.3962, test_mass_kg=1530.9).thesis_form()["f_rc"]
    lo, hi = est.ci.loc["f_rc"]
    assert lo < epa < hi, (lo, epa, hi)
    # the standby draw measured at standstill on the same logs (378 W), independent of the energies
    lo_aux, hi_aux = est.ci.loc["aux_power_w"]
    assert lo_aux < 380.0 < hi_aux, (lo_aux, hi_aux)
    assert "convergence" not in est.flags
    assert 100.0 < est["hvac_heating_w_per_k"] < 300.0


def test_the_huber_fit_takes_osqp_and_lands_on_scipys_point():
    # OSQP is the Huber loss's default (measured faster than Clarabel on the N-row QP); after the
    # polish both solvers give scipy's Huber minimiser (an independent implementation) to 1e-8
    from scipy.optimize import least_squares

    from evopt.estimation.lsq import solve_weighted

    rng = np.random.default_rng(5)
    A = np.column_stack([rng.normal(0, 3, 2000), rng.uniform(5, 15, 2000), rng.uniform(50, 300, 2000)])
    y = A @ [1.1, 0.4, 0.7] + rng.standard_t(2, 2000)
    ref = least_squares(lambda p: y - A @ p, np.linalg.lstsq(A, y, rcond=None)[0], loss="huber",
                        f_scale=1.345, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    fit = solve_weighted(A, y, np.ones(2000), names=("a", "b", "c"), loss="huber")
    assert fit.solver == "OSQP"
    np.testing.assert_allclose(fit.p, ref, rtol=1e-8)
    other = solve_weighted(A, y, np.ones(2000), names=("a", "b", "c"), loss="huber", solver="CLARABEL")
    assert other.solver == "CLARABEL"
    np.testing.assert_allclose(other.p, ref, rtol=1e-8)
