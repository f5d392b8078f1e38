"""Station operations on real sessions (issue 12): readers, partial steps, time zones, carry-over,
port groups, true reasons, sound rolling policies, export.

References: hand-written session files with one known defect per row, the closed form of what a
stay can deliver (max_kw x dwell), the calendar (23- and 25-hour DST days), re-solves with the
blamed constraint relaxed, the offline optimum (a lower bound on any online cost) and the idle
storage (what a storage must never do worse than).
"""

import gzip
import json

import numpy as np
import pandas as pd
import pytest

import evopt
from evopt.io import read_acn, read_dundee
from evopt.station import MPC, PortGroup, Station, Storage, prepare_day, schedule_day, uncontrolled_day

T0 = pd.Timestamp("2025-01-31 09:00")


def flat_series(start=T0, hours=6, price=None, freq="5min"):
    idx = pd.date_range(start, periods=int(hours * 60 / pd.Timedelta(freq).seconds * 60), freq=freq)
    p = np.full(len(idx), 0.2) if price is None else price(idx)
    return pd.DataFrame({"price_per_kwh": p, "load_kw": 0.0, "pv_kw": 0.0}, index=idx)


# Readers -----------------------------------------------------------------------------------------
def gmt(t):
    return pd.Timestamp(t, tz="UTC").strftime("%a, %d %b %Y %H:%M:%S GMT")


def acn_record(sid, arr, dep, kwh, space="CA-1", inputs=None):
    return {"sessionID": sid, "connectionTime": gmt(arr) if arr else None, "disconnectTime": gmt(dep) if dep else None,
            "doneChargingTime": None, "kWhDelivered": kwh, "spaceID": space, "timezone": "America/Los_Angeles",
            "userInputs": inputs}


def test_acn_reader_keeps_or_reports_every_row(tmp_path):
    inp = lambda kwh, dep, at: {"kWhRequested": kwh, "requestedDeparture": gmt(dep), "modifiedAt": gmt(at)}
    recs = [
        acn_record("ok", "2021-05-03 15:00", "2021-05-03 23:00", 10.0,
                   inputs=[inp(20.0, "2021-05-03 22:00", "2021-05-03 15:00"), inp(12.0, "2021-05-03 21:00", "2021-05-03 15:05")]),
        acn_record("ok", "2021-05-03 15:00", "2021-05-03 16:00", 1.0),                          # duplicate id
        acn_record("nodep", "2021-05-03 15:00", None, 1.0),
        acn_record("backwards", "2021-05-03 15:00", "2021-05-03 14:00", 1.0),
        acn_record("negative", "2021-05-03 15:00", "2021-05-03 16:00", -1.0),
        acn_record("dc", "2021-05-03 16:00", "2021-05-03 16:30", 20.0, space="DC-9"),           # 40 kW: a DC space
        acn_record("absurd", "2021-05-03 17:00", "2021-05-03 17:01", 30.0, space="DC-9"),       # 1800 kW
        acn_record("plain", "2021-05-03 15:30", "2021-05-03 18:00", 5.0),                       # no inputs
        "not a record",
    ]
    path = tmp_path / "acn.json.gz"
    path.write_bytes(gzip.compress(json.dumps({"_items": recs}).encode()))
    log = read_acn(path)
    refused = dict(zip(log.refused.row, log.refused.reason))
    assert sorted(refused) == [1, 2, 3, 4, 6, 8]
    assert "duplicate sessionID" in refused[1] and "no disconnectTime" in refused[2]
    assert "not after" in refused[3] and "-1" in refused[4] and "1800 kW" in refused[6]
    # every row is in the table or refused, none twice
    assert sorted(list(log.vehicles.row) + list(refused)) == list(range(len(recs)))
    v = log.vehicles.set_index("vehicle_id")
    assert str(v.arrival["ok"].tz) == "America/Los_Angeles" and v.arrival["ok"].hour == 8  # 15:00 GMT = 08:00 PDT
    assert v.requested_kwh["ok"] == 12.0  # the latest revision counts
    assert v.label["ok"] and v.deadline["ok"] == pd.Timestamp("2021-05-03 21:00", tz="UTC")
    assert not v.label["plain"] and v.port["dc"] == "dc" and v.port["plain"] == "l2"
    with pytest.raises(evopt.InputError, match="not ACN-Data JSON"):
        (tmp_path / "bad.json").write_text("{")
        read_acn(tmp_path / "bad.json")


