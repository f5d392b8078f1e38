"""The live station (issue 21): state kept in SQLite, re-planned on events, equal to the offline engine.

References: closed forms of one car under a flat price (it charges at full power from arrival until
served), the offline engine :func:`evopt.schedule_day` run on the same real ACN day with the same
information (the live station must deliver the same energy at the same cost, target 0.5 %), and
an uninterrupted run (a station restarted from its SQLite file must continue it exactly).
"""

import sqlite3

import numpy as np
import pandas as pd
import pytest

from evopt.errors import InputError
from evopt.service.live import LiveConfig, LiveStation
from evopt.service.replay import DayReplay, replay_day
from evopt.service.store import MemoryStore, SQLiteStore
from live_helpers import offline_engine, stated_day

ZONE = "America/Los_Angeles"
DAY = pd.Timestamp("2021-07-22", tz=ZONE)


def at(hhmm: str) -> str:
    return (DAY + pd.Timedelta(hours=int(hhmm[:2]), minutes=int(hhmm[3:]))).isoformat()


def small_station(store=None, capacity_kw=100.0, price=0.2) -> LiveStation:
    live = LiveStation(store)
    live.configure({"station": {"slots": 4, "slot_kw": 7.0, "capacity_kw": capacity_kw}, "zone": ZONE,
                    "resolution": "5min", "restart": "30min", "tariff": [[0, 24, price]]})
    return live


def test_the_sqlite_store_is_wal_and_keeps_everything_across_a_reopen(tmp_path):
    path = tmp_path / "state.sqlite"
    s = SQLiteStore(path)
    seqs = [s.append("meter", f"t{i}", {"session_id": "a", "delivered_kwh": i * 0.5}) for i in range(5)]
    s.save_plan({"w0": 3, "ev_kw": [[1.0, 2.5]]})
    s.set_config({"zone": ZONE})
    s.close()
    again = SQLiteStore(path)
    assert seqs == [1, 2, 3, 4, 5]
    assert [e["payload"]["delivered_kwh"] for e in again.events()] == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert [e["seq"] for e in again.events(since=3)] == [4, 5]
    assert again.latest_plan() == {"w0": 3, "ev_kw": [[1.0, 2.5]]}
    assert again.get_config() == {"zone": ZONE}
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_one_car_under_a_flat_price_charges_at_full_power_until_served():
    live = small_station()
    out = live.handle("session_start", {"session_id": "a", "time": at("08:00"), "departure": at("12:00"),
                                        "energy_kwh": 7.0, "max_kw": 7.0})
    assert out["replanned"] == "arrival" and out["setpoints_kw"] == {"a": pytest.approx(7.0, abs=1e-6)}
    plan = live.plan_table()
    # closed form: 7 kWh at 7 kW is the first hour, 12 five-minute steps, then nothing
    assert plan.power_kw.to_numpy()[:12] == pytest.approx(np.full(12, 7.0), abs=1e-6)
    assert plan.power_kw.sum() * 5 / 60 == pytest.approx(7.0, abs=1e-6)
    assert plan.time.iloc[0] == pd.Timestamp(at("08:00"))


def test_every_time_is_read_in_the_station_zone():
    a, b = small_station(), small_station()
    a.handle("session_start", {"session_id": "x", "time": "2021-07-22 08:00", "departure": "2021-07-22 12:00",
                               "energy_kwh": 5.0})
    b.handle("session_start", {"session_id": "x", "time": "2021-07-22T15:00:00Z",
                               "departure": "2021-07-22T19:00:00+00:00", "energy_kwh": 5.0})
    assert a.sessions["x"].arrival == b.sessions["x"].arrival == pd.Timestamp(at("08:00"))
    assert a.sessions["x"].stated_departure == b.sessions["x"].stated_departure == pd.Timestamp(at("12:00"))
    assert a.plan["periods"] == b.plan["periods"]


