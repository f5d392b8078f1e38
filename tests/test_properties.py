"""Property tests (hypothesis): the schedule's and the queue's invariants over random fleets.

Each example is a random fleet on a random station: arrivals and departures anywhere in the hour (not on
the step grid), demands from nothing to more than the stay can hold, a capacity from a fraction of one
charger to all of them. The invariants are the ones every operator relies on, checked from the
results alone: every vehicle in comes out once, served, partly served or rejected with a reason; no
power outside a vehicle's stay or above its charger; the station never above its capacity; delivered
plus shortfall is the demand; and the offline optimum delivers what an independent LP
(tests/direct_lp.py) says is the most energy possible.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evopt.station.model import Station, prepare_day
from evopt.station.queue import run_queue
from evopt.station.schedule import schedule_day

from direct_lp import solve_direct

T0 = pd.Timestamp("2025-03-03 08:00")
HOUR_S = 3600
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@st.composite
def fleets(draw, max_vehicles: int = 8):
    """A station and a fleet: vehicle stays in [T0, T0 + 1 h], any second, demands 0-15 kWh."""
    n = draw(st.integers(1, max_vehicles))
    rows = []
    for i in range(n):
        a = draw(st.integers(0, HOUR_S - 60))
        d = draw(st.integers(a + 30, HOUR_S))
        rows.append({"vehicle_id": f"v{i}", "arrival": T0 + pd.Timedelta(seconds=a),
                     "departure": T0 + pd.Timedelta(seconds=d),
                     "energy_kwh": draw(st.sampled_from([0.0, 0.5, 2.0, 5.0, 15.0]))})
    slot_kw = draw(st.sampled_from([3.7, 7.0, 11.0]))
    capacity = draw(st.sampled_from([0.5, 1.0, 2.0, 8.0])) * slot_kw
    station = Station(slots=n, slot_kw=slot_kw, capacity_kw=capacity)
    prices = draw(st.lists(st.floats(0.01, 0.5), min_size=12, max_size=12))
    series = pd.DataFrame({"price_per_kwh": prices, "load_kw": 0.0, "pv_kw": 0.0},
                          index=pd.date_range(T0, periods=12, freq="5min"))
    return station, pd.DataFrame(rows), series


def _every_vehicle_out(v: pd.DataFrame, fleet: pd.DataFrame) -> None:
    assert sorted(v.vehicle_id) == sorted(fleet.vehicle_id)
    assert set(v.status) <= {"served", "partly served", "rejected"}
    assert (v.reason[v.status != "served"].str.len() > 0).all()
    np.testing.assert_allclose(v.delivered_kwh + v.shortfall_kwh, v.energy_kwh, atol=1e-6)
    assert (v.delivered_kwh >= -1e-9).all() and (v.shortfall_kwh >= -1e-9).all()


@SETTINGS
@given(fleets())
def test_schedule_invariants_and_most_energy(case):
    station, fleet, series = case
    res = schedule_day(station, fleet, series, policy="single", progress=False)
    _every_vehicle_out(res.vehicles, fleet)
    ev = res.ev_power
    step = ev.index[1] - ev.index[0] if len(ev.index) > 1 else pd.Timedelta("1min")
    start = ev.index.to_numpy()[:, None]
    stays = fleet.set_index("vehicle_id").loc[ev.columns]
    # a step with power overlaps the stay (a step the vehicle shares is limited to its share of it)
    share = ((np.minimum(start + step.to_timedelta64(), stays.departure.to_numpy()[None, :])
              - np.maximum(start, stays.arrival.to_numpy()[None, :])) / step.to_timedelta64()).clip(0, 1)
    p = ev.to_numpy()
    assert np.all(p >= -1e-7)
    assert np.all(p <= station.slot_kw * share + 1e-6)
    assert np.all(p.sum(axis=1) <= station.capacity_kw + 1e-6)
    dt_h = step / pd.Timedelta("1h")
    np.testing.assert_allclose(p.sum(axis=0) * dt_h, res.vehicles.set_index("vehicle_id").loc[ev.columns,
                                                                                                "delivered_kwh"],
                               atol=1e-6)
    ref = solve_direct(prepare_day(station, fleet, series), v2g=False, details=True)
    assert res.summary["energy_delivered_kwh"] == pytest.approx(ref["delivered_kwh"], abs=1e-5)


@SETTINGS
@given(fleets(max_vehicles=12), st.sampled_from(["energy", "fifo", "deadline"]), st.sampled_from([0.0, 0.05]))
def test_queue_invariants(case, order, aging):
    station, fleet, _ = case
    res = run_queue(station, fleet, order=order, aging=aging, keep_power=True)
    v = res.vehicles
    _every_vehicle_out(v, fleet)
    p, s = res.power.to_numpy(), res.states.to_numpy()
    assert np.all(p.sum(axis=1) <= station.capacity_kw + 1e-9)
    assert np.all(p <= station.slot_kw + 1e-9) and np.all(p >= 0)
    assert np.all(p[s == 1] == 0)                       # a queued vehicle gets nothing
    start = res.power.index.to_numpy()[:, None]
    step = (res.power.index[1] - res.power.index[0]).to_timedelta64() if len(res.power) > 1 else np.timedelta64(60, "s")
    stays = v.set_index("vehicle_id").loc[res.power.columns]
    outside = (start + step <= stays.arrival.to_numpy()[None, :]) | (start >= stays.departure.to_numpy()[None, :])
    assert not np.any(p[outside] > 0)                   # no power outside the stay
    dt_h = step / np.timedelta64(3600, "s")
    np.testing.assert_allclose(p.sum(axis=0) * dt_h, stays.delivered_kwh, atol=1e-9)