def test_requested_energies_are_numbers_a_port_can_take_and_bad_optional_times_are_left_out(tmp_path):
    # --energy requested: a driver's kWhRequested that is not a number in [0, 200] kWh is refused; one
    # beyond what the port delivers in the stay keeps the port's power (it did not happen: the
    # schedule says what it could not serve); a bad requestedDeparture is left out, the row kept
    inp = lambda kwh, dep="2021-05-03 20:00": [{"kWhRequested": kwh, "requestedDeparture": dep if dep is None else
                                                (gmt(dep) if dep[0].isdigit() else dep), "modifiedAt": gmt("2021-05-03 15:00")}]
    recs = [acn_record("neg", "2021-05-03 15:00", "2021-05-03 23:00", 5.0, inputs=inp(-30)),
            acn_record("huge", "2021-05-03 15:00", "2021-05-03 23:00", 5.0, inputs=inp(1e9)),
            acn_record("flag", "2021-05-03 15:00", "2021-05-03 23:00", 5.0, inputs=inp(True)),
            acn_record("much", "2021-05-03 15:00", "2021-05-03 17:00", 5.0, inputs=inp(100.0)),
            acn_record("baddep", "2021-05-03 15:00", "2021-05-03 23:00", 5.0, inputs=inp(8.0, "tomorrow-ish")),
            acn_record("fine", "2021-05-03 15:00", "2021-05-03 23:00", 5.0, inputs=inp(8.0))]
    path = tmp_path / "acn.json"
    path.write_text(json.dumps(recs))
    log = read_acn(path, energy="requested")
    refused = dict(zip(log.refused.vehicle_id, log.refused.reason))
    assert sorted(refused) == ["flag", "huge", "neg"], refused
    assert all("kWhRequested" in refused[k] for k in refused)
    v = log.vehicles.set_index("vehicle_id")
    assert sorted(v.index) == ["baddep", "fine", "much"]
    assert v.max_kw["much"] == v.max_kw["fine"] and v.energy_kwh["much"] == 100.0  # an L2 port stays an L2 port
    assert pd.isna(v.requested_departure["baddep"]) and v.energy_kwh["baddep"] == 8.0
    notes = log.report[log.report.vehicle_id == "baddep"]
    assert list(notes.action) == ["kept, changed"] and "requestedDeparture 'tomorrow-ish'" in notes.reason.iat[0]
    # every row is in the table or refused, none twice
    assert sorted(list(v.row) + [r for r, a in zip(log.report.row, log.report.action) if a == "refused"]) == list(range(6))


def test_bundled_acn_sessions_all_accounted_for():
    from evopt.station.real_days import bundled_sessions

    log = bundled_sessions("acn")
    assert len(log.vehicles) + len(log.refused) == 1221  # the file's sessions (data/charging/SOURCES.md)
    assert set(log.vehicles.port) == {"dc", "l2"}
    assert (log.vehicles.departure > log.vehicles.arrival).all()


DUNDEE_HEADER = "Charging event,CP ID,Connector,Start Date,Start Time,End Date,End Time,Total kWh,Cost,Site,Group,Model\n"


