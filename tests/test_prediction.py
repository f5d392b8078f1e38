"""Energy requirement prediction (issue 4): references are hand arithmetic and direct simulation."""

import numpy as np
import pandas as pd
import pytest

import evopt
from evopt.estimation.measurements import synthesize_measurements

STATION_TRIPS = ["wltc_3b", "udds", "hwfet", "nedc"]


def test_thesis_example_0_1275_kwh_per_km_gives_12_75_kwh_for_100_km():
    table = evopt.predict_demand(100.0, kwh_per_km=0.1275)
    assert list(table.columns[:4]) == ["vehicle_id", "range_km", "kwh_per_km", "energy_kwh"]
    assert table.energy_kwh.iloc[0] == pytest.approx(12.75, rel=1e-15)


def test_per_trip_is_total_energy_over_total_distance():
    generic = evopt.load_vehicle("generic-compact-ev")
    runs = [evopt.simulate(generic, c) for c in STATION_TRIPS]
    reference = sum(r.energy_kwh for r in runs) / sum(r.distance_km for r in runs)
    table = evopt.predict_demand([100.0, 35.0], station_trips=STATION_TRIPS, vehicle_ids=["a", "b"])
    np.testing.assert_allclose(table.kwh_per_km, reference, rtol=1e-12)
    np.testing.assert_allclose(table.energy_kwh, [100 * reference, 35 * reference], rtol=1e-12)
    assert list(table.source) == ["station_trips"] * 2


def test_mean_trip_is_the_sample_mean_and_keeps_the_mean_distance():
    trips = [evopt.load_cycle(c) for c in ("udds", "hwfet")]
    mean = evopt.mean_trip(trips)
    assert len(mean) == len(trips[0])  # as long as the longest (UDDS, 1370 s)
    k = 300
    assert mean.speed_mps[k] == pytest.approx(0.5 * (trips[0].speed_mps[k] + trips[1].speed_mps[k]), rel=1e-12)
    assert mean.speed_mps[1000] == pytest.approx(0.5 * trips[0].speed_mps[1000], rel=1e-12)  # HWFET has ended

    def distance(t):
        v, s = t.speed_mps.to_numpy(), t.time_s.to_numpy()
        return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(s)))

    assert distance(mean) == pytest.approx(np.mean([distance(t) for t in trips]), rel=1e-12)


def test_the_averaged_profile_underestimates():
    # averaging smooths accelerations: the profile method needs less energy per km than the trips
    per_trip = evopt.consumption_kwh_per_km("generic-compact-ev", STATION_TRIPS, method="per_trip")
    profile = evopt.consumption_kwh_per_km("generic-compact-ev", STATION_TRIPS, method="profile")
    assert profile < 0.95 * per_trip


def test_history_uses_the_estimated_parameters():
    truth = evopt.load_vehicle("bmw-i3-120ah").replace(f_rc=0.009).with_f_aero(0.9)
    history = [synthesize_measurements(truth, c, seed=40 + i) for i, c in enumerate(["wltc_3b", "udds"])]
    table = evopt.predict_demand(100.0, "bmw-i3-120ah", history=history, uncertainty=True)
    trips = [evopt.load_cycle(c) for c in ("wltc_3b", "udds")]
    true_rate = evopt.consumption_kwh_per_km(truth, trips)
    book_rate = evopt.consumption_kwh_per_km("bmw-i3-120ah", trips)
    row = table.iloc[0]
    assert row.source == "history"
    # the prediction lands on the true vehicle's consumption, not the brochure vehicle's
    assert abs(row.kwh_per_km - true_rate) < 3 * row.kwh_per_km_sd
    assert abs(row.kwh_per_km - true_rate) < 0.2 * abs(book_rate - true_rate)
    assert row.energy_sd_kwh == pytest.approx(100 * row.kwh_per_km_sd, rel=1e-12)


def test_a_demand_table_with_per_vehicle_history():
    truth = evopt.load_vehicle("bmw-i3-120ah")
    demand = pd.DataFrame({"vehicle_id": ["known", "new"], "range_km": [80.0, 120.0],
                           "vehicle": ["bmw-i3-120ah", "generic-compact-ev"]})
    history = {"known": [synthesize_measurements(truth, "wltc_3b", seed=1)]}
    table = evopt.predict_demand(demand, history=history, station_trips=STATION_TRIPS)
    assert list(table.vehicle_id) == ["known", "new"]
    assert list(table.source) == ["history", "station_trips"]


def test_bad_demand_input_is_named():
    with pytest.raises(evopt.InputError, match="duplicate vehicle_id 'a'"):
        evopt.predict_demand(pd.DataFrame({"vehicle_id": ["a", "a"], "range_km": [1.0, 2.0]}), kwh_per_km=0.1)
    with pytest.raises(evopt.InputError, match="range_km of vehicle 'b' is -5"):
        evopt.predict_demand(pd.DataFrame({"vehicle_id": ["a", "b"], "range_km": [1.0, -5.0]}), kwh_per_km=0.1)
    with pytest.raises(evopt.InputError, match="vehicle 'ev0': no history and no station_trips"):
        evopt.predict_demand(100.0)
    with pytest.raises(evopt.InputError, match="history given for vehicles \\['x'\\]"):
        evopt.predict_demand(100.0, history={"x": []}, kwh_per_km=0.1)
    with pytest.raises(evopt.InputError, match="method must be one of"):
        evopt.predict_demand(100.0, kwh_per_km=0.1, method="mean")


def test_history_prediction_is_unbiased_to_well_under_one_percent():
    # kWh/km of the estimated vehicle on the estimated speed trace, against the true car on the true
    # trip, over 8 seeds at logger noise: measured mean +0.05 % (standard error of the mean 0.12 %).
    # Simulating the raw GPS trace instead gave +0.52 % here (+1.1 % with the parameters known: its
    # noise adds acceleration work); the 0.3 % bound sees that.
    truth = evopt.load_vehicle("bmw-i3-120ah").replace(sigma=1.10, f_rc=0.010)
    true_rate = evopt.consumption_kwh_per_km(truth, ["wltc_3b"])
    errors = []
    for seed in range(8):
        m = synthesize_measurements(truth, "wltc_3b", seed=seed)
        out = evopt.predict_demand(100.0, truth.replace(sigma=1.05), history=[m])
        errors.append(out.kwh_per_km.iloc[0] / true_rate - 1)
    assert abs(np.mean(errors)) < 0.003, errors
    assert np.std(errors) < 0.005, errors