def test_the_station_replans_when_the_offline_engine_would():
    live = small_station()
    live.handle("session_start", {"session_id": "a", "time": at("08:00"), "departure": at("09:00"),
                                  "energy_kwh": 3.0, "max_kw": 7.0})
    live.handle("session_start", {"session_id": "b", "time": at("08:00"), "departure": at("12:00"),
                                  "energy_kwh": 20.0, "max_kw": 7.0})
    assert live.handle("tick", {"time": at("08:05")})["replanned"] is None
    # the car is full while the plan still gives it power
    live.handle("meter", {"session_id": "a", "time": at("08:10"), "delivered_kwh": 1.0})
    out = live.handle("charging_state", {"session_id": "a", "time": at("08:10"), "state": "SuspendedEV"})
    assert out["replanned"] == "full car offered power" and out["setpoints_kw"]["a"] == 0.0
    # the regular restart
    assert live.handle("tick", {"time": at("08:30")})["replanned"] == "restart"
    for hhmm in ("09:00", "09:30", "10:00", "10:30", "11:00"):
        assert live.handle("tick", {"time": at(hhmm)})["replanned"] == "restart"
    # b has drawn the 20 kWh its driver stated and still draws: it needs more
    out = live.handle("meter", {"session_id": "b", "time": at("11:10"), "delivered_kwh": 20.0})
    assert out["replanned"] == "reached the plan's energy"
    # a car still there at its stated departure
    live.handle("session_start", {"session_id": "c", "time": at("11:15"), "departure": at("11:25"),
                                  "energy_kwh": 10.0, "max_kw": 7.0})
    assert live.handle("tick", {"time": at("11:20")})["replanned"] is None
    assert live.handle("tick", {"time": at("11:25")})["replanned"] == "outstays"
    # ... then expected another hour (overstay), it leaves before that: gone from the next step
    assert live.handle("session_stop", {"session_id": "c", "time": at("11:27")})["replanned"] is None
    assert "c" in live.setpoints()  # its last, partial step
    assert live.handle("tick", {"time": at("11:30")})["replanned"] in ("left early", "restart")
    assert "c" not in live.setpoints()


@pytest.fixture(scope="module")
def acn_day():
    station, known, series = stated_day()
    return station, known, series, offline_engine(station, known, series)


def live_for(station, store=None):
    live = LiveStation(store)
    live.configure(LiveConfig(station=station, zone=ZONE, resolution="5min", restart="30min"))
    return live


def test_a_real_acn_day_through_the_live_station_is_the_offline_engines_day(acn_day):
    station, known, series, ref = acn_day
    live = live_for(station)
    out = replay_day(live.handle_many, station, known, series, resolution="5min")
    ref_kwh, ref_cost = float(ref.vehicles.delivered_kwh.sum()), float(ref.costs["ev"])
    # the target: within 0.5 % (the two differ only where an LP has several optima)
    assert out.delivered_kwh == pytest.approx(ref_kwh, rel=5e-3)
    assert out.cost == pytest.approx(ref_cost, rel=5e-3)
    assert len(ref.solves) - 3 <= live.replans <= len(ref.solves) + 3
    # the live station's own account (from the meter values) is the cars'
    assert live.delivered_kwh() == pytest.approx(out.delivered_kwh, abs=1e-6)


def test_a_station_restarted_from_its_file_gives_back_its_plan_and_the_same_day(acn_day, tmp_path):
    station, known, series, _ = acn_day
    whole = replay_day(live_for(station).handle_many, station, known, series, resolution="5min")
    path = tmp_path / "state.sqlite"
    live = live_for(station, SQLiteStore(path))
    rp = DayReplay(live.handle_many, station, known, series, resolution="5min")
    rp.run(130)
    plan, table, seq = live.plan, live.sessions_table(), live.last_seq
    live.store.close()
    back = LiveStation(SQLiteStore(path))
    assert back.plan == plan and back.last_seq == seq
    pd.testing.assert_frame_equal(back.sessions_table(), table)
    rp.send = back.handle_many
    out = rp.run()
    assert out.delivered_kwh == pytest.approx(whole.delivered_kwh, abs=1e-9)
    assert out.cost == pytest.approx(whole.cost, abs=1e-9)