def test_dundee_reader_keeps_or_reports_every_row(tmp_path):
    rows = [
        "1,500,1,24/03/2018,10:00,24/03/2018,10:30,15.0,0,Hub,G,APT 50kW Raption",       # ok, rapid
        "2,500,1,24/03/2018,10:20,24/03/2018,10:50,10.0,0,Hub,G,APT 50kW Raption",       # overlaps 1
        "3,500,2,24/03/2018,11:00,,,,0,Hub,G,APT Triple Rapid Charger",                   # no end
        "4,501,1,24/03/2018,12:00,24/03/2018,13:00,-3,0,Hub,G,APT 7kW Dual Outlet",        # negative
        "5,501,2,24/03/2018,12:00,24/03/2018,14:00,1430,0,Hub,G,APT 7kW Dual Outlet",      # absurd
        "6,501,1,25/03/2018,01:30,25/03/2018,03:00,5,0,Hub,G,APT 7kW Dual Outlet",         # 01:30 does not exist (BST)
        "7,502,1,26/03/2018,09:00,26/03/2018,08:00,5,0,Hub,G,APT 7kW Dual Outlet",         # end before start
        "8,502,2,26/03/2018,09:00,26/03/2018,10:00,30,0,Hub,G,APT 7kW Dual Outlet",        # 30 kWh in 1 h at 7 kW
        "9,503,1,26/03/2018,09:00,26/03/2018,10:00,5,0,Other,G,APT 7kW Dual Outlet",       # another site
    ]
    path = tmp_path / "dundee.csv"
    path.write_text(DUNDEE_HEADER + "\n".join(rows) + "\n")
    log = read_dundee(path, site="Hub")
    rep = log.report.set_index("vehicle_id")
    assert list(log.vehicles.vehicle_id) == ["1", "6"]
    assert "overlaps event 1" in rep.reason["2"] and "missing" in rep.reason["3"] and "negative" in rep.reason["4"]
    assert "more than a session" in rep.reason["5"] and "not after" in rep.reason["7"]
    assert "7 kW charger" in rep.reason["8"] and rep.action["9"] == "not selected"
    v = log.vehicles.set_index("vehicle_id")
    # 01:30 on the spring-forward night is read as 02:00 BST = 01:00 UTC; 03:00 BST = 02:00 UTC
    assert v.arrival["6"] == pd.Timestamp("2018-03-25 01:00", tz="UTC")
    assert v.port["1"] == "rapid" and v.max_kw["1"] == 50.0 and v.port["6"] == "ac7"
    assert len(log.vehicles) + len(log.report) == len(rows)


# Partial steps: a coarse grid loses no energy -------------------------------------------------
def test_a_15_minute_grid_delivers_what_the_stays_hold():
    rng = np.random.default_rng(1)
    n = 40
    arrival = T0 + pd.to_timedelta(rng.integers(0, 240, n), "min") + pd.to_timedelta(rng.integers(0, 60, n), "s")
    dwell = pd.to_timedelta(rng.integers(4, 90, n), "min")
    vehicles = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(n)], "arrival": arrival,
                             "departure": arrival + dwell, "energy_kwh": rng.uniform(0.5, 9.0, n)})
    station = Station(slots=n, slot_kw=7.0)
    series = flat_series(hours=6)
    # closed form: each stay holds max_kw x dwell; nothing binds but that
    holds = np.minimum(vehicles.energy_kwh, 7.0 * dwell / pd.Timedelta(hours=1))
    for res in ("1min", "15min"):
        unc = uncontrolled_day(station, vehicles, series, resolution=res)
        off = schedule_day(station, vehicles, series, resolution=res, policy="offline")
        for r in (unc, off):
            np.testing.assert_allclose(r.vehicles.delivered_kwh, holds, atol=1e-6)
            assert (r.vehicles.status != "rejected").all()


# Time zones ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("date, hours", [("2021-03-14", 23), ("2021-11-07", 25), ("2021-07-01", 24)])
def test_dst_days_have_their_hours_of_steps(date, hours):
    start = pd.Timestamp(date, tz="America/Los_Angeles")
    series = flat_series(start, hours=30)
    vehicles = pd.DataFrame({"vehicle_id": ["a"], "arrival": [start + pd.Timedelta("1h")],
                             "departure": [start + pd.Timedelta("3h")], "energy_kwh": [5.0]})
    day = prepare_day(Station(slots=1, slot_kw=7.0), vehicles, series, start=start,
                      end=start + pd.DateOffset(days=1), resolution="15min")
    assert day.steps == hours * 4
    naive = vehicles.assign(arrival=vehicles.arrival.dt.tz_localize(None))
    with pytest.raises(evopt.InputError, match="time zone"):
        prepare_day(Station(slots=1, slot_kw=7.0), naive, series)


