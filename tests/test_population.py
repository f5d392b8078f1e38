"""Cars in general: the chain defaults and their provenance, the population's unfitted interval, the road load
at an ambient temperature, and what real logs need (delimiters, evopt's own columns, a trip's ambient column,
stage C on coast-down vehicles)."""

import warnings

import numpy as np
import pandas as pd
import pytest

import evopt
from evopt.io import EVOPT_LOG, load_trip_log, read_trip_log
from evopt.vehicles import population as pop
from evopt.vehicles._reference import simulate_loop
from evopt.vehicles.drivetrain import trip_arrays


@pytest.fixture(scope="module")
def feats():
    return pop.population_features()


def test_the_chain_defaults_are_the_fit_they_say_they_are(feats):
    # provenance: SHARED_DEFAULTS holds what tools/fit_population_defaults.py fits on the bundled table
    coef = pop.fit_chain(feats)
    for key in ("eta_traction", "eta_regen", "bench_aux_power_w"):
        assert evopt.SHARED_DEFAULTS[key] == pytest.approx(coef[key], rel=1e-3), key
    assert len(feats) == 365 and feats.make.nunique() == 25 and (feats.trace_miss_count == 0).all()


def test_the_fit_is_least_squares_in_the_relative_errors(feats):
    # a second formulation: scipy's bounded least squares on the same relative residuals
    from scipy.optimize import lsq_linear

    X, y = pop._design(feats, evopt.SHARED_DEFAULTS["charger_efficiency"])
    res = lsq_linear(X / y[:, None], np.ones(len(y)), bounds=(0, np.inf), tol=1e-12)
    coef = pop.fit_chain(feats)
    assert 1 / res.x[0] == pytest.approx(coef["eta_traction"], rel=1e-6)
    assert res.x[1] == pytest.approx(coef["eta_regen"], rel=1e-5)


def test_the_simulated_energy_is_linear_in_the_chain_coefficients(feats):
    # the simulation in chain mode against the features' closed form, row by row
    table = pop.epa_population()
    cycles = {c: trip_arrays(c) for c in pop.CYCLES}
    for i in (0, 57, 200, 364):
        veh = pop.bench(pop.population_vehicle(table.iloc[i]))
        res = evopt.vehicles.drivetrain.simulate_arrays(veh, *cycles[table.cycle.iloc[i]])
        f = feats.iloc[i]
        closed = (f.traction_j / veh.eta_traction - veh.eta_regen * f.recoverable_j
                  + veh.aux_power_w * f.duration_s)
        assert res.energy_j == pytest.approx(closed, rel=1e-12)


def test_chain_mode_matches_the_per_step_loop():
    veh = evopt.load_vehicle("nissan-leaf-40kwh")
    for cycle in ("wltc_3b", "udds", "us06"):
        arrays = trip_arrays(cycle)
        fast = evopt.vehicles.drivetrain.simulate_arrays(veh, *arrays)
        loop = simulate_loop(veh, *arrays)
        assert fast.energy_j == pytest.approx(loop["energy_j"], rel=1e-9)


def test_the_unfitted_spread_is_what_the_population_gives():
    table = pop.leave_one_make_out()
    spread = pop.unfitted_spread(table)
    for key, value in pop.UNFITTED_SPREAD.items():
        assert spread[key] == pytest.approx(value, abs=0.005), key
    # out of sample: every make predicted by a fit it was not in
    assert table.groupby("make").eta_traction.nunique().eq(1).all()
    assert table.eta_traction.nunique() == table.make.nunique()


def test_a_car_with_no_logs_gets_the_population_interval():
    out = evopt.predict_demand([100.0], "bmw-i3-120ah", station_trips=["udds"])
    e = out.energy_kwh.iloc[0]
    assert out.energy_low_kwh.iloc[0] == pytest.approx(e * (1 + pop.UNFITTED_SPREAD["q025"]), rel=1e-12)
    assert out.energy_high_kwh.iloc[0] == pytest.approx(e * (1 + pop.UNFITTED_SPREAD["q975"]), rel=1e-12)
    # at another level, the log-normal of the robust sd: 68 % is about +-1 sd
    lo, hi = pop.unfitted_interval(10.0, 0.6827)
    assert np.log(hi / 10.0) == pytest.approx(pop.UNFITTED_SPREAD["robust_sd"], rel=1e-3)
    with pytest.raises(evopt.InputError, match="confidence"):
        evopt.predict_demand([100.0], "bmw-i3-120ah", station_trips=["udds"], confidence=1.5)


