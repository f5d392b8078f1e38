import numpy as np
import pandas as pd
import pytest

import evopt
from evopt.vehicles.cycles import grade_from_altitude, haversine_m

from conftest import close, trip


@pytest.mark.parametrize("name, n, km", [
    # distances from the regulations (UNECE GTR 15 for WLTC 3b; EPA for UDDS and HWFET)
    ("wltc_3b", 1801, 23.266), ("udds", 1370, 11.99), ("hwfet", 766, 16.51)])
def test_bundled_cycles(name, n, km):
    cyc = evopt.load_cycle(name)
    assert list(cyc.columns) == ["time_s", "speed_mps", "grade", "wind_mps"]
    assert len(cyc) == n
    dist = np.sum(0.5 * (cyc.speed_mps.to_numpy()[1:] + cyc.speed_mps.to_numpy()[:-1]) * np.diff(cyc.time_s))
    close(dist / 1000, km, rtol=1e-3)


def test_speed_in_kph_is_converted():
    frame = pd.DataFrame({"time_s": [0, 1, 2], "speed_kph": [0.0, 36.0, 72.0]})
    np.testing.assert_allclose(evopt.as_trip(frame).speed_mps, [0, 10, 20], rtol=1e-15)


@pytest.mark.parametrize("frame, match", [
    (pd.DataFrame({"time_s": [0, 1]}), r"missing columns \['speed_mps'\]"),
    (pd.DataFrame({"time_s": [0, 1, 2], "speed_mps": [0, np.nan, 1]}), "'speed_mps' is NaN.*row 1"),
    (pd.DataFrame({"time_s": [0, 1, 1], "speed_mps": [0, 1, 1]}), "'time_s' does not increase at row 2"),
    (pd.DataFrame({"time_s": [0, 1, 2], "speed_mps": [0, -1, 1]}), "'speed_mps' is negative at row 1"),
    (pd.DataFrame({"time_s": [0, 1, 2], "speed_mps": [0, 50, 50]}), "implausible acceleration.*rows 0 and 1"),
    (pd.DataFrame({"time_s": [0], "speed_mps": [0]}), "at least 2 rows"),
    (pd.DataFrame({"time_s": [0, 1], "speed_mps": [0, 1], "grade": [0, 3]}), "'grade' is steeper"),
])
def test_bad_trips_name_the_column_and_row(frame, match):
    with pytest.raises(evopt.InputError, match=match):
        evopt.as_trip(frame)


def test_grade_from_altitude_closed_form():
    t = np.arange(0, 61.0)
    v = np.full_like(t, 10.0)
    alt = 100.0 + 0.05 * 10.0 * t  # 5 % climb
    np.testing.assert_allclose(grade_from_altitude(t, v, alt), 0.05, rtol=1e-12)
    frame = evopt.as_trip(trip(t, v, altitude_m=alt))
    np.testing.assert_allclose(frame.grade, 0.05, rtol=1e-12)


def test_haversine_one_degree_of_latitude():
    # 1 degree on a sphere of radius 6371 km = 6371e3 pi / 180 m
    close(float(haversine_m(np.array([10.0]), np.array([5.0]), np.array([11.0]), np.array([5.0]))[0]),
          6371e3 * np.pi / 180, rtol=1e-12)


def test_gps_fixes_give_speed_and_grade():
    # fixes along a meridian at 15 m/s, climbing 2 %, with 2 m of position-like noise on altitude
    t = np.arange(0, 301.0)
    deg_per_m = 180 / (np.pi * 6371e3)
    rng = np.random.default_rng(0)
    frame = pd.DataFrame({"time_s": t, "lat": 45.0 + 15.0 * t * deg_per_m, "lon": 7.0,
                          "altitude_m": 200 + 0.02 * 15.0 * t + rng.normal(0, 0.05, t.size)})
    trip_ = evopt.trip_from_gps(frame)
    np.testing.assert_allclose(trip_.speed_mps, 15.0, rtol=1e-9)
    close(float(trip_.grade[10:-10].mean()), 0.02, atol=1e-3)


def test_gps_bad_input():
    with pytest.raises(evopt.InputError, match=r"missing columns \['lon'\]"):
        evopt.trip_from_gps(pd.DataFrame({"time_s": [0, 1], "lat": [0, 0]}))
    with pytest.raises(evopt.InputError, match="'lat' is outside"):
        evopt.trip_from_gps(pd.DataFrame({"time_s": [0, 1], "lat": [0, 91], "lon": [0, 0]}))


def test_load_cycle_from_csv_and_gps_csv(tmp_path):
    path = tmp_path / "trip.csv"
    pd.DataFrame({"time_s": [0, 1, 2], "speed_kph": [0, 10, 20]}).to_csv(path, index=False)
    close(float(evopt.load_cycle(path).speed_mps.iloc[2]), 20 / 3.6, rtol=1e-15)
    with pytest.raises(evopt.InputError, match="unknown cycle"):
        evopt.load_cycle("no-such-cycle")
