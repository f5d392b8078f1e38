"""The rule-based charging queue (issue 6): a hand-worked history, invariants, aging, a second implementation."""

import numpy as np
import pandas as pd
import pytest

import evopt
from evopt.station.queue import run_queue

from reference_queue import reference_queue

T0 = pd.Timestamp("2025-01-31 09:00")
H = pd.Timedelta("1h")


def hand_case():
    return pd.DataFrame({"vehicle_id": ["A", "B", "C"], "arrival": [T0, T0, T0 + H], "departure": [T0 + 5 * H] * 3,
                         "energy_kwh": [7.0, 14.0, 7.0], "max_kw": 7.0})


def test_hand_worked_history_without_aging():
    # P_CS = 7 kW, hourly steps. t0: A (7 kWh) before B (14) by energy; t1: A done, C (7) before B (14);
    # t2-t3: B. Queue lengths 1, 1, 0, 0; B waits 120 min.
    r = run_queue(7.0, hand_case(), aging=0.0, resolution="1h")
    assert r.steps.queue_length.tolist()[:4] == [1, 1, 0, 0]
    v = r.vehicles.set_index("vehicle_id")
    assert v.start.tolist() == [T0, T0 + 2 * H, T0 + H]
    assert v.finish.tolist() == [T0 + H, T0 + 4 * H, T0 + 2 * H]
    assert v.waiting_min.tolist() == [0.0, 120.0, 0.0]


def test_hand_worked_history_with_aging():
    # aging 10 kWh per hour waited: at t1 B's key is 14 - 10 = 4 < C's 7, so B goes first
    r = run_queue(7.0, hand_case(), aging=10 / 60, resolution="1h")
    assert r.steps.queue_length.tolist()[:4] == [1, 1, 1, 0]
    v = r.vehicles.set_index("vehicle_id")
    assert v.start.tolist() == [T0, T0 + H, T0 + 3 * H]
    assert v.waiting_min.tolist() == [0.0, 60.0, 120.0]


@pytest.fixture(scope="module")
def day():
    return evopt.thesis_day()


@pytest.mark.parametrize("order, backfill", [("energy", False), ("fifo", False), ("deadline", True)])
def test_invariants_on_the_thesis_day(day, order, backfill):
    station = evopt.Station(slots=600, slot_kw=7.0, capacity_kw=700.0)
    r = run_queue(station, day.vehicles, order=order, backfill=backfill, keep_power=True)
    p, s = r.power.to_numpy(), r.states.to_numpy()
    assert np.all(p.sum(axis=1) <= 700.0 + 1e-9)                       # never above P_CS
    assert np.all((s == 2) == (p > 0))                                  # charging <=> power
    assert np.all(p[s == 1] == 0)                                       # a queued vehicle gets nothing
    np.testing.assert_array_equal((s == 1).sum(axis=1), r.steps.queue_length)
    v = r.vehicles
    np.testing.assert_allclose(p.sum(axis=0) / 60.0, v.delivered_kwh, atol=1e-9)   # energy conservation
    np.testing.assert_allclose(v.delivered_kwh + v.shortfall_kwh, v.energy_kwh, atol=1e-9)
    assert r.summary["max_queue"] > 0 and r.summary["energy_owed_kwh"] > 0         # the queue binds
    # no power outside the stay: a step [t, t + 1 min) with power lies inside [arrival, departure)
    t = r.power.index.to_numpy()[:, None]
    arrival = v.set_index("vehicle_id").loc[r.power.columns, "arrival"].to_numpy()[None, :]
    departure = v.set_index("vehicle_id").loc[r.power.columns, "departure"].to_numpy()[None, :]
    outside = (t < arrival) | (t + np.timedelta64(60, "s") > departure)
    assert not np.any(p[outside] > 0)
    # and the departures bind: some cars leave short while still charging or queued
    assert (v.shortfall_kwh > 1e-9).sum() > 10
    if order == "fifo" and not backfill:
        # nobody starts while an earlier arrival is queued
        arrival = v.arrival.to_numpy()
        for k in np.flatnonzero(r.steps.queue_length.to_numpy()):
            starting = (s[k] == 2) & ((s[k - 1] != 2) if k else True)
            if starting.any() and (s[k] == 1).any():
                assert arrival[starting].max() <= arrival[s[k] == 1].min()