def test_the_population_interval_covers_unseen_makes():
    # statistical, over the 25 makes held out in turn: 95 % of rows inside by construction of the
    # quantiles; per cycle it must still cover 88-100 % (neither cycle carries the whole spread)
    table = pop.leave_one_make_out()
    ratio = 1 / (1 + table.rel_error)
    inside = (ratio - 1 >= pop.UNFITTED_SPREAD["q025"]) & (ratio - 1 <= pop.UNFITTED_SPREAD["q975"])
    for cycle, g in inside.groupby(table.cycle):
        assert 0.88 <= g.mean() <= 1.0, (cycle, g.mean())


def test_the_road_load_at_an_ambient_temperature_in_closed_form():
    # constant 72 km/h for 600 s on the level: wheel energy = (f_r (A + B v) + f_a C v^2) v t
    veh = evopt.load_vehicle("bmw-i3-120ah").replace(aux_power_w=0.0, hvac_heating_w_per_k=0.0, hvac_cooling_w_per_k=0.0)
    v, t = 20.0, np.arange(0, 601.0)
    trip = pd.DataFrame({"time_s": t, "speed_mps": v})
    a, b, c = veh.road_load
    for ambient in (-10.0, 20.0, 35.0):
        f_r = 1 / (1 + 0.008 * (ambient - 20.0))
        f_a = 293.15 / (273.15 + ambient)
        res = evopt.simulate(veh, trip, ambient_c=ambient)
        expected = (f_r * (a + b * v) + f_a * c * v ** 2) * v * 600.0 / veh.eta_traction
        assert res.energy_j == pytest.approx(expected, rel=1e-12), ambient


def test_hvac_is_zero_in_the_comfort_band():
    veh = evopt.load_vehicle("generic-compact-ev").replace(road_load_ref_c=21.0, tyre_rr_temp_coef_per_k=0.0)
    assert veh.hvac_base_w == 0.0
    for ambient in (18.0, 21.0, 24.0):
        assert evopt.vehicles.losses.hvac_power_w(veh, ambient) == 0.0
    assert evopt.vehicles.losses.hvac_power_w(veh, 8.0) == pytest.approx(10 * veh.hvac_heating_w_per_k)


def test_an_ambient_column_in_a_trip_is_used_per_step_or_refused():
    veh = evopt.load_vehicle("bmw-i3-120ah")
    trip = evopt.load_cycle("udds")
    cold = trip.assign(ambient_c=0.0)
    assert evopt.simulate(veh, cold).energy_j == pytest.approx(evopt.simulate(veh, trip, ambient_c=0.0).energy_j,
                                                               rel=1e-12)
    # per step: half the trip at 0 degC and half at 10 degC lies between the two
    mixed = trip.assign(ambient_c=np.where(trip.time_s < trip.time_s.iloc[-1] / 2, 0.0, 10.0))
    e = [evopt.simulate(veh, trip, ambient_c=x).energy_j for x in (0.0, 10.0)]
    assert e[1] < evopt.simulate(veh, mixed).energy_j < e[0]
    with pytest.raises(evopt.InputError, match="both give the ambient temperature"):
        evopt.simulate(veh, cold, ambient_c=5.0)
    with pytest.raises(evopt.InputError, match="column 'ambient_c' is .* at row 3"):
        evopt.simulate(veh, trip.assign(ambient_c=np.where(trip.index == 3, 290.0, 5.0)))


@pytest.mark.parametrize("sep", [",", ";", "\t", "|"])
def test_read_trip_log_sniffs_the_delimiter_and_says_which(tmp_path, sep):
    table = load_trip_log("TripB05").table
    path = tmp_path / "trip.csv"
    table.to_csv(path, sep=sep, index=False)
    log = read_trip_log(path, EVOPT_LOG)
    assert f"delimiter {sep!r} sniffed from the file" in log.notes
    # evopt's own preset keeps the altitude, ambient, HVAC and torque columns
    assert {"altitude_m", "ambient_c", "hvac_power_w", "motor_torque_nm"} <= set(log.table.columns)
    assert log.energy_kwh == pytest.approx(load_trip_log("TripB05").energy_kwh, rel=1e-9)


