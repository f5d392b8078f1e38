"""Battery-side logs: the reader (sign convention, energy-conserving reduction, errors) and the
battery-side estimator (synthetic truth, noise it was not tuned to, the real BMW i3 logs)."""

import numpy as np
import pandas as pd
import pytest

import evopt
from evopt.estimation.battery_model import PARAMETERS, BatteryModel, estimate_battery_model, regressor_columns, trip_steps
from evopt.io import LogColumns, TripLog, list_trip_logs, load_trip_log, read_trip_log, reduce_log
from evopt.units import G_MPS2

RNG = np.random.default_rng(7)


def tum_like_file(tmp_path, n=600, name="TripX01.csv"):
    """A 10 Hz log in the TUM format: ';', latin-1, current negative when discharging."""
    t = np.arange(n) * 0.1
    speed_kph = 50 + 20 * np.sin(t / 5)
    volt = np.full(n, 380.0)
    amps = -(20 + 10 * np.sin(t / 3))  # discharging
    frame = pd.DataFrame({"Time [s]": t, "Velocity [km/h]": speed_kph, "Elevation [m]": 500 + t * 0.01,
                          "Battery Voltage [V]": volt, "Battery Current [A]": amps,
                          "Heating Power CAN [kW]": 0.5, "AirCon Power [kW]": 0.0, "Ambient Temperature [°C]": 5.0,
                          "Motor Torque [Nm]": 40.0})
    path = tmp_path / name
    frame.to_csv(path, sep=";", encoding="latin-1", index=False)
    return path, frame


def test_the_reader_states_the_sign_and_the_reduction_keeps_energy_and_distance(tmp_path):
    path, frame = tum_like_file(tmp_path)
    raw = read_trip_log(path, dt_s=None)
    assert (raw.table.battery_power_w > 0).all()  # -U I with I < 0: the battery discharges
    t = frame["Time [s]"].to_numpy()
    p = -(frame["Battery Voltage [V]"] * frame["Battery Current [A]"]).to_numpy()
    v = frame["Velocity [km/h]"].to_numpy() / 3.6
    # the rectangle rule on the steps (each row closes its step), and the trapezoid for distance
    energy = np.sum(p[1:] * np.diff(t)) / 3.6e6
    distance = np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)) / 1e3
    log = read_trip_log(path, dt_s=1.0)
    assert len(log.table) == 61  # the first sample, then 60 block ends (the last block is 0.9 s)
    assert log.energy_kwh == pytest.approx(energy, rel=1e-12)
    assert log.distance_km == pytest.approx(distance, rel=1e-12)
    assert log.table.hvac_power_w.iloc[5] == pytest.approx(500.0)
    assert reduce_log(log, 1.0) is log  # already at 1 s


def test_the_bundled_logs_keep_the_original_energies():
    # per_trip_summary.csv of the original 10 Hz data (trapezoid of -U I): A02 2.9346, B38 3.507 kWh
    assert len(list_trip_logs()) == 60
    assert load_trip_log("TripA02").energy_kwh == pytest.approx(2.9346, abs=5e-4)
    assert load_trip_log("TripB38").energy_kwh == pytest.approx(3.5070, abs=5e-4)
    assert load_trip_log("TripA02").distance_km == pytest.approx(23.5124, abs=1e-3)


@pytest.mark.parametrize("change, message", [
    (lambda f: f.drop(columns="Battery Current [A]"), "missing column 'Battery Current \\[A\\]'"),
    (lambda f: f.assign(**{"Velocity [km/h]": np.where(np.arange(len(f)) == 77, np.nan, f["Velocity [km/h]"])}),
     "speed_mps is missing or not a number at row 77"),
    (lambda f: f.assign(**{"Time [s]": np.where(np.arange(len(f)) == 40, 0.0, f["Time [s]"])}), "does not increase at row 40"),
])
def test_bad_logs_name_the_column_and_row(tmp_path, change, message):
    path, frame = tum_like_file(tmp_path)
    change(frame).to_csv(path, sep=";", encoding="latin-1", index=False)
    with pytest.raises(evopt.InputError, match=message):
        read_trip_log(path)