# Multi-day: carry-over keeps a vehicle's state ---------------------------------------------------
def test_a_vehicle_carried_over_midnight_keeps_its_state():
    night = lambda idx: np.where((idx.hour >= 23) | (idx.hour < 6), 0.1, 0.4)
    d1 = pd.Timestamp("2025-02-01 00:00")
    series = flat_series(d1, hours=48, price=night)
    vehicles = pd.DataFrame({"vehicle_id": ["night", "day1"],
                             "arrival": [d1 + pd.Timedelta("20h"), d1 + pd.Timedelta("9h")],
                             "departure": [d1 + pd.Timedelta("32h"), d1 + pd.Timedelta("12h")],
                             "energy_kwh": [30.0, 5.0]})
    station = Station(slots=2, slot_kw=7.0)
    both = schedule_day(station, vehicles, series, policy="offline", end=d1 + pd.Timedelta("48h"))
    first = schedule_day(station, vehicles, series, policy="offline", end=d1 + pd.Timedelta("24h"), past_end="carry")
    row = first.vehicles.set_index("vehicle_id").loc["night"]
    assert row.status == "carried over" and row.shortfall_kwh == 0.0
    # before midnight it takes only what the 6 h after it (at 7 kW: 42 kWh) cannot: nothing at 0.4 $/kWh
    assert row.delivered_kwh == pytest.approx(0.0, abs=1e-6) and row.carried_kwh == pytest.approx(30.0)
    nxt = first.carry_over()
    second = schedule_day(station, nxt, series, policy="offline", start=d1 + pd.Timedelta("24h"),
                          end=d1 + pd.Timedelta("48h"), before_start="carry")
    assert second.vehicles.delivered_kwh.sum() == pytest.approx(30.0, abs=1e-6)
    # the chained days cost what the two-day optimum costs (here nothing forces them apart)
    assert first.costs["ev"] + second.costs["ev"] == pytest.approx(both.costs["ev"], rel=1e-9)
    with pytest.raises(evopt.InputError, match="before_start='carry'"):
        schedule_day(station, nxt, series, start=d1 + pd.Timedelta("24h"))


# Port groups -------------------------------------------------------------------------------------
def test_port_groups_limit_power_and_slots_by_kind():
    station = Station(ports=(PortGroup("l2", 2, 6.6), PortGroup("dc", 1, 50.0)), capacity_kw=100.0)
    t = T0 + pd.Timedelta("10min")
    vehicles = pd.DataFrame({"vehicle_id": ["a", "b", "c", "fast"], "arrival": [t, t, t + pd.Timedelta("1min"), t],
                             "departure": [t + pd.Timedelta("2h")] * 4, "energy_kwh": [5.0, 5.0, 5.0, 40.0],
                             "port": ["l2", "l2", "l2", "dc"], "max_kw": [np.nan, 3.0, np.nan, 150.0]})
    res = schedule_day(station, vehicles, flat_series(), policy="offline")
    v = res.vehicles.set_index("vehicle_id")
    assert v.status["c"] == "rejected" and "no free l2 port" in v.reason["c"]
    assert res.ev_power["a"].max() <= 6.6 + 1e-9 and res.ev_power["b"].max() <= 3.0 + 1e-9
    assert res.ev_power["fast"].max() == pytest.approx(50.0)  # the port's 50 kW, not the car's 150
    assert v.delivered_kwh["fast"] == pytest.approx(40.0)
    with pytest.raises(evopt.InputError, match="port 'ac' of vehicle 'a'"):
        schedule_day(station, vehicles.assign(port=["ac", "l2", "l2", "dc"]), flat_series())