def test_evopt_log_reads_what_the_file_has_and_says_what_it_lacks(tmp_path):
    table = load_trip_log("TripB05").table[["time_s", "speed_mps", "battery_power_w", "ambient_c"]]
    path = tmp_path / "trip.csv"
    table.to_csv(path, index=False)
    log = read_trip_log(path, EVOPT_LOG)
    assert "ambient_c" in log.table and "altitude_m" not in log.table
    assert any("optional columns not in the file: altitude_m" in n for n in log.notes)
    (tmp_path / "one.csv").write_text("time_s speed_mps\n0 1\n1 2\n")
    with pytest.raises(evopt.InputError, match="cannot tell the delimiter"):
        read_trip_log(tmp_path / "one.csv", EVOPT_LOG)


def _stage_c_case():
    base = evopt.load_vehicle("nissan-leaf-40kwh")
    coast = evopt.Vehicle.from_coastdown(base, 115.16, 3.4319, 0.43293, test_mass_kg=1757.7)
    cycles = ["wltc_3b", "udds", "hwfet", "nedc", "us06"]
    ambient = [0.0, 5.0, 10.0, 25.0, 30.0]
    return coast, cycles, ambient


def test_stage_c_on_a_coast_down_vehicle_returns_a_vehicle_that_reproduces_the_energies():
    from evopt.estimation.parameters import trip_energies_kwh

    coast, cycles, ambient = _stage_c_case()
    arrays = [trip_arrays(c) for c in cycles]
    truth = coast.replace(sigma=1.08, aux_power_w=500.0, hvac_heating_w_per_k=120.0)
    energies = trip_energies_kwh(truth, arrays, ambient)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", evopt.IdentifiabilityWarning)
        est = evopt.estimate_from_energy(cycles, energies, coast, parameters=("sigma", "aux_power_w",
                                                                               "hvac_heating_w_per_k"),
                                         ambient_c=ambient)
    # every estimated value is carried by the returned vehicle, the aux and HVAC terms included
    assert est.vehicle.aux_power_w == pytest.approx(est["aux_power_w"], rel=1e-12)
    assert est.vehicle.hvac_heating_w_per_k == pytest.approx(est["hvac_heating_w_per_k"], rel=1e-12)
    assert np.allclose(trip_energies_kwh(est.vehicle, arrays, ambient), energies, rtol=1e-6)
    assert est["aux_power_w"] == pytest.approx(500.0, rel=1e-4)
    # f_rc and f_aero of a coast-down vehicle: estimated on its thesis-form projection, used as returned
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", evopt.IdentifiabilityWarning)
        est2 = evopt.estimate_from_energy(cycles, energies, truth, parameters=("f_rc", "f_aero"), ambient_c=ambient)
    assert not est2.vehicle.has_coastdown
    assert np.allclose(trip_energies_kwh(est2.vehicle, arrays, ambient), est2.details["energies_kwh"], rtol=1e-9)
    assert np.allclose(est2.details["energies_kwh"], energies, rtol=0.01)  # the projection's own residual


def test_stage_c_says_when_it_stops_without_converging_and_hvac_can_be_off():
    coast, cycles, ambient = _stage_c_case()
    energies = [evopt.simulate(coast.replace(sigma=1.1), c).energy_kwh for c in cycles]
    with pytest.warns(evopt.IdentifiabilityWarning, match="did not converge in 1"):
        est = evopt.estimate_from_energy(cycles, energies, coast, parameters=("sigma", "aux_power_w"), max_iter=1,
                                         ambient_c=ambient)
    assert "convergence" in est.flags
    # a dynamometer log: no HVAC, road load at its reference, whatever the ambient
    est = evopt.estimate_from_energy(cycles, energies, coast, parameters=("sigma", "aux_power_w"), hvac="off",
                                     ambient_c=ambient)
    assert est["sigma"] == pytest.approx(1.1, rel=1e-6) and "convergence" not in est.flags
    with pytest.raises(evopt.InputError, match="hvac='off' leaves no HVAC load"):
        evopt.estimate_from_energy(cycles, energies, coast, parameters=("hvac_heating_w_per_k",), hvac="off")