def test_a_log_that_stops_column_by_column_loses_only_its_tail(tmp_path):
    path, frame = tum_like_file(tmp_path)
    frame.loc[len(frame) - 3:, "Battery Voltage [V]"] = np.nan
    frame.to_csv(path, sep=";", encoding="latin-1", index=False)
    log = read_trip_log(path, dt_s=None)
    assert len(log.table) == len(frame) - 3 and any("3 trailing rows" in n for n in log.notes)


def test_log_columns_are_checked():
    with pytest.raises(evopt.InputError, match="give voltage and current together"):
        LogColumns(voltage="U")
    with pytest.raises(evopt.InputError, match="current_sign"):
        LogColumns(current_sign=0)


# The estimator on synthetic truth ------------------------------------------------------------
TRUTH = pd.Series({"sigma": 1.08, "road_load_a_n": 140.0, "road_load_b_n_per_mps": 2.5, "road_load_c_n_per_mps2": 0.40,
                   "copper_w_per_nm2": 0.15, "conversion_loss": 0.05, "base_w": 350.0, "heating_w_per_k": 150.0,
                   "cooling_w_per_k": 120.0, "warmup_j_per_k": 4.0e4, "cold_loss_per_k": 0.0,
                   "payload_kg": 90.0})
VEH = evopt.load_vehicle("bmw-i3-120ah").replace(mass_kg=1300.0)


def synthetic_logs(noise, seed=3, truth=TRUTH):
    """Logs whose battery power is the model's own with known parameters, plus noise: the estimator
    must invert them (a consistency check of the implementation, not of the model)."""
    TRUTH = truth
    rng = np.random.default_rng(seed)
    logs = []
    for k, (cycle, ambient) in enumerate([("wltc_3b", 2.0), ("udds", 10.0), ("hwfet", 20.0), ("us06", 30.0),
                                          ("nedc", 5.0), ("wltc_3b", 28.0), ("udds", 35.0), ("hwfet", -3.0)]):
        trip = evopt.load_cycle(cycle)
        table = trip[["time_s", "speed_mps"]].assign(altitude_m=200 + 20 * np.sin(trip.time_s / 200), ambient_c=ambient)
        s = trip_steps(table)
        power = regressor_columns(s, VEH, TRUTH) @ TRUTH.to_numpy() + VEH.mass_kg * G_MPS2 * s.sin * s.v
        power = np.maximum(power, -60e3) + noise(rng, len(power))
        logs.append(TripLog(table.assign(battery_power_w=np.r_[power[0], power]), name=f"{cycle}-{k}"))
    return logs


@pytest.mark.parametrize("prior", ["default", None])
def test_the_estimator_recovers_the_truth(prior):
    model = estimate_battery_model(synthetic_logs(lambda rng, n: rng.normal(0, 500.0, n)), VEH, regen_cap_w=60e3,
                                   friction_decel_mps2=9.0, prior=prior)
    z = ((model.params - TRUTH) / np.sqrt(np.diag(model.covariance))).drop(list(model.fixed))
    assert (z.abs() < 3.5).all(), z
    assert abs(model.params["sigma"] / TRUTH["sigma"] - 1) < 0.01
    assert abs(model.params["payload_kg"] - TRUTH["payload_kg"]) < 30.0
    assert not model.flags, model.flags
    if prior is not None:  # the logs carry far more than the prior: its weight is small on every parameter
        assert (model.prior_weight.dropna() < 0.2).all(), model.prior_weight


def test_noise_it_was_not_tuned_to():
    # heavy-tailed (Laplace) noise at twice the scale: the estimated scale keeps the intervals honest
    model = estimate_battery_model(synthetic_logs(lambda rng, n: rng.laplace(0, 700.0, n), seed=11), VEH,
                                   regen_cap_w=60e3, friction_decel_mps2=9.0)
    z = ((model.params - TRUTH) / np.sqrt(np.diag(model.covariance))).drop(list(model.fixed))
    assert (z.abs() < 4.0).all(), z


def test_a_prediction_interval_and_the_energy_are_consistent():
    logs = synthetic_logs(lambda rng, n: rng.normal(0, 500.0, n))
    model = estimate_battery_model(logs, VEH, regen_cap_w=60e3, friction_decel_mps2=9.0)
    pred = model.predict(logs[0])
    assert pred["low_kwh"] < logs[0].energy_kwh < pred["high_kwh"]
    assert pred["energy_kwh"] == pytest.approx(logs[0].energy_kwh, rel=0.01)
    assert model.loo is not None and len(model.loo) == len(logs)


