"""Scenario files (issue 13): evopt example writes one, evopt schedule runs it, errors name the key."""

import json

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