# True reasons ------------------------------------------------------------------------------------
def test_each_reason_names_the_constraint_that_binds():
    rng = np.random.default_rng(5)
    n = 30
    arrival = T0 + pd.to_timedelta(rng.integers(0, 180, n), "min")
    vehicles = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(n)], "arrival": arrival,
                             "departure": arrival + pd.to_timedelta(rng.integers(20, 120, n), "min"),
                             "energy_kwh": rng.uniform(1.0, 14.0, n)})
    tight = Station(slots=n, slot_kw=7.0, capacity_kw=35.0)
    res = schedule_day(tight, vehicles, flat_series(), policy="offline")
    relaxed = schedule_day(Station(slots=n, slot_kw=7.0, capacity_kw=10 * 35.0), vehicles, flat_series(),
                           policy="offline")
    v, r = res.vehicles, relaxed.vehicles
    dwell_h = (vehicles.departure - vehicles.arrival) / pd.Timedelta(hours=1)
    own = v.reason.str.startswith("dwell x power")
    cap = v.reason.str.startswith("station capacity")
    assert own.any() and cap.any()
    # a vehicle short by its own dwell x power stays short by exactly that without the capacity
    np.testing.assert_allclose(r.shortfall_kwh[own], (vehicles.energy_kwh - 7.0 * dwell_h)[own], atol=1e-6)
    # with the capacity relaxed, no vehicle is short beyond its own limit: the capacity was the cause
    np.testing.assert_allclose(r.shortfall_kwh, np.clip(vehicles.energy_kwh - 7.0 * dwell_h, 0, None), atol=1e-6)
    assert (r.shortfall_kwh[cap] < v.shortfall_kwh[cap] - 1e-6).all()


# Sound rolling policies --------------------------------------------------------------------------
def random_fleet(seed, n=60, hours=8, storage=False, capacity_kw=90.0):
    rng = np.random.default_rng(seed)
    arrival = T0 + pd.to_timedelta(rng.integers(0, (hours - 2) * 60, n), "min")
    departure = np.minimum(arrival + pd.to_timedelta(rng.integers(30, 300, n), "min"), T0 + pd.Timedelta(hours=hours))
    vehicles = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(n)], "arrival": arrival, "departure": departure,
                             "energy_kwh": rng.uniform(2.0, 20.0, n)})
    peak = lambda idx: np.where((idx.hour >= 12) & (idx.hour < 15), 0.45, 0.15) + rng.uniform(0, 0.02, len(idx))
    series = flat_series(hours=hours, price=peak)
    st = Storage(60.0, 20.0, charge_efficiency=0.95, discharge_efficiency=0.95) if storage else None
    return Station(slots=n, slot_kw=7.0, capacity_kw=capacity_kw, storage=st), vehicles, series


@pytest.mark.parametrize("seed, capacity_kw", [(s, c) for s in range(4) for c in (90.0, 60.0)])
def test_mpc_against_offline_and_uncontrolled_on_random_fleets(seed, capacity_kw):
    # 60 vehicles asking 660 kWh over 8 h of a 90 kW station (92 % of what it can deliver) or of a
    # 60 kW one (137 %), with a 3x peak price: the default rolling policy, which does not know the
    # arrivals, against the offline optimum, which does. Measured: 98.8-100 % of the offline
    # energy at <= 1.006 x its cost per kWh; the real-day bar is 99 % and 1.05 x.
    station, vehicles, series = random_fleet(seed, capacity_kw=capacity_kw)
    off = schedule_day(station, vehicles, series, policy="offline")
    mpc = schedule_day(station, vehicles, series)
    unc = uncontrolled_day(station, vehicles, series)
    e = {k: r.vehicles.delivered_kwh.sum() for k, r in (("off", off), ("mpc", mpc), ("unc", unc))}
    assert e["mpc"] >= 0.985 * e["off"]
    assert mpc.costs["ev"] / e["mpc"] <= 1.05 * off.costs["ev"] / e["off"]
    assert e["mpc"] >= e["unc"] - 1e-6 or mpc.costs["ev"] <= unc.costs["ev"] + 1e-6
    # the offline optimum is a lower bound on the cost of any schedule delivering as much
    if e["mpc"] >= e["off"] - 1e-6:
        assert mpc.cost >= off.cost - 1e-6