def test_the_battery_model_takes_fixed_terms_and_hvac_off():
    from evopt.estimation.battery_model import estimate_battery_model

    logs = [load_trip_log(n) for n in ("TripA02", "TripA04", "TripA07", "TripA15", "TripA16")]
    veh = evopt.load_vehicle("bmw-i3-120ah").replace(mass_kg=1270.0)
    model = estimate_battery_model(logs, veh, hvac="off", fixed={"payload_kg": 100.0}, leave_one_out=False)
    for name in ("heating_w_per_k", "cooling_w_per_k", "warmup_j_per_k"):
        assert model.params[name] == 0.0 and model.covariance.loc[name, name] == 0.0
    assert model.params["payload_kg"] == 100.0
    assert (model.table().loc[["payload_kg", "heating_w_per_k"], "flag"] == "fixed").all()
    with pytest.raises(evopt.InputError, match="unknown parameters"):
        estimate_battery_model(logs, veh, fixed={"drag": 1.0})


def test_one_published_figure_calibrates_the_car_exactly():
    from evopt.vehicles.drivetrain import simulate

    veh = pop.calibrate_to_figure("nissan-leaf-40kwh", "hwfet", 14.83, origin="EPA")
    res = simulate(pop.bench(veh), "hwfet")
    assert res.energy_kwh / veh.charger_efficiency / res.distance_km * 100 == pytest.approx(14.83, rel=1e-10)
    assert veh.sources["eta_traction"].startswith(pop.CALIBRATED) and pop.spread_for(veh) is pop.CALIBRATED_SPREAD
    assert pop.spread_for(evopt.load_vehicle("nissan-leaf-40kwh")) is pop.UNFITTED_SPREAD
    out = evopt.predict_demand([100.0], veh, station_trips=["udds"])
    e = out.energy_kwh.iloc[0]
    assert out.energy_high_kwh.iloc[0] == pytest.approx(e * (1 + pop.CALIBRATED_SPREAD["q975"]), rel=1e-12)
    with pytest.raises(evopt.InputError, match="would need eta_traction"):
        pop.calibrate_to_figure("nissan-leaf-40kwh", "hwfet", 5.0)
    with pytest.raises(evopt.InputError, match="is it Wh/km, or MPGe"):
        pop.calibrate_to_figure("nissan-leaf-40kwh", "hwfet", 140.0 * 10)
    with pytest.raises(evopt.InputError, match="'chain' losses"):
        pop.calibrate_to_figure(evopt.load_vehicle("nissan-leaf-40kwh").replace(drivetrain_losses="constant"),
                                "hwfet", 14.83)


def test_the_calibrated_spread_is_what_the_population_gives():
    spread = pop.calibrated_spread()
    for key, value in pop.CALIBRATED_SPREAD.items():
        assert spread[key] == pytest.approx(value, abs=0.005), key
    assert spread["pairs"] == 360


def test_the_three_car_file_from_one_figure_each():
    # out of sample (BMW and Tesla are not in the bundled population): every row's other cycle within 5 %
    from evopt.validation import epa_dyno_cross_table

    cross = epa_dyno_cross_table()
    assert len(cross) == 20 and (cross.difference_pct.abs() <= 5.0).all(), cross
    assert cross.eta_traction.between(0.8, 1.0).all()