def test_too_few_logs_or_no_power_are_refused():
    logs = synthetic_logs(lambda rng, n: rng.normal(0, 500.0, n))
    with pytest.raises(evopt.InputError, match="at least 2"):
        estimate_battery_model(logs[:1], VEH, prior=None)
    bare = TripLog(logs[0].table.drop(columns="battery_power_w"), name="bare")
    with pytest.raises(evopt.InputError, match="bare: no battery_power_w"):
        estimate_battery_model([bare, logs[1]], VEH)


def test_on_the_real_logs_plain_least_squares_is_implausible_and_the_prior_is_not():
    # the real BMW i3 logs: plain least squares lets the parameters absorb each other's errors (sigma far
    # above what rotating parts give); with the priors every estimate is physical
    logs = [load_trip_log(n) for n in list_trip_logs()[::3]]
    veh = VEH.replace(mass_kg=1270.0)
    plain = estimate_battery_model(logs, veh, leave_one_out=False, prior=None)
    assert set(plain.params.index) == set(PARAMETERS)
    assert plain.flags["sigma"].startswith("implausible")
    model = estimate_battery_model(logs, veh, leave_one_out=False)
    assert not any(v.startswith("implausible") for v in model.flags.values()), model.flags
    assert 1.02 <= model.params["sigma"] <= 1.15
    table = model.table()
    assert {"prior_mean", "prior_sd", "prior_weight"} <= set(table.columns)
    assert ((table.prior_weight.dropna() >= 0) & (table.prior_weight.dropna() <= 1)).all()
    assert isinstance(model, BatteryModel) and model.regen_cap_w > 20e3


def test_the_ambient_temperature_adds_the_hvac_load_in_closed_form():
    # HVAC at 5 degC: the heating slope x 13 K, drawn for the whole trip (the road load held at its
    # reference: here 5 degC, so that only the HVAC differs)
    veh = evopt.load_vehicle("bmw-i3-120ah").replace(road_load_ref_c=5.0)
    cold, off = evopt.simulate(veh, "udds", ambient_c=5.0), evopt.simulate(veh, "udds")
    hvac_w = veh.hvac_base_w + veh.hvac_heating_w_per_k * (veh.hvac_heat_below_c - 5.0)
    assert cold.energy_j - off.energy_j == pytest.approx(hvac_w * off.duration_s, rel=1e-12)
    out = evopt.predict_demand(100.0, veh, station_trips=["udds"], ambient_c=5.0)
    assert out.kwh_per_km.iloc[0] == pytest.approx(cold.kwh_per_km, rel=1e-12)
    with pytest.raises(evopt.InputError, match="ambient_c = 500"):
        evopt.simulate(veh, "udds", ambient_c=500)


def test_predict_demand_with_a_battery_model_gives_the_interval_of_one_drive():
    logs = synthetic_logs(lambda rng, n: rng.normal(0, 500.0, n))
    model = estimate_battery_model(logs, VEH, regen_cap_w=60e3, friction_decel_mps2=9.0)
    out = evopt.predict_demand([50.0, 100.0], battery_model=model, station_trips=["udds", "hwfet"], ambient_c=10.0)
    parts = [model.predict(evopt.load_cycle(c)[["time_s", "speed_mps"]], ambient_c=10.0) for c in ("udds", "hwfet")]
    rate = sum(p["energy_kwh"] for p in parts) / sum(p["distance_km"] for p in parts)
    assert out.kwh_per_km.iloc[0] == pytest.approx(rate, rel=1e-12)
    assert out.energy_kwh.iloc[1] == pytest.approx(2 * out.energy_kwh.iloc[0], rel=1e-12)
    assert (out.energy_low_kwh < out.energy_kwh).all() and (out.energy_kwh < out.energy_high_kwh).all()
    with pytest.raises(evopt.InputError, match="needs ambient_c"):
        evopt.predict_demand(50.0, battery_model=model, station_trips=["udds"])