@pytest.mark.parametrize("kind, body, match", [
    ("meter", {"session_id": "nope", "time": at("08:00"), "delivered_kwh": 1.0}, "session 'nope' has not started"),
    ("session_start", {"session_id": "a", "time": "yesterday-ish"}, "session_start: time: 'yesterday-ish' is not a time"),
    ("session_start", {"session_id": "a", "time": at("08:00"), "departure": at("07:00")}, "departure .* is not after"),
    ("session_start", {"session_id": "a", "time": at("08:00"), "energy_kwh": -3}, "energy_kwh = -3"),
    ("warp", {}, "event kind 'warp'"),
    ("meter", {"time": at("08:00"), "delivered_kwh": 1.0}, "meter: 'session_id' is required"),
])
def test_bad_events_are_named(kind, body, match):
    live = small_station()
    with pytest.raises(InputError, match=match):
        live.handle(kind, body)
    assert live.store.events() == []  # nothing logged


def test_a_station_not_set_up_says_so():
    with pytest.raises(InputError, match="not set up"):
        LiveStation(MemoryStore()).handle("tick", {"time": at("08:00")})
    with pytest.raises(InputError, match="zone = 'Mars/Olympus' is not an IANA time zone"):
        LiveStation().configure({"station": {"slots": 1, "slot_kw": 7.0}, "zone": "Mars/Olympus"})


def test_a_retried_start_is_taken_once_and_a_clash_is_refused():
    live = small_station()
    body = {"session_id": "a", "time": at("08:00"), "departure": at("12:00"), "energy_kwh": 7.0}
    first = live.handle("session_start", body)
    again = live.handle("session_start", body)
    assert again["duplicate"] and again["seq"] == first["seq"] and len(live.store.events()) == 1
    with pytest.raises(InputError, match="session 'a' has already started"):
        live.handle("session_start", {**body, "energy_kwh": 9.0})


def test_a_session_carried_past_midnight_keeps_what_it_got(tmp_path):
    live = small_station(capacity_kw=7.0)
    live.handle("session_start", {"session_id": "n", "time": at("23:00"), "departure": "2021-07-23T06:00:00",
                                  "energy_kwh": 14.0, "max_kw": 7.0})
    out = live.handle("meter", {"session_id": "n", "time": "2021-07-23T00:00:00", "delivered_kwh": 7.0})
    assert out["replanned"] == "new day"
    # 7 kWh still owed, at 7 kW: one more hour at full power (flat price)
    plan = live.plan_table()
    assert plan.power_kw.sum() * 5 / 60 == pytest.approx(7.0, abs=1e-6)
    assert plan.time.iloc[0] == pd.Timestamp("2021-07-23T00:00:00", tz=ZONE)


