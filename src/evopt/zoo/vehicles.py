"""Zoo kinds of the vehicle model: the drivetrain, Table 3.2, demand, the EPA and real-trip checks."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..demand.prediction import predict_demand
from ..errors import InputError
from ..units import J_PER_KWH
from ..validation import (epa_dyno_cross_table, epa_dyno_table, real_trip_hvac_floor, real_trip_summary,
                          real_trip_table, thesis_table_3_2_gap, validate_table)
from ..vehicles import population as pop
from ..vehicles.cycles import as_trip
from ..vehicles.drivetrain import simulate
from ..vehicles.vehicle import Vehicle
from .inputs import Metrics, trip_input, vehicle_input


def wheel_work_balance(vehicle: Vehicle, trip: pd.DataFrame, steps: dict[str, np.ndarray]) -> dict[str, float]:
    """The work-energy balance of a simulated trip, integrated independently from the driven trace [J].

    Over the speeds actually driven v_k (mean step speed vbar = (v_k + v_(k+1)) / 2), Newton's law
    with sigma gives exactly: sum F_wheel vbar dt = sigma m (v_N^2 - v_0^2) / 2 + sum (F_roll + F_aero
    + F_grade) vbar dt, because sigma m a vbar dt telescopes. The right-hand side is computed here
    from the trip's grade and wind and the vehicle's constants alone (the drivetrain model's force laws),
    not from the model's force columns; only the wheel force is the model's. A wrong vbar, a missing
    sigma or a force term on the wrong speed breaks it.
    """
    v = steps["speed_mps"]
    dt = np.diff(trip["time_s"].to_numpy(float))
    vbar = 0.5 * (v[1:] + v[:-1])
    g = trip["grade"].to_numpy(float)
    theta = np.arctan(0.5 * (g[1:] + g[:-1]))
    air = vbar + 0.5 * (trip["wind_mps"].to_numpy(float)[1:] + trip["wind_mps"].to_numpy(float)[:-1])
    m, grav = vehicle.mass_kg, 9.80665
    moving = vbar > 0
    roll = np.where(moving, m * grav * np.cos(theta) * vehicle.f_rc * (1 + 3.6 * vbar / 100), 0.0)
    aero = np.where(moving, 0.5 * vehicle.f_aero * air * np.abs(air), 0.0)
    grade = m * grav * np.sin(theta)
    kinetic = 0.5 * vehicle.sigma * m * (v[-1] ** 2 - v[0] ** 2)
    road = float(np.sum((roll + aero + grade) * vbar * dt))
    wheel = float(np.sum(steps["wheel_force_n"][1:] * vbar * dt))
    return {"wheel_work_j": wheel, "kinetic_j": kinetic, "road_load_work_j": road,
            "residual_j": wheel - kinetic - road}


def drivetrain_metrics(vehicle: Vehicle, trip: pd.DataFrame, report_speed_at_s: list[float]) -> Metrics:
    res = simulate(vehicle, trip)
    steps = res.arrays
    work = wheel_work_balance(vehicle, trip, steps)
    traction = steps["motor_torque_nm"] > 0
    ratio = np.divide(steps["motor_torque_nm"], steps["motor_torque_limit_nm"],
                      out=np.zeros_like(steps["motor_torque_nm"]), where=traction)
    excess = np.where(traction, ratio - 1.0, -1.0)
    metrics: Metrics = {
        **{k: float(v) for k, v in res.totals().items() if isinstance(v, (int, float))},
        "work_balance_residual_kwh": work["residual_j"] / J_PER_KWH,
        "wheel_work_kwh": work["wheel_work_j"] / J_PER_KWH,
        "envelope_excess_max": float(excess.max()),
        "max_abs_wheel_force_n": float(np.abs(steps["wheel_force_n"]).max()),
        "max_road_load_n": float((steps["force_rolling_n"] + steps["force_aero_n"]).max()),
    }
    metrics["wheel_force_over_road_load"] = metrics["max_abs_wheel_force_n"] / max(metrics["max_road_load_n"], 1e-300)
    for at in report_speed_at_s:
        metrics[f"speed_mps@{at:g}"] = float(np.interp(at, steps["time_s"], steps["speed_mps"]))
    return metrics


def run_drivetrain(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``drivetrain``: simulate one trip; with ``[inputs.variants]``, one run per variant
    (vehicle overrides), metrics prefixed ``"<variant>."``."""
    inputs = scenario.get("inputs", {})
    vehicle = vehicle_input(inputs["vehicle"], folder)
    trip = as_trip(trip_input(inputs["trip"], folder))
    at = [float(x) for x in inputs.get("report_speed_at_s", [])]
    variants = inputs.get("variants")
    if not variants:
        return drivetrain_metrics(vehicle, trip, at)
    metrics: Metrics = {}
    for name, changes in variants.items():
        for key, value in drivetrain_metrics(vehicle.replace(**changes), trip, at).items():
            metrics[f"{name}.{key}"] = value
    return metrics


def run_table_3_2(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``table_3_2``: one row of thesis Table 3.2 (WLTC 3b kWh/km x WLTP range)."""

    inputs = scenario.get("inputs", {})
    overrides = inputs.get("overrides", {})
    row = validate_table([inputs["vehicle"]], cycle=inputs.get("cycle", "wltc_3b"), **overrides).iloc[0]
    return {"computed_kwh": float(row["computed_kwh"]), "kwh_per_km": float(row["kwh_per_km"]),
            "trace_miss_count": float(row["trace_miss_count"])}


def run_demand(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``demand``: [`evopt.predict_demand`][evopt.predict_demand]; metrics ``kwh_per_km``,
    ``energy_kwh.<vehicle_id>``."""

    inputs = scenario["inputs"]
    trips = [trip_input(t, folder) for t in inputs.get("station_trips", [])] or None
    vehicle = vehicle_input(inputs["vehicle"], folder) if "vehicle" in inputs else None
    table = predict_demand(inputs["range_km"], vehicle, station_trips=trips, kwh_per_km=inputs.get("kwh_per_km"),
                           method=inputs.get("method", "per_trip"), vehicle_ids=inputs.get("vehicle_ids"))
    out: Metrics = {"kwh_per_km": float(table.kwh_per_km.iloc[0])}
    for vid, e in zip(table.vehicle_id, table.energy_kwh):
        out[f"energy_kwh.{vid}"] = float(e)
    return out


def run_real_trips(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``real_trips``: `evopt.validation.real_trip_table` on the bundled BMW i3 logs.

    ``inputs.drive_only``: the drive's energy alone (the logged HVAC taken out, `real_trip_table`).
    Metrics: ``mae``, ``mean_error``, ``coverage`` (of the prediction intervals), ``default_mae``,
    ``default_mean_error`` (the unfitted default model), ``mae.BIN`` and ``coverage.BIN`` per
    ambient and mean-speed bin of `evopt.validation.real_trip_summary`, ``trips``, and
    ``hvac_floor_mae`` (``.winter``, ``.summer``): `evopt.validation.real_trip_hvac_floor`,
    ``implausible_flags`` (of the two folds' fitted models).
    """

    inputs = scenario.get("inputs", {})
    table = real_trip_table(seed=int(inputs.get("seed", 2024)), confidence=float(inputs.get("confidence", 0.95)),
                            drive_only=bool(inputs.get("drive_only", False)))
    summary = real_trip_summary(table)
    out: Metrics = {"trips": float(len(table)), "implausible_flags": float(table.groupby("fold").implausible_flags.first().sum())}
    for row in summary.itertuples():
        key = "" if row.by == "all" else f".{row.bin}"
        out[f"mae{key}"] = row.mae_pct / 100
        out[f"coverage{key}"] = row.coverage_pct / 100
        out[f"mean_error{key}"] = row.mean_error_pct / 100
        out[f"default_mae{key}"] = row.default_mae_pct / 100
        out[f"default_mean_error{key}"] = row.default_mean_error_pct / 100
    out["improvement"] = out["default_mae"] - out["mae"]
    floor = real_trip_hvac_floor()
    out["hvac_floor_mae"] = floor["mae"]
    out["hvac_floor_mae.winter"] = floor["mae_winter"]
    out["hvac_floor_mae.summer"] = floor["mae_summer"]
    return out


def run_epa_dyno(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``epa_dyno``: one row of `evopt.validation.epa_dyno_table` (``vehicle`` prefix and
    ``model_year``), with ``overrides`` of vehicle fields. Metrics: ``difference_pct.CYCLE``,
    ``wall_kwh_per_100km.CYCLE``, ``epa_kwh_per_100km.CYCLE`` for udds and hwfet."""

    inputs = scenario["inputs"]
    table = epa_dyno_table(**inputs.get("overrides", {}))
    rows = table[table.vehicle.str.startswith(inputs["vehicle"]) & (table.model_year == inputs["model_year"])]
    if len(rows) != 2:
        raise InputError(f"{folder.name}: no single EPA row for {inputs['vehicle']!r} {inputs['model_year']!r}")
    out: Metrics = {}
    for row in rows.itertuples():
        for col in ("difference_pct", "wall_kwh_per_100km", "epa_kwh_per_100km"):
            out[f"{col}.{row.cycle}"] = float(getattr(row, col))
    return out


def run_epa_population(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``epa_population``: the bundled US EPA battery-electric population (test-bench mode).

    ``inputs.mode = "defaults"``: every unflagged row with evopt's defaults as they are
    ([`evopt.vehicles.population.epa_population_table`][evopt.vehicles.population.epa_population_table]);
    ``"unseen_makes"``: each make predicted by
    the chain defaults fitted on the other makes
    ([`evopt.vehicles.population.leave_one_make_out`][evopt.vehicles.population.leave_one_make_out]);
    ``"fit"``: the chain fit on every row; ``"one_figure"``: each configuration calibrated to one cycle's
    result predicting the other
    ([`evopt.vehicles.population.calibrated_spread`][evopt.vehicles.population.calibrated_spread]: ``mae``,
    ``within_5pct``, ``q025``, ``q975``, ``robust_sd``); ``"three_cars_one_figure"``: the same on the
    three-car file (`evopt.validation.epa_dyno_cross_table`: ``max_abs_difference_pct``). Metrics per cycle C (udds, hwfet): ``mae_pct.C``,
    ``median_pct.C``, ``within_5pct.C`` (share of rows, %), ``rows.C``; with ``"fit"``: ``eta_traction``,
    ``eta_regen``, ``bench_aux_power_w``; with ``"unseen_makes"`` also ``q025``, ``q975``, ``robust_sd``
    (the unfitted spread).
    """

    mode = scenario.get("inputs", {}).get("mode", "defaults")
    if mode == "fit":
        return dict(pop.fit_chain(pop.population_features()))
    if mode == "one_figure":
        return {k: float(v) for k, v in pop.calibrated_spread().items()}
    if mode == "three_cars_one_figure":

        cross = epa_dyno_cross_table()
        return {"max_abs_difference_pct": float(cross.difference_pct.abs().max()),
                "mean_abs_difference_pct": float(cross.difference_pct.abs().mean()), "rows": float(len(cross))}
    if mode == "defaults":
        table = pop.epa_population_table(**scenario.get("inputs", {}).get("overrides", {}))
        error = table.difference_pct
    elif mode == "unseen_makes":
        table = pop.leave_one_make_out()
        error = 100 * table.rel_error
    else:
        raise InputError(f"{folder.name}: inputs.mode must be 'defaults', 'unseen_makes', 'fit', 'one_figure' or "
                         f"'three_cars_one_figure', got {mode!r}")
    out: Metrics = {}
    for cycle in pop.CYCLES:
        e = error[(table.cycle == cycle).to_numpy()]
        out[f"mae_pct.{cycle}"] = float(e.abs().mean())
        out[f"median_pct.{cycle}"] = float(e.median())
        out[f"within_5pct.{cycle}"] = float(100 * (e.abs() <= 5).mean())
        out[f"rows.{cycle}"] = float(len(e))
    if mode == "unseen_makes":
        out.update(pop.unfitted_spread(table))
    return out


def run_thesis_gap(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``thesis_gap``: `evopt.validation.thesis_table_3_2_gap`. Metrics per car V:
    ``thesis_model_kwh.V``, ``aux_needed_w.V``, ``f_rc_needed.V``; and ``f_rc_needed_spread`` (largest
    over smallest f_rc needed: 1 if one setting served every car)."""

    table = thesis_table_3_2_gap()
    out: Metrics = {}
    for row in table.itertuples():
        out[f"thesis_model_kwh.{row.vehicle}"] = float(row.thesis_model_kwh)
        out[f"aux_needed_w.{row.vehicle}"] = float(row.aux_needed_w)
        out[f"f_rc_needed.{row.vehicle}"] = float(row.f_rc_needed)
    out["f_rc_needed_spread"] = float(table.f_rc_needed.max() / table.f_rc_needed.min())
    return out