def test_a_second_implementation_agrees_vehicle_by_vehicle(day):
    sub = day.vehicles.iloc[::3].reset_index(drop=True)
    t_start = sub.arrival.min().floor("1min")
    rows = [{"id": r.vehicle_id, "first": int(np.ceil((r.arrival - t_start) / pd.Timedelta("1min") - 1e-9)),
             "last": int(np.floor((r.departure - t_start) / pd.Timedelta("1min") + 1e-9)),
             "energy_kwh": r.energy_kwh, "max_kw": 7.0} for r in sub.itertuples()]
    steps = max(r["last"] for r in rows)
    for aging in (0.0, 0.05):
        ours = run_queue(300.0, sub.assign(max_kw=7.0), aging=aging, start=t_start)
        ref, history = reference_queue(rows, 300.0, 1 / 60, steps, aging=aging)
        assert ours.steps.queue_length.tolist()[:steps] == [h[0] for h in history]
        v = ours.vehicles.set_index("vehicle_id")
        for vid, x in ref.items():
            assert v.loc[vid, "waiting_min"] == pytest.approx(x["waited"], abs=1e-9), vid
            assert v.loc[vid, "delivered_kwh"] == pytest.approx(x["delivered"], abs=1e-9), vid
            start = t_start + pd.Timedelta(minutes=x["start"]) if x["start"] is not None else pd.NaT
            assert (pd.isna(v.loc[vid, "start"]) and pd.isna(start)) or v.loc[vid, "start"] == start, vid


def test_aging_keeps_a_large_demand_from_starving():
    # a 30 kWh vehicle among a stream of 0.5 kWh vehicles, one every 3 minutes for 4 hours; P_CS fits one
    # vehicle and a small one takes 5 minutes: the queue never empties while the stream lasts
    n = 80
    small = pd.DataFrame({"vehicle_id": [f"s{i:03d}" for i in range(n)],
                          "arrival": T0 + pd.to_timedelta(3 * np.arange(n), "min"),
                          "departure": T0 + pd.Timedelta("10h"), "energy_kwh": 0.5, "max_kw": 7.0})
    big = pd.DataFrame({"vehicle_id": ["big"], "arrival": [T0], "departure": [T0 + pd.Timedelta("10h")],
                        "energy_kwh": [30.0], "max_kw": [7.0]})
    vehicles = pd.concat([big, small], ignore_index=True)
    starved = run_queue(7.0, vehicles, aging=0.0).vehicles.set_index("vehicle_id")
    aging = 0.5  # kWh per minute waited
    r = run_queue(7.0, vehicles, aging=aging).vehicles.set_index("vehicle_id")
    # the promise: once the big one has waited 30 / 0.5 = 60 minutes, no later arrival overtakes it
    bound = T0 + pd.Timedelta(minutes=30.0 / aging)
    later = r[(r.arrival > bound) & (r.index != "big")]
    assert (later.start.isna() | (later.start >= r.loc["big", "start"])).all()
    # without aging it waits for the whole stream (every small vehicle goes first)
    assert (starved.drop("big").start < starved.loc["big", "start"]).all()
    assert r.loc["big", "start"] < starved.loc["big", "start"] - pd.Timedelta("2h")
    assert r.loc["big", "status"] == "served"