def test_stage_c_with_a_prior_is_map_and_says_the_prior_weight():
    from evopt.estimation.parameters import stage_c_prior, trip_energies_kwh

    coast, cycles, ambient = _stage_c_case()
    arrays = [trip_arrays(c) for c in cycles]
    truth = coast.replace(sigma=1.08, aux_power_w=500.0)
    energies = trip_energies_kwh(truth, arrays, ambient)
    # a second formulation of the MAP: scipy least squares on the data and prior residuals together
    from scipy.optimize import least_squares

    prior = {"sigma": (1.065, 0.035), "aux_power_w": (380.0, 200.0)}
    sd = 0.01 * np.abs(energies) + 0.05

    def residuals(q):
        model = trip_energies_kwh(coast.replace(sigma=float(q[0]), aux_power_w=float(q[1])), arrays, ambient)
        return np.r_[(energies - model) / sd, (q[0] - 1.065) / 0.035, (q[1] - 380.0) / 200.0]

    ref = least_squares(residuals, x0=[1.065, 380.0], x_scale=[0.01, 10.0], xtol=1e-12, ftol=1e-14)
    est = evopt.estimate_from_energy(cycles, energies, coast, parameters=("sigma", "aux_power_w"),
                                     ambient_c=ambient, prior=prior)
    assert est["sigma"] == pytest.approx(ref.x[0], rel=1e-5)
    assert est["aux_power_w"] == pytest.approx(ref.x[1], rel=1e-4)
    weights = est.details["prior_weight"]
    assert set(weights) == {"sigma", "aux_power_w"} and all(0 < w < 1 for w in weights.values())
    assert set(stage_c_prior(coast)) == {"sigma", "f_rc", "f_aero", "mass_kg", "aux_power_w",
                                         "hvac_heating_w_per_k", "hvac_cooling_w_per_k"}
    with pytest.raises(evopt.InputError, match="unknown parameters"):
        evopt.estimate_from_energy(cycles, energies, coast, parameters=("sigma",), prior={"drag": (1, 1)})


def test_stage_a_with_a_prior_tends_to_the_data_and_to_the_prior_in_its_limits():
    i3 = evopt.load_vehicle("bmw-i3-120ah")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", evopt.IdentifiabilityWarning)
        trip = evopt.synthesize_measurements(i3, "wltc_3b", seed=1)
        plain = evopt.estimate_road_load(trip, i3, scale="known")
        vague = evopt.estimate_road_load(trip, i3, scale="known", prior={"sigma": (1.065, 1e3)})
        tight = evopt.estimate_road_load(trip, i3, scale="known", prior={"sigma": (1.2, 1e-7)})
    assert vague["sigma"] == pytest.approx(plain["sigma"], rel=1e-8)
    assert vague.details["prior_weight"]["sigma"] < 1e-6
    assert tight["sigma"] == pytest.approx(1.2, rel=1e-6) and tight.details["prior_weight"]["sigma"] > 0.999


def test_stage_a_with_the_default_prior_answers_where_the_trip_alone_cannot():
    # 600 s at a constant 72 km/h: no acceleration, so the trip alone cannot tell sigma (an error);
    # with the priors, sigma is the prior's and says so
    i3 = evopt.load_vehicle("bmw-i3-120ah")
    t = np.arange(0, 601.0)
    cruise = pd.DataFrame({"time_s": t, "speed_mps": 20.0})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", evopt.IdentifiabilityWarning)
        meas = evopt.synthesize_measurements(i3, cruise, seed=0)
        with pytest.raises(evopt.InputError, match="sigma"):
            evopt.estimate_road_load(meas, i3)
        est = evopt.estimate_road_load(meas, i3, prior="default")
    assert est["sigma"] == pytest.approx(1.065, abs=0.01) and est.details["prior_weight"]["sigma"] > 0.95


def test_stage_b_with_a_mass_prior_is_exact_in_the_linear_form():
    i3 = evopt.load_vehicle("bmw-i3-120ah")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", evopt.IdentifiabilityWarning)
        trip = evopt.synthesize_measurements(i3.replace(mass_kg=i3.mass_kg + 150.0), "wltc_3b", seed=2)
        plain = evopt.estimate_mass(trip, i3, method="linear", scale="known")
        vague = evopt.estimate_mass(trip, i3, method="linear", scale="known", prior={"mass_kg": (1400.0, 1e6)})
        tight = evopt.estimate_mass(trip, i3, method="linear", scale="known", prior={"mass_kg": (1400.0, 1e-6)})
    assert vague["mass_kg"] == pytest.approx(plain["mass_kg"], rel=1e-8)
    assert tight["mass_kg"] == pytest.approx(1400.0, rel=1e-7) and tight.details["prior_weight"]["mass_kg"] > 0.999
    with pytest.raises(evopt.InputError, match="needs method='linear'"):
        evopt.estimate_mass(trip, i3, prior="default")
    with pytest.raises(evopt.InputError, match="mass_kg only"):
        evopt.estimate_mass(trip, i3, method="linear", prior={"f_rc": (0.007, 0.001)})


def test_the_spread_left_is_the_cars_own():
    # the claim the defaults' provenance rests on: a car's errors on the two cycles move together
    assert pop.cycle_error_correlation() > 0.8