def test_battery_side_stage_b_recovers_a_trip_mass():
    # the model learnt at 1300 kg (+ its payload); a trip driven with 200 kg more is generated at 1500 kg (+ payload)
    logs = synthetic_logs(lambda rng, n: rng.normal(0, 500.0, n))
    model = estimate_battery_model(logs, VEH, regen_cap_w=60e3, friction_decel_mps2=9.0)
    heavy_veh = VEH.replace(mass_kg=1500.0)
    trip = evopt.load_cycle("wltc_3b")
    table = trip[["time_s", "speed_mps"]].assign(altitude_m=200 + 20 * np.sin(trip.time_s / 200), ambient_c=12.0)
    s = trip_steps(table)
    power = regressor_columns(s, heavy_veh, TRUTH) @ TRUTH.to_numpy() + heavy_veh.mass_kg * G_MPS2 * s.sin * s.v
    power = np.maximum(power, -60e3) + np.random.default_rng(5).normal(0, 500.0, len(power))
    log = TripLog(table.assign(battery_power_w=np.r_[power[0], power]), name="heavy")
    from evopt.estimation.battery_model import estimate_battery_mass

    est = estimate_battery_mass(log, model)
    true_mass = 1500.0 + TRUTH["payload_kg"]  # the trip's whole moving mass: the vehicle and its payload
    assert abs(est.mass_kg - true_mass) < 3.5 * est.std_error_kg, (est.mass_kg, est.std_error_kg)
    assert est.std_error_kg < 40.0 and not est.flags
    lo, hi = est.ci()
    assert lo < true_mass < hi


def test_with_the_hvac_taken_out_the_drives_cold_loss_is_estimated():
    # the drive's energy alone (hvac="off"): its loss grows by c_cold per kelvin below 20 degC
    truth = TRUTH.copy()
    truth[["heating_w_per_k", "cooling_w_per_k", "warmup_j_per_k"]] = 0.0
    truth["cold_loss_per_k"] = 0.004
    logs = synthetic_logs(lambda rng, n: rng.normal(0, 500.0, n), truth=truth)
    model = estimate_battery_model(logs, VEH, regen_cap_w=60e3, friction_decel_mps2=9.0, hvac="off")
    z = (model.params - truth) / np.sqrt(np.diag(model.covariance)).clip(1e-300)
    free = [n for n in PARAMETERS if n not in model.fixed]
    assert (z[free].abs() < 3.5).all(), z
    assert model.params["cold_loss_per_k"] == pytest.approx(0.004, abs=0.001)
    # with the HVAC estimated, the heating slope carries the cold: the drive's cold loss is held at 0
    assert estimate_battery_model(logs, VEH, regen_cap_w=60e3, friction_decel_mps2=9.0,
                                  leave_one_out=False).fixed["cold_loss_per_k"] == 0.0


def test_the_map_intervals_cover_truths_drawn_from_the_prior():
    # statistical: when the truth is drawn from the prior, the posterior's 95 % intervals must cover it
    # at about 95 % (a Bayesian estimator's calibration); 3 short noisy logs per vehicle, so the prior
    # carries real weight; 12 seeds x 10 parameters with a prior (warm-up and cold loss held)
    from evopt.estimation.battery_model import default_prior

    prior = default_prior(VEH)
    names = [n for n in PARAMETERS if np.isfinite(prior.sd.get(n, np.inf)) and n != "cold_loss_per_k"]
    z_all, weights = [], []
    for seed in range(12):
        rng = np.random.default_rng(100 + seed)
        truth = TRUTH.copy()
        truth["warmup_j_per_k"], truth["cold_loss_per_k"] = 0.0, 0.0
        for n in names:  # positive where physics needs it: a truncated draw
            while True:
                value = rng.normal(prior.mean[n], prior.sd[n])
                if value > (1.0 if n == "sigma" else 0.0 if n != "payload_kg" else -200.0):
                    break
            truth[n] = value
        logs = synthetic_logs(lambda r, k: r.normal(0, 1500.0, k), seed=seed, truth=truth)[:3]
        model = estimate_battery_model(logs, VEH, regen_cap_w=60e3, friction_decel_mps2=9.0, leave_one_out=False,
                                       fixed={"warmup_j_per_k": 0.0})
        se = np.sqrt(np.diag(model.covariance.loc[names, names]))
        z_all.append((model.params[names] - truth[names]).to_numpy() / se)
        weights.append(model.prior_weight[names].to_numpy())
    z = np.concatenate(z_all)
    assert 0.85 <= np.mean(np.abs(z) < 1.96) <= 1.0, np.mean(np.abs(z) < 1.96)
    assert 0.7 < np.std(z) < 1.3, np.std(z)
    assert np.mean(np.concatenate(weights)) > 0.2  # the prior did matter here