@pytest.mark.parametrize("seed", range(4))
def test_the_rolling_storage_never_loses_money(seed):
    # lossy storage (0.95 each way) ending where it started: whatever it buys it must sell dearer
    # (its own energy bill, price x its power, is <= 0: an idle storage's is 0)
    station, vehicles, series = random_fleet(seed, storage=True)
    res = schedule_day(station, vehicles, series)
    assert res.costs["ess"] <= 1e-6
    assert res.power.ess_energy_kwh.iloc[-1] >= station.storage.final_kwh - 1e-6
    # and the fleet is served as well as without it
    idle = Station(slots=station.slots, slot_kw=7.0, capacity_kw=station.capacity_kw)
    without = schedule_day(idle, vehicles, series)
    assert res.vehicles.delivered_kwh.sum() >= without.vehicles.delivered_kwh.sum() * (1 - 1e-3)


def test_a_deadline_beyond_the_window_is_a_target_not_an_infeasible_lp():
    t = T0 + pd.Timedelta("5min")
    vehicles = pd.DataFrame({"vehicle_id": ["a", "b"], "arrival": [t, t], "departure": [t + pd.Timedelta("5h")] * 2,
                             "energy_kwh": [20.0, 5.0], "label": [True, False],
                             "deadline": [t + pd.Timedelta("4h"), pd.NaT]})
    res = schedule_day(Station(slots=2, slot_kw=7.0), vehicles, flat_series(hours=6),
                       policy=MPC(horizon="1h", restart="30min"))
    v = res.vehicles.set_index("vehicle_id")
    assert v.status["a"] == "served" and v.late_kwh["a"] == 0.0


def test_waiting_for_a_restart_is_gone_by_default():
    # a rapid hub: 20-minute stays; admission on arrival serves them, waiting for a 30-minute restart does not
    t = [T0 + pd.Timedelta(minutes=m) for m in (3, 11, 17, 26, 41)]
    vehicles = pd.DataFrame({"vehicle_id": list("abcde"), "arrival": t, "departure": [x + pd.Timedelta("20min") for x in t],
                             "energy_kwh": 10.0})
    station = Station(slots=5, slot_kw=50.0)
    now = schedule_day(station, vehicles, flat_series(hours=2))
    wait = schedule_day(station, vehicles, flat_series(hours=2), policy=MPC(admit="restart"))
    assert now.vehicles.delivered_kwh.sum() == pytest.approx(50.0)
    assert wait.vehicles.delivered_kwh.sum() < 40.0
    assert wait.vehicles.reason.str.startswith("waited for the next restart").any()


# Export ------------------------------------------------------------------------------------------
def test_export_csv_and_parquet_round_trip(tmp_path):
    station, vehicles, series = random_fleet(0, n=8)
    res = schedule_day(station, vehicles, series, policy="offline")
    for fmt in ("csv", "parquet"):
        paths = res.export(tmp_path / fmt, fmt=fmt)
        read = pd.read_csv if fmt == "csv" else pd.read_parquet
        long = read(paths[2])
        assert long.power_kw.sum() * station_dt(series) == pytest.approx(res.vehicles.delivered_kwh.sum())
        assert len(read(paths[0])) == len(vehicles)


def station_dt(series):
    return 1 / 60  # the default one-minute grid [h]