def test_a_session_that_states_nothing_is_planned_on_the_bundled_prior(tmp_path):
    from evopt.station.real_days import bundled_sessions

    path = tmp_path / "state.sqlite"
    live = small_station(SQLiteStore(path), price=0.2)
    start = {"session_id": "a", "time": at("08:00")}
    live.handle("session_start", start)
    guess = live.sessions["a"].predicted
    assert guess["basis"].startswith("the bundled prior, pooled across ACN")
    # reference: the prior pools the AC sessions arriving near 08:00 of both logs, so its median lies
    # between each log's own median of them (within the sampling of Dundee's log)
    medians = []
    for name in ("acn", "dundee"):
        v = bundled_sessions(name).vehicles
        clock = v.arrival.dt.hour + v.arrival.dt.minute / 60
        near = v[(v.max_kw <= 22) & ((clock - 8).abs() <= 1.5)]
        medians.append(near.energy_kwh.median())
    assert 0.9 * min(medians) <= guess["energy_kwh"] <= 1.1 * max(medians)
    assert guess["energy_low_kwh"] <= guess["energy_kwh"] <= guess["energy_high_kwh"]
    assert pd.Timestamp(guess["departure_early"]) <= pd.Timestamp(guess["departure"]) <= pd.Timestamp(guess["departure_late"])
    # closed form at a flat price: full power (7 kW) from arrival until the predicted energy
    plan = live.plan_table()
    assert plan.power_kw.sum() * 5 / 60 == pytest.approx(guess["energy_kwh"], abs=1e-6)
    assert plan.power_kw.iloc[0] == pytest.approx(7.0, abs=1e-6)
    # a retried start is the same event; the prediction is logged, so a restart plans on the same one
    assert live.handle("session_start", start)["duplicate"]
    live.store.close()
    again = LiveStation(SQLiteStore(path))
    assert again.sessions["a"].predicted == guess and again.plan["periods"] == live.plan["periods"]


def test_a_station_with_a_history_predicts_from_its_own_sessions():
    live = LiveStation()
    live.configure({"station": {"slots": 4, "slot_kw": 7.0, "capacity_kw": 100.0}, "zone": ZONE,
                    "resolution": "5min", "own_sessions": 12, "tariff": [[0, 24, 0.2]]})
    # 12 past days, one commuter each: 08:00 to 10:00, 5 kWh
    for d in range(12, 0, -1):
        t0 = DAY - pd.Timedelta(days=d) + pd.Timedelta("8h")
        sid = f"past-{d}"
        live.handle("session_start", {"session_id": sid, "time": t0.isoformat(), "departure":
                                      (t0 + pd.Timedelta("2h")).isoformat(), "energy_kwh": 5.0}, replan=False)
        live.handle("meter", {"session_id": sid, "time": (t0 + pd.Timedelta("1h")).isoformat(),
                              "delivered_kwh": 5.0}, replan=False)
        live.handle("session_stop", {"session_id": sid, "time": (t0 + pd.Timedelta("2h")).isoformat()}, replan=False)
    live.handle("session_start", {"session_id": "new", "time": at("08:00")})
    guess = live.sessions["new"].predicted
    assert guess["basis"].startswith("this station's 12 ended sessions")
    # closed form: every past session the same, so the median is it
    assert guess["energy_kwh"] == pytest.approx(5.0, abs=1e-9)
    assert pd.Timestamp(guess["departure"]) == pd.Timestamp(at("10:00"))
    assert live.plan_table().power_kw.sum() * 5 / 60 == pytest.approx(5.0, abs=1e-6)
    # a driver's stated energy wins over the prediction; the departure stays predicted
    live.handle("session_start", {"session_id": "said", "time": at("08:30"), "energy_kwh": 2.0})
    s = live.sessions["said"]
    assert "energy_kwh" in s.predicted and s.stated_energy_kwh == 2.0
    assert live.plan_table().query("session_id == 'said'").power_kw.sum() * 5 / 60 == pytest.approx(2.0, abs=1e-6)


def test_a_live_tariff_is_checked_as_scenario_files_and_the_service_check_it():
    from evopt.service.live import LiveStation

    live = LiveStation()
    base = {"station": {"slots": 2, "slot_kw": 7.0, "capacity_kw": 10.0}, "zone": "America/Los_Angeles"}
    from evopt import InputError

    with pytest.raises(InputError, match=r"live station setup: tariff: rows \[0, 12\] and \[10, 24\] overlap"):
        live.configure({**base, "tariff": [[0, 12, 0.2], [10, 24, 0.3]]})
    with pytest.raises(InputError, match=r"tariff row 0 .*price True is not a finite number"):
        live.configure({**base, "tariff": [[0, 24, True]]})
