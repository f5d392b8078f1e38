"""Scenario files (issue 13): evopt example writes one, evopt schedule runs it, errors name the key."""

import json

import numpy as np
import pandas as pd
import pytest

import evopt
from evopt.cli import main
from evopt.station.real_days import PGE_EV_SUMMER, tou_series
from evopt.station.scenario_file import load_scenario, run_scenario, write_example


def test_example_runs_and_equals_the_same_day_through_the_api(tmp_path, capsys):
    assert main(["example", str(tmp_path / "demo")]) == 0
    capsys.readouterr()
    scenario = tmp_path / "demo" / "scenario.toml"
    assert main(["schedule", str(scenario), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["command"] == "schedule"
    cost = out["result"]["summary"]["cost"]
    # the same day built by hand from the example's files and the API
    spec = load_scenario(scenario)
    vehicles = pd.read_csv(tmp_path / "demo" / "vehicles.csv")
    start, end = spec.start, spec.end
    series = tou_series(start, end, tariff=PGE_EV_SUMMER, resolution="5min")
    load = pd.read_csv(tmp_path / "demo" / "load.csv", parse_dates=["time"])
    hourly = load.set_index(pd.DatetimeIndex(pd.to_datetime(load.time, utc=True)).tz_convert(start.tz)).load_kw
    series["load_kw"] = hourly.reindex(series.index, method="ffill").to_numpy()
    res = evopt.schedule_day(spec.station, vehicles, series, resolution="5min", start=start, end=end, past_end="cut")
    assert cost == pytest.approx(res.cost, rel=1e-9)
    assert out["result"]["summary"]["vehicles"] == len(vehicles)


@pytest.mark.parametrize("change, message", [
    (lambda t: t.replace("capacity_kw = 40.0", "capacity_kw = 40.0\nslotz = 3"), r"\[station\]: unknown key\(s\) \['slotz'\]"),
    (lambda t: t.replace('start = "', 'begin = "'), r"\[day\]: unknown key\(s\) \['begin'\]"),
    (lambda t: t.replace("tou = [", "tou = [[25, 3, 0.1], "), r"\[tariff\] tou does not cover|\[tariff\]"),
    (lambda t: t.replace('file = "load.csv"', 'file = "nowhere.csv"'), r"\[load\] file = 'nowhere.csv'"),
    (lambda t: t.replace('name = "mpc"', 'name = "mpc"\nhorizn = "1h"'), r"\[policy\]: unknown key\(s\) \['horizn'\]"),
    (lambda t: t + "\n[extra]\n", r"unknown key\(s\) \['extra'\]"),
    (lambda t: t.replace("[tariff]", "[tariff]\nfile = 'prices.csv'"), r"\[tariff\]: give exactly one"),
    # a flag is true or false, not a word that reads as true
    (lambda t: t.replace('name = "mpc"', 'name = "mpc"\nv2g = "no"'), r"\[policy\] v2g = 'no' must be true or false"),
    # a bool is not a price; each hour has one price; the rows cover the day
    (lambda t: t.replace("[0, 7, 0.36874]", "[0, 7, true]"), r"tou row 0 .*price True is not a finite number"),
    (lambda t: t.replace("[0, 7, 0.36874]", "[0, 8, 0.36874]"), r"tou: rows \[0, 8\] and \[7, 14\] overlap"),
    (lambda t: t.replace("[0, 7, 0.36874]", "[0, 6, 0.36874]"), r"tou: no price from hour 6 to 7"),
    (lambda t: t.replace('resolution = "5min"', 'resolution = "abc"'), r"\[day\] resolution = 'abc' is not a duration"),
    (lambda t: t.replace('resolution = "5min"', 'resolution = "0min"'), r"\[day\] resolution = '0min' must be a positive"),
    # a storage or port key that evopt does not know: the allowed ones listed, as [station] does
    (lambda t: t.replace("[tariff]", "[station.storage]\ncapacity_kwh = 100\n\n[tariff]", 1),
     r"\[station.storage\]: unknown key\(s\) \['capacity_kwh'\]; allowed \['charge_efficiency', .*'energy_kwh'"),
])
def test_scenario_errors_name_the_key(tmp_path, capsys, change, message):
    write_example(tmp_path)
    path = tmp_path / "scenario.toml"
    path.write_text(change(path.read_text()))
    rc = main(["schedule", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert __import__("re").search(message, err[0]), err[0]


def test_run_scenario_refuses_an_override_it_does_not_know(tmp_path):
    # policy="uncontrolled" (the policy is name=...) was silently ignored and ran MPC
    from evopt.station.scenario_file import run_scenario, write_example

    scenario = write_example(tmp_path)[0]
    with pytest.raises(evopt.InputError, match=r"unknown override\(s\) \['policy'\].*name="):
        run_scenario(scenario, policy="uncontrolled")
    base = run_scenario(scenario, name="uncontrolled")
    assert base.policy == "uncontrolled"


def test_every_entry_runs_a_day_the_same_way(tmp_path, capsys, monkeypatch):
    # one station day written as a scenario file and as evopt schedule's two CSVs: the same result,
    # to the digit; and the service's /schedule runs its day through the same run_scenario
    idx = pd.date_range("2025-03-03 08:00", periods=24, freq="30min")
    series = pd.DataFrame({"price_per_kwh": np.where(idx.hour < 12, 0.12, 0.30), "load_kw": 5.0, "pv_kw": 0.0},
                          index=idx.rename("time"))
    vehicles = pd.DataFrame({"vehicle_id": ["a", "b", "c"],
                             "arrival": ["2025-03-03 08:10", "2025-03-03 09:00", "2025-03-03 13:20"],
                             "departure": ["2025-03-03 12:00", "2025-03-03 17:00", "2025-03-03 19:30"],
                             "energy_kwh": [12.0, 30.0, 9.0]})
    vehicles.to_csv(tmp_path / "vehicles.csv", index=False)
    series.to_csv(tmp_path / "series.csv")
    (tmp_path / "scenario.toml").write_text(
        '[day]\nstart = "2025-03-03 08:00"\nend = "2025-03-03 20:00"\nresolution = "5min"\n'
        '[station]\nslots = 3\nslot_kw = 7.0\ncapacity_kw = 4.0\n'
        '[tariff]\nfile = "series.csv"\n[fleet]\nfile = "vehicles.csv"\n[policy]\nname = "mpc"\n')
    results = []
    for argv in (["schedule", str(tmp_path / "scenario.toml"), "--json"],
                 ["schedule", str(tmp_path / "vehicles.csv"), str(tmp_path / "series.csv"), "--slots", "3",
                  "--slot-kw", "7", "--capacity-kw", "4", "--resolution", "5min", "--json"]):
        assert main(argv) == 0
        results.append(json.loads(capsys.readouterr().out)["result"])
    a, b = (r["summary"] for r in results)
    assert a["cost"] == b["cost"] and a["energy_delivered_kwh"] == b["energy_delivered_kwh"]
    assert a["shortfall_kwh"] > 1.0  # the capacity binds: the policy's choices matter
    from evopt.station import scenario_file

    calls = []
    real = scenario_file.run_scenario
    monkeypatch.setattr(scenario_file, "run_scenario", lambda spec, **kw: calls.append(spec) or real(spec, **kw))
    from fastapi.testclient import TestClient

    from evopt.service.app import create_app

    body = {"station": {"slots": 3, "slot_kw": 7.0, "capacity_kw": 4.0}, "resolution": "5min",
            "start": "2025-03-03T08:00:00Z", "end": "2025-03-03T20:00:00Z", "zone": "UTC",
            "prices": [{"time": t.isoformat() + "Z", "price_per_kwh": float(p), "load_kw": 5.0}
                       for t, p in series.price_per_kwh.items()],
            "vehicles": [{"vehicle_id": r.vehicle_id, "arrival": r.arrival.replace(" ", "T") + ":00Z",
                          "departure": r.departure.replace(" ", "T") + ":00Z", "energy_kwh": r.energy_kwh}
                         for r in vehicles.itertuples()]}
    r = TestClient(create_app()).post("/schedule", json=body)
    assert r.status_code == 200, r.text
    assert len(calls) == 1
    assert r.json()["summary"]["cost"] == pytest.approx(a["cost"], rel=1e-9)
