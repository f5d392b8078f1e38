import json

import matplotlib

matplotlib.use("Agg")

import pandas as pd
import pytest
from pathlib import Path

import evopt
from evopt.cli import main

from conftest import close


def envelope(text: str):
    """The result of a --json output, after checking its envelope (strict JSON, one shape)."""
    data = json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(AssertionError(f"non-strict JSON {c}")))
    assert set(data) == {"command", "version", "result", "notes"}, sorted(data)
    assert data["version"] == evopt.__version__ and isinstance(data["notes"], list)
    return data["result"]


def test_simulate_json_and_steps_csv(capsys, tmp_path):
    out = tmp_path / "steps.csv"
    png = tmp_path / "fig.png"
    assert main(["simulate", "bmw-i3-120ah", "wltc_3b", "--json", "--out", str(out), "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000
    totals = envelope(capsys.readouterr().out)
    close(totals["distance_km"], 23.266, rtol=1e-4)
    steps = pd.read_csv(out)
    assert len(steps) == 1801
    close(float((steps.battery_power_w * steps.dt_s).sum()) / 3.6e6, totals["energy_kwh"], rtol=1e-9)


def test_validate_json(capsys):
    assert main(["validate", "--json"]) == 0
    data = envelope(capsys.readouterr().out)
    rows = {r["vehicle"]: r for r in data["table_3_2"]}
    assert set(rows) == {"bmw-i3-120ah", "renault-zoe-ze50-r135", "nissan-leaf-40kwh", "peugeot-e208",
                         "tesla-model3-lr-awd"}
    for row in rows.values():
        close(row["computed_kwh"], row["kwh_per_km"] * row["wltp_range_km"], rtol=1e-12)
        close(row["difference_pct"], (row["computed_kwh"] / row["battery_usable_kwh"] - 1) * 100, rtol=1e-9)
    assert {r["cycle"] for r in data["cycles"]} == {"udds", "hwfet"}


def test_validate_table_prints(capsys):
    assert main(["validate"]) == 0
    text = capsys.readouterr().out
    assert "Table 3.2" in text and "tesla-model3-lr-awd" in text
    # each known miss of a printed table is explained under it, with the band the zoo holds it in
    import tomllib

    root = Path(__file__).resolve().parents[1] / "problems"
    for prefix in ("table_3_2_", "epa_dyno_", "epa_population_"):
        for folder in sorted(root.glob(f"{prefix}*")):
            ref = tomllib.loads((folder / "reference.toml").read_text())
            misses = [c for c in ref["check"] if c.get("expect") == "miss"]
            if misses:
                c = misses[0]
                band = f"{c['metric']} in [{float(c['band'][0]):g}, {float(c['band'][1]):g}]"
                assert f"known miss {folder.name} ({band}" in " ".join(text.split()), folder.name


def test_errors_are_one_line_and_exit_2(capsys):
    assert main(["simulate", "no-such-car"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("evopt: error: unknown vehicle 'no-such-car'") and "Traceback" not in err


def test_zoo_list_and_run(capsys):
    assert main(["zoo", "list"]) == 0
    assert "drivetrain_cruise_80kph" in capsys.readouterr().out
    assert main(["zoo", "run", "drivetrain_cruise_80kph", "--json"]) == 0
    data = envelope(capsys.readouterr().out)
    assert data["failed"] == [] and data["results"][0]["status"] == "pass"


def test_synthesize_estimate_and_predict(capsys, tmp_path):
    trip = tmp_path / "trip.csv"
    assert main(["synthesize", "bmw-i3-120ah", "wltc_3b", "--seed", "1", "--out", str(trip), "--gross-error"]) == 0
    capsys.readouterr()
    assert main(["estimate", str(trip), "--vehicle", "bmw-i3-120ah", "--json"]) == 0
    out = envelope(capsys.readouterr().out)
    par = out["parameters"]
    assert par["stage"] == "A" and par["status"] == "optimal" and out["states"]["converged"]
    # the bundled i3 (sigma 1.05, the shared f_rc): inside the 95 % intervals; the gross error removed
    for name, truth in (("sigma", 1.05), ("f_rc", evopt.SHARED_DEFAULTS["f_rc"]), ("f_aero", 1.2 * 0.29 * 2.38)):
        lo, hi = par["ci"][name]
        assert lo <= truth <= hi, name
    assert len(par["removed"]) == 1 and par["removed"][0]["start_s"] <= 44 <= 50 <= par["removed"][0]["end_s"]
    assert main(["estimate", str(trip), "--vehicle", "bmw-i3-120ah", "--stage", "B", "--json"]) == 0
    mass = envelope(capsys.readouterr().out)["parameters"]["ci"]["mass_kg"]
    assert mass[0] <= 1445.0 <= mass[1]
    table = tmp_path / "vehicles.csv"
    assert main(["predict", "--range-km", "100", "--kwh-per-km", "0.1275", "--out", str(table), "--json"]) == 0
    assert envelope(capsys.readouterr().out)[0]["energy_kwh"] == 12.75
    assert pd.read_csv(table).energy_kwh.iloc[0] == 12.75


def test_estimate_errors_are_one_line(capsys, tmp_path):
    bad = tmp_path / "bad.csv"
    pd.DataFrame({"time_s": [0, 1, 2], "speed_mps": [0, 1, 2]}).to_csv(bad, index=False)
    assert main(["estimate", str(bad), "--vehicle", "bmw-i3-120ah"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing sensor columns" in err
    assert main(["predict"]) == 2


def test_day_json_and_plots(capsys, tmp_path):
    assert main(["day", "--vehicles", "120", "--json", "--plots", str(tmp_path)]) == 0
    out = envelope(capsys.readouterr().out)
    rows = {r["test"]: r for r in out["table"]}
    assert set(rows) == {"1.1", "1.2", "2.1", "3.1"}
    # optimisation never costs more than charging on arrival for the same energy
    assert rows["1.2"]["cost"] <= rows["1.1"]["cost"] and rows["2.1"]["cost"] <= rows["1.2"]["cost"] + 1e-9
    assert all(abs(r["delivered_kwh"] - rows["1.1"]["delivered_kwh"]) < 1e-4 for r in rows.values())
    assert len(list(tmp_path.glob("fig_4.1*_test_*.png"))) == 4


def test_schedule_from_csv(capsys, tmp_path):
    idx = pd.date_range("2025-01-31 09:00", periods=6, freq="10min")
    pd.DataFrame({"price_per_kwh": [0.3, 0.1, 0.2, 0.05, 0.4, 0.2], "load_kw": 0.0, "pv_kw": 0.0},
                 index=idx).to_csv(tmp_path / "series.csv", index_label="time")
    pd.DataFrame({"vehicle_id": ["a", "b"], "arrival": ["2025-01-31 09:00", "2025-01-31 09:20"],
                  "departure": ["2025-01-31 09:40", "2025-01-31 10:00"], "energy_kwh": [1.0, 2.0]}
                 ).to_csv(tmp_path / "vehicles.csv", index=False)
    args = ["schedule", str(tmp_path / "vehicles.csv"), str(tmp_path / "series.csv"), "--slots", "2",
            "--slot-kw", "6", "--policy", "single", "--json", "--out-dir", str(tmp_path / "out")]
    assert main(args) == 0
    out = envelope(capsys.readouterr().out)
    close(out["summary"]["cost"], 0.30, atol=1e-9)  # hand-worked in tests/test_schedule.py
    assert pd.read_csv(tmp_path / "out" / "vehicles.csv").status.tolist() == ["served", "served"]


def test_queue_json_and_plot(capsys, tmp_path):
    png = tmp_path / "queue.png"
    assert main(["queue", "thesis", "--json", "--plot", str(png), "--out", str(tmp_path / "v.csv")]) == 0
    out = envelope(capsys.readouterr().out)
    assert out["summary"]["vehicles"] == 1000 and out["summary"]["max_queue"] > 0
    assert png.stat().st_size > 10_000
    v = pd.read_csv(tmp_path / "v.csv")
    close(float(v.delivered_kwh.sum()), out["summary"]["energy_delivered_kwh"], rtol=1e-12)
    assert main(["queue", str(tmp_path / "missing.csv")]) == 2


def test_every_option_has_help_with_its_default():
    import argparse

    from evopt.cli import build_parser

    def walk(parser, name):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub_name, sub_parser in action.choices.items():
                    yield from walk(sub_parser, f"{name} {sub_name}".strip())
            elif action.dest != "help" and name:  # the root's --version and -v are argparse's own
                yield name, action

    seen = set()
    for name, action in walk(build_parser(), ""):
        seen.add(name)
        assert action.help, f"evopt {name} {action.option_strings or action.dest}: no help text"
        if action.default not in (None, False) and not isinstance(action, argparse._StoreTrueAction):
            assert "default" in action.help, f"evopt {name} {action.option_strings or action.dest}: default not said"
    assert {"fleet characterise", "fleet schedule", "zoo run"} <= seen


def test_fleet_commands_from_the_shell(tmp_path, capsys):
    import json

    from evopt.fleet import write_synthetic_fleet
    from evopt.station.scenario_file import write_example

    write_synthetic_fleet(tmp_path / "logs", vehicles=2, trips=6, seed=2)
    assert main(["fleet", "characterise", str(tmp_path / "logs"), "--workers", "0", "--regen-cap-kw", "60",
                 "--friction-decel-mps2", "9", "--json", "--out", str(tmp_path / "fleet.csv")]) == 0
    out = json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))
    assert out["command"] == "fleet characterise" and out["result"]["ok"] == 2
    assert len(pd.read_csv(tmp_path / "fleet.csv")) == 2
    write_example(tmp_path / "days" / "jpl")
    assert main(["fleet", "schedule", str(tmp_path / "days"), "--workers", "0", "--out", str(tmp_path / "res")]) == 0
    assert "jpl" in capsys.readouterr().out
    assert (tmp_path / "res" / "days.parquet").is_file()
    assert main(["fleet", "schedule", str(tmp_path / "nowhere"), "--workers", "0"]) == 2
    assert main(["fleet", "characterise", str(tmp_path / "logs"), "--scheduler", "localhost"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "scheduler" in err[1] and "Traceback" not in err[1]


def test_verbose_logs_and_quiet_silences(capsys, tmp_path):
    from evopt.station.scenario_file import write_example

    write_example(tmp_path)
    assert main(["schedule", str(tmp_path / "scenario.toml"), "-v", "--policy", "offline"]) == 0
    err = capsys.readouterr().err
    assert "evopt: offline: 1 windows, " in err
    assert main(["-q", "schedule", str(tmp_path / "scenario.toml"), "--policy", "offline"]) == 0
    assert capsys.readouterr().err == ""


def test_predict_with_a_published_figure_calibrates_and_narrows(capsys):
    from evopt.vehicles.population import CALIBRATED_SPREAD, UNFITTED_SPREAD, calibrate_to_figure

    assert main(["predict", "--range-km", "100", "--vehicle", "nissan-leaf-40kwh", "--figure", "hwfet=14.83",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)["result"][0]
    leaf = calibrate_to_figure("nissan-leaf-40kwh", "hwfet", 14.83)
    expected = evopt.predict_demand([100.0], leaf, station_trips=["wltc_3b"]).energy_kwh.iloc[0]
    assert out["energy_kwh"] == pytest.approx(expected, rel=1e-12)
    assert out["energy_high_kwh"] / out["energy_kwh"] - 1 == pytest.approx(CALIBRATED_SPREAD["q975"], rel=1e-9)
    assert main(["predict", "--range-km", "100", "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)["result"][0]
    assert plain["energy_high_kwh"] / plain["energy_kwh"] - 1 == pytest.approx(UNFITTED_SPREAD["q975"], rel=1e-9)
    assert main(["predict", "--range-km", "100", "--figure", "hwfet"]) == 2
    assert "CYCLE=KWH_PER_100KM" in capsys.readouterr().err


def test_a_thesis_day_without_arrivals_is_the_sites_load_alone(capsys):
    # closed form: with no vehicle, uncontrolled (1.1) costs the site's net load at the prices; the
    # optimised tests only move the storage, all three alike (no EV to schedule, none to discharge)
    from evopt.station.scenarios import thesis_series

    assert main(["day", "--vehicles", "0", "--json"]) == 0
    rows = {r["test"]: r for r in envelope(capsys.readouterr().out)["table"]}
    s = thesis_series()
    close(rows["1.1"]["cost"], float((s.price_per_kwh * (s.load_kw - s.pv_kw)).sum()) * 5 / 60, rtol=1e-9)
    assert rows["1.2"]["cost"] < rows["1.1"]["cost"]
    for t in ("2.1", "3.1"):
        close(rows[t]["cost"], rows["1.2"]["cost"], rtol=1e-6)
    assert all(r["delivered_kwh"] == 0 for r in rows.values())


@pytest.mark.parametrize("argv, message", [
    (["day", "--seed", "-1"], "argument --seed: '-1' must be >= 0"),
    (["day", "--vehicles", "-3"], "argument --vehicles: '-3' must be >= 0"),
    (["synthesize", "bmw-i3-120ah", "--seed", "-1", "--out", "x.csv"], "argument --seed: '-1' must be >= 0"),
])
def test_counts_and_seeds_below_zero_get_one_line_and_exit_2(capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and message in err[0], err


def test_a_trip_that_never_moves_is_refused_naming_the_file(capsys, tmp_path):
    assert main(["synthesize", "bmw-i3-120ah", "--out", str(tmp_path / "trip.csv")]) == 0
    trip = pd.read_csv(tmp_path / "trip.csv")
    for col in ("speed_mps", "wheel_speed_radps", "power_w"):
        trip[col] = 0.0
    path = tmp_path / "parked.csv"
    trip.to_csv(path, index=False)
    capsys.readouterr()
    assert main(["estimate", "--vehicle", "bmw-i3-120ah", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "barely moves (0 of 1801 samples" in err[0], err


def test_zoo_list_json_names_each_instance_and_its_known_misses(capsys):
    from evopt import zoo

    assert main(["zoo", "list", "--json"]) == 0
    found = envelope(capsys.readouterr().out)["instances"]
    assert [i["name"] for i in found] == [i.name for i in zoo.discover()]
    by_name = {i["name"]: i for i in found}
    # the reference files say which checks are expected to miss
    assert by_name["epa_dyno_tesla_model3_my2020"]["known_misses"] == ["difference_pct.udds", "difference_pct.hwfet"]
    assert by_name["rolling_window_acn_2021_07_22_1100"]["known_misses"] == []


def test_sessions_show_each_kind_of_refusal_by_a_real_example(capsys):
    # the Dundee log's refusals, grouped: each line quotes one refused row's reason as it is
    from importlib import resources

    from evopt.io.sessions import read_dundee
    from evopt.station.real_days import BUNDLED

    path = resources.files("evopt").joinpath("data", "charging", BUNDLED["dundee"])
    assert main(["sessions", "--format", "dundee", str(path)]) == 0
    lines = [x for x in capsys.readouterr().out.splitlines() if x.startswith("refused ")]
    reasons = set(read_dundee(path).refused.reason)
    assert lines and all(x.split(" x ", 1)[1].removesuffix(" (and the like)") in reasons for x in lines), lines
    assert not any("#" in x for x in lines)


def test_tables_are_written_atomically(tmp_path, monkeypatch):
    # a write interrupted halfway (here: the CSV writer raises KeyboardInterrupt after its first
    # bytes) leaves the file as it was and no partial file beside it
    from evopt.checks import write_table

    path = tmp_path / "vehicles.csv"
    path.write_text("old\n")
    frame = pd.DataFrame({"a": range(1000)})
    real = pd.DataFrame.to_csv

    def interrupted(self, target, *a, **k):
        with open(target, "w") as f:
            f.write("a\n0\n1\n")
        raise KeyboardInterrupt

    monkeypatch.setattr(pd.DataFrame, "to_csv", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_table(frame, path, index=False)
    assert path.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["vehicles.csv"]
    monkeypatch.setattr(pd.DataFrame, "to_csv", real)
    write_table(frame, path, index=False)
    assert pd.read_csv(path).a.tolist() == list(range(1000))


def test_predict_names_the_vehicle_and_the_side_of_its_energy(capsys):
    assert main(["predict", "--range-km", "50", "--vehicle", "bmw-i3-120ah", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["notes"][0] == "vehicle: bmw-i3-120ah" and data["notes"][1].startswith("energy_kwh is battery side")
    assert main(["predict", "--range-km", "50"]) == 0
    assert "note: vehicle: generic-compact-ev (the default" in capsys.readouterr().out