# CLI -----------------------------------------------------------------------------------------------
def test_cli_sessions_reads_the_bundled_logs(capsys, tmp_path):
    from importlib import resources

    from evopt.cli import main

    data = resources.files("evopt").joinpath("data", "charging")
    acn = str(data / "acn_site0002_2021-05_2021-07_sessions.json.gz")
    assert main(["sessions", acn, "--format", "acn", "--json", "--out", str(tmp_path / "v.csv")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["command"] == "sessions" and set(out) == {"command", "version", "result", "notes"}
    summary = out["result"]["summary"]
    assert summary["rows"] == 1221 and summary["kept"] + summary["refused"] == 1221
    table = pd.read_csv(tmp_path / "v.csv")
    assert len(table) == summary["kept"]
    # the table is the schedule command's input
    assert {"vehicle_id", "arrival", "departure", "energy_kwh", "max_kw", "port"} <= set(table.columns)
    rc = main(["sessions", str(data / "dundee_cp-data-mar-may-2018.csv.gz"), "--format", "acn"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "not ACN-Data JSON" in err[0]


def _flat_day(seed, n=40, cap=35.0):
    rng = np.random.default_rng(seed)
    t0 = pd.Timestamp("2025-03-03 06:00")
    idx = pd.date_range(t0, periods=16 * 12, freq="5min")
    series = pd.DataFrame({"price_per_kwh": 0.2, "load_kw": 0.0, "pv_kw": 0.0}, index=idx)
    arrive = t0 + pd.to_timedelta(rng.integers(0, 12 * 60, n), "min")
    depart = np.minimum(arrive + pd.to_timedelta(rng.integers(60, 8 * 60, n), "min"), idx[-1] + pd.Timedelta("5min"))
    hours = (depart - arrive).total_seconds() / 3600
    vehicles = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(n)], "arrival": arrive, "departure": depart,
                             "energy_kwh": np.minimum(rng.uniform(5, 40, n), 7.0 * hours * 0.95), "max_kw": 7.0})
    return evopt.Station(slots=n, slot_kw=7.0, capacity_kw=cap), vehicles, series


@pytest.mark.parametrize("shape", ["flat", "falling"])
def test_energy_first_does_not_depend_on_the_price_shape(shape):
    # issue 20's defect: at a flat or falling price the rolling window deferred energy past its end at no
    # cost and lost it to later arrivals (measured before the fix on seeds 0-9: 0.953-1.000 of the offline
    # energy, median 0.975, flat or falling, against 1.000 with a 0.001 $/kWh ramp; after it, flat 1.000 on
    # every seed, falling 0.9935-1.000: a falling price is worth deferring for, within the hedge's weight).
    # The reference is the offline optimum of the same day
    ratios = []
    for seed in range(10 if shape == "flat" else 4):
        station, vehicles, series = _flat_day(seed)
        if shape == "falling":
            series["price_per_kwh"] = 0.3 - 0.1 * np.linspace(0, 1, len(series))
        kw = dict(resolution="5min", past_end="cut", progress=False)
        off = evopt.schedule_day(station, vehicles, series, policy="offline", **kw)
        mpc = evopt.schedule_day(station, vehicles, series, policy="mpc", **kw)
        ratios.append(mpc.vehicles.delivered_kwh.sum() / off.vehicles.delivered_kwh.sum())
    assert min(ratios) >= (0.999 if shape == "flat" else 0.99), ratios


def test_a_dundee_log_with_every_row_refused_is_an_empty_log(tmp_path):
    from evopt.io.sessions import read_dundee

    head = "Charging event,CP ID,Connector,Start Date,Start Time,End Date,End Time,Total kWh,Cost,Site,Group,Model"
    rows = [f'{7312556 + k},50230,2,05/06/2018,11:1{k},,,,,"Marchbanks, Dundee",CPS,APT 7kW Dual Outlet' for k in range(3)]
    path = tmp_path / "dundee.csv"
    path.write_text("\n".join([head] + rows) + "\n")
    log = read_dundee(path)
    assert len(log.vehicles) == 0 and list(log.refused.row) == [0, 1, 2]
    assert all("is missing or not dd/mm/yyyy HH:MM" in r for r in log.refused.reason)
    assert log.summary()["rows"] == 3


def test_the_autumn_clock_change_is_read_as_the_first_occurrence(tmp_path):
    # UK, 28 October 2018: 01:30 happens twice (BST, then GMT); the reader takes the first, 00:30 UTC
    from evopt.io.sessions import read_dundee

    head = "Charging event,CP ID,Connector,Start Date,Start Time,End Date,End Time,Total kWh,Cost,Site,Group,Model"
    row = '9000001,50230,2,28/10/2018,01:30,28/10/2018,03:00,5.0,,"Marchbanks, Dundee",CPS,APT 7kW Dual Outlet'
    path = tmp_path / "dundee.csv"
    path.write_text(head + "\n" + row + "\n")
    v = read_dundee(path).vehicles
    assert v.arrival.iat[0].tz_convert("UTC") == pd.Timestamp("2018-10-28 00:30", tz="UTC")
    assert v.departure.iat[0].tz_convert("UTC") == pd.Timestamp("2018-10-28 03:00", tz="UTC")