def test_beside_the_lp_the_queue_decides_where_capacity_drops(day):
    small = evopt.thesis_day(vehicles=200)
    station = evopt.Station(slots=600, slot_kw=7.0, capacity_kw=600.0, storage=small.station.storage)
    plan = evopt.schedule_day(station, small.vehicles, small.series, policy="single")
    # the afternoon's PV falls short: 200 kW less station capacity from 15:00 to 17:00
    cap = pd.Series(600.0, index=plan.power.index)
    cap[(cap.index >= "2025-01-31 15:00") & (cap.index < "2025-01-31 17:00")] = 400.0
    r = run_queue(station, small.vehicles, schedule=plan.ev_power, capacity_kw=cap, keep_power=True)
    assert np.all(r.power.sum(axis=1).to_numpy() <= r.steps.capacity_kw.to_numpy() + 1e-9)
    assert r.steps.capacity_kw.min() == 400.0
    # no vehicle gets more than the plan gave it, and together they lose at most what the cut removed
    np.testing.assert_array_less(r.vehicles.delivered_kwh.to_numpy(), plan.vehicles.delivered_kwh.to_numpy() + 1e-6)
    assert plan.vehicles.delivered_kwh.sum() - r.vehicles.delivered_kwh.sum() <= 200.0 * 2 + 1e-6
    assert len(r.vehicles) == len(small.vehicles)


def test_bad_input_is_named():
    v = hand_case()
    with pytest.raises(evopt.InputError, match="duplicate vehicle_id 'A'"):
        run_queue(7.0, v.assign(vehicle_id=["A", "A", "C"]))
    with pytest.raises(evopt.InputError, match="departure .* is not after arrival .* for vehicle 'B'"):
        run_queue(7.0, v.assign(departure=[T0 + H, T0, T0 + 2 * H]))
    with pytest.raises(evopt.InputError, match="energy_kwh of vehicle 'C' is -1.0"):
        run_queue(7.0, v.assign(energy_kwh=[1.0, 1.0, -1.0]))
    with pytest.raises(evopt.InputError, match="order must be one of"):
        run_queue(7.0, v, order="random")
    big = run_queue(5.0, v, resolution="1h")
    assert "ask more than P_CS alone" in big.notes[0] and big.summary["peak_power_kw"] <= 5.0


def test_a_gap_in_the_capacity_is_refused_where_it_is():
    v = hand_case()
    cap = pd.Series([7.0, np.nan, 7.0], index=[T0, T0 + H, T0 + 2 * H])
    with pytest.raises(evopt.InputError, match=r"capacity_kw is NaN at 2025-01-31 10:00:00: not a number >= 0"):
        run_queue(7.0, v, capacity_kw=cap, resolution="1h")


def test_beside_a_schedule_a_short_vehicle_gets_the_schedules_reason():
    # hand-worked: the schedule plans A 3.5 kW for one hour (3.5 of its 7 kWh), C 7 kWh, B nothing
    v = hand_case()
    times = pd.date_range(T0, periods=5, freq="1h")
    sched = pd.DataFrame({"A": [3.5, 0, 0, 0, 0], "C": [0, 7.0, 0, 0, 0]}, index=times)
    out = run_queue(21.0, v, schedule=sched, resolution="1h", start=T0, end=T0 + 5 * H).vehicles.set_index("vehicle_id")
    assert out.delivered_kwh.to_dict() == {"A": 3.5, "B": 0.0, "C": 7.0}
    assert out.reason["A"] == "the schedule planned 3.500 of its 7.000 kWh"
    assert out.reason["B"] == "not in the schedule" and out.status["C"] == "served"


def test_a_stay_inside_one_step_is_rejected_not_an_error():
    # found by the property test: every car plugged in for less than the day's one step (08:58:01 to
    # 08:58:50 on a one-minute grid) was an "arrival outside the day" error instead of a rejection
    fleet = pd.DataFrame({"vehicle_id": ["v0", "v1"], "arrival": pd.to_datetime(["2025-03-03 08:58:01"] * 2),
                          "departure": pd.to_datetime(["2025-03-03 08:58:50", "2025-03-03 08:58:31"]),
                          "energy_kwh": [2.0, 0.0]})
    r = run_queue(evopt.Station(slots=2, slot_kw=7.0, capacity_kw=7.0), fleet)
    assert r.vehicles.status.tolist() == ["rejected", "rejected"]
    assert (r.vehicles.reason == "plugged in for less than one step").all()
    assert r.vehicles.shortfall_kwh.tolist() == [2.0, 0.0]
