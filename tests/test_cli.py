import json

import matplotlib

matplotlib.use("Agg")

import pandas as pd

from evopt.cli import main

from conftest import close


def test_simulate_json_and_steps_csv(capsys, tmp_path):
    out = tmp_path / "steps.csv"
    png = tmp_path / "fig.png"
    assert main(["simulate", "bmw-i3-120ah", "wltc_3b", "--json", "--out", str(out), "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000
    totals = json.loads(capsys.readouterr().out)
    close(totals["distance_km"], 23.266, rtol=1e-4)
    steps = pd.read_csv(out)
    assert len(steps) == 1801
    close(float((steps.battery_power_w * steps.dt_s).sum()) / 3.6e6, totals["energy_kwh"], rtol=1e-9)


def test_validate_json(capsys):
    assert main(["validate", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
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


def test_errors_are_one_line_and_exit_2(capsys):
    assert main(["simulate", "no-such-car"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("evopt: error: unknown vehicle 'no-such-car'") and "Traceback" not in err


def test_zoo_list_and_run(capsys):
    assert main(["zoo", "list"]) == 0
    assert "drivetrain_cruise_80kph" in capsys.readouterr().out
    assert main(["zoo", "run", "drivetrain_cruise_80kph", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["failed"] == [] and data["results"][0]["status"] == "pass"
