"""The problem zoo: regression instances with independently obtained references.

Each folder under ``problems/`` is one instance: ``scenario.toml`` names the problem ``kind`` and
its inputs; ``reference.toml`` says how the reference was obtained (``how``, ``source``) and lists
``[[check]]`` entries, each a metric with its expected ``value`` and tolerance (``rtol``/``atol``)
or bounds (``min``/``max``). A metric may be a ratio of two metrics, ``"a/b"``. An instance
whose honest result is known to leave its reference sets ``expect = "miss"`` with a ``reason``:
each check expected to miss carries ``expect = "miss"`` and the ``band = [low, high]`` it is
expected in. It then reports ``known-miss``; a value outside its band (or NaN) is ``FAIL``, and
should it ever pass its reference, ``unexpected-pass`` (a failure too, so that the reason is
revisited). ``how`` is one of `HOW`, and says truthfully how the reference was obtained.
An instance with ``seeds = {first, count}`` runs once per seed and checks ``mean.M``, ``min.M``
and ``max.M`` of every metric M (a flag's mean is its rate).

Kinds are the functions in `KINDS`; adding an instance of an existing kind is adding a
folder, nothing else.
"""

from __future__ import annotations

import math
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from .vehicles.cycles import as_trip, load_cycle
from .vehicles.drivetrain import simulate
from .errors import InputError
from .units import J_PER_KWH, MPS_PER_KPH
from .vehicles.vehicle import Vehicle, load_vehicle

Metrics = dict[str, float]


# Inputs ------------------------------------------------------------------------------------
def _vehicle(spec: Any, folder: Path) -> Vehicle:
    """A vehicle from a name, a file in the folder, or an inline table (``base`` + overrides)."""
    if isinstance(spec, str):
        path = folder / spec
        return load_vehicle(path if path.exists() else spec)
    if isinstance(spec, dict):
        spec = dict(spec)
        base = spec.pop("base", None)
        if base is None:
            return Vehicle.from_dict(spec, origin=str(folder))
        vehicle = load_vehicle(base)
        merged = {**vehicle.to_dict(), **spec}
        return Vehicle.from_dict(merged, origin=str(folder))
    raise InputError(f"{folder}: inputs.vehicle must be a name, a file or a table")


def _trip(spec: Any, folder: Path) -> pd.DataFrame:
    """A trip from a cycle name, a CSV in the folder, or a generator table.

    Generators: ``{kind = "constant", speed_kph, duration_s, dt_s}``;
    ``{kind = "ramp", points = [[t_s, speed_kph], ...], dt_s}`` (piecewise-linear speed);
    ``{kind = "slice", cycle, start_s, end_s}`` (part of a cycle, time from 0).
    """
    if isinstance(spec, str):
        path = folder / spec
        return load_cycle(path if path.exists() else spec)
    if isinstance(spec, dict) and spec.get("kind") == "slice":
        cyc = _trip(spec["cycle"], folder)
        a, b = float(spec["start_s"]), float(spec["end_s"])
        part = cyc[(cyc.time_s >= a) & (cyc.time_s <= b)].reset_index(drop=True)
        return part.assign(time_s=part.time_s - a)
    if isinstance(spec, dict):
        kind = spec.get("kind")
        dt = float(spec.get("dt_s", 1.0))
        if kind == "constant":
            n = int(round(float(spec["duration_s"]) / dt)) + 1
            t = np.arange(n) * dt
            v = np.full(n, float(spec["speed_kph"]) * MPS_PER_KPH)
        elif kind == "ramp":
            points = np.asarray(spec["points"], dtype=float)
            t = np.arange(0.0, points[-1, 0] + dt / 2, dt)
            v = np.interp(t, points[:, 0], points[:, 1]) * MPS_PER_KPH
        else:
            raise InputError(f"{folder}: unknown trip generator kind {kind!r} (constant, ramp, slice)")
        frame = pd.DataFrame({"time_s": t, "speed_mps": v})
        if "grade" in spec:
            frame["grade"] = float(spec["grade"])
        return as_trip(frame, origin=str(folder))
    raise InputError(f"{folder}: inputs.trip must be a cycle name, a CSV file or a generator table")


# Kinds -------------------------------------------------------------------------------------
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


def _drivetrain_metrics(vehicle: Vehicle, trip: pd.DataFrame, report_speed_at_s: list[float]) -> Metrics:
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
    vehicle = _vehicle(inputs["vehicle"], folder)
    trip = as_trip(_trip(inputs["trip"], folder))
    at = [float(x) for x in inputs.get("report_speed_at_s", [])]
    variants = inputs.get("variants")
    if not variants:
        return _drivetrain_metrics(vehicle, trip, at)
    metrics: Metrics = {}
    for name, changes in variants.items():
        for key, value in _drivetrain_metrics(vehicle.replace(**changes), trip, at).items():
            metrics[f"{name}.{key}"] = value
    return metrics


def run_table_3_2(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``table_3_2``: one row of thesis Table 3.2 (WLTC 3b kWh/km x WLTP range)."""
    from .validation import validate_table

    inputs = scenario.get("inputs", {})
    overrides = inputs.get("overrides", {})
    row = validate_table([inputs["vehicle"]], cycle=inputs.get("cycle", "wltc_3b"), **overrides).iloc[0]
    return {"computed_kwh": float(row["computed_kwh"]), "kwh_per_km": float(row["kwh_per_km"]),
            "trace_miss_count": float(row["trace_miss_count"])}


def _measurements(inputs: dict[str, Any], vehicle: Vehicle, folder: Path):
    """Synthetic measurements: ``seed``, ``noise`` (SensorNoise fields) or ``noise_scale`` (x the
    logger defaults), ``gross_errors`` ([{start_s, end_s, torque_nm}]), ``corrupt`` ([{row, sensor, add}])."""
    from .estimation.measurements import GrossError, SensorNoise, synthesize_measurements

    if "noise_scale" in inputs:
        k = float(inputs["noise_scale"])
        base = SensorNoise()
        noise = SensorNoise(base.speed_sd_mps * k, base.wheel_speed_rel_sd * k, base.power_rel_sd * k,
                            base.power_abs_sd_w * k, base.wheel_speed_floor_radps * k)
    else:
        noise = SensorNoise(**inputs.get("noise", {}))
    errors = [GrossError(**e) for e in inputs.get("gross_errors", [])]
    m = synthesize_measurements(vehicle, _trip(inputs["trip"], folder), seed=int(inputs["seed"]), noise=noise,
                                gross_errors=errors or None)
    for c in inputs.get("corrupt", []):
        m.table.loc[int(c["row"]), c["sensor"]] += float(c["add"])
    return m


def _truth_and_prior(inputs: dict[str, Any], folder: Path) -> tuple[Vehicle, Vehicle]:
    """``vehicle`` with ``[inputs.truth]`` overrides (the data's) and ``[inputs.prior]`` (the estimator's)."""
    from .estimation.parameters import apply_estimates

    base = _vehicle(inputs["vehicle"], folder)
    truth = apply_estimates(base, inputs.get("truth", {}))
    return truth, apply_estimates(truth, inputs.get("prior", {}))


def run_state_estimation(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``state_estimation``: synthetic trip ->
    [`evopt.estimate_states`][evopt.estimation.state_estimation.estimate_states], against the truth."""
    from .estimation.state_estimation import estimate_states

    inputs = scenario["inputs"]
    vehicle = _vehicle(inputs["vehicle"], folder)
    m = _measurements(inputs, vehicle, folder)
    est = estimate_states(m, loss=inputs.get("loss", "squared"))
    truth = m.truth
    z_w = (est.states.wheel_speed_radps - truth.wheel_speed_radps) / est.states.wheel_speed_sd_radps
    out: Metrics = {
        "converged": float(est.converged), "iterations": float(est.iterations), "J": est.J, "dof": est.dof,
        "J_per_dof": est.J / est.dof, "wheel_radius_m": est.wheel_radius_m,
        "wheel_radius_z": (est.wheel_radius_m - vehicle.wheel_radius_m) / est.wheel_radius_sd_m,
        "wheel_speed_rms_z": float(np.sqrt(np.mean(z_w ** 2))), "flagged_count": float(len(est.flagged)),
        "chi2_passed": float(est.J <= est.chi2_threshold),
    }
    for row, sensor in est.flagged:
        out[f"flagged.{row}.{sensor}"] = 1.0
    return out


def run_parameter_estimation(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``parameter_estimation``: stage ``A``, ``B`` (``method``) or ``C`` against the synthetic truth.

    Metrics per parameter p: ``p``, ``p_se``, ``p_z`` = (estimate - truth) / se, ``p_rel_err``;
    ``flag.p`` = 1 when flagged; ``removed_count``, ``removed_start_s``/``removed_end_s`` (first),
    ``J_per_dof``, ``flag_count``, ``iterations``, ``rank``.
    """
    import warnings

    from .estimation import parameters as par

    inputs = scenario["inputs"]
    truth, prior = _truth_and_prior(inputs, folder)
    stage = inputs["stage"]
    options = dict(inputs.get("options", {}))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", par.IdentifiabilityWarning)
        if stage in ("A", "B"):
            m = _measurements(inputs, truth, folder)
            fn = par.estimate_road_load if stage == "A" else par.estimate_mass
            est = fn(m, prior, **options)
        elif stage == "C":
            trips = [_trip(t, folder) for t in inputs["trips"]]
            energies = np.array([simulate(truth, t).energy_kwh for t in trips])
            rel_sd = float(inputs.get("energy_rel_noise", 0.0))
            if rel_sd:
                energies = energies * (1 + rel_sd * np.random.default_rng(int(inputs["seed"])).normal(size=len(trips)))
            est = par.estimate_from_energy(trips, energies, prior, **options)
        else:
            raise InputError(f"{folder}: stage must be A, B or C, got {stage!r}")
    true_vals = {"sigma": truth.sigma, "f_rc": truth.f_rc, "f_aero": truth.f_aero, "mass_kg": truth.mass_kg}
    out: Metrics = {"J_per_dof": est.J / max(est.dof, 1), "flag_count": float(len(est.flags)),
                    "removed_count": float(len(est.removed)), "iterations": float(est.iterations), "rank": float(est.rank)}
    for name in est.estimates.index:
        value, se = float(est.estimates[name]), float(est.std_errors[name])
        out[name], out[f"{name}_se"] = value, se
        out[f"{name}_z"] = (value - true_vals[name]) / se if se > 0 else math.inf
        out[f"{name}_rel_err"] = abs(value / true_vals[name] - 1)
        out[f"flag.{name}"] = float(name in est.flags)
    if len(est.removed):
        out["removed_start_s"] = float(est.removed.start_s.iloc[0])
        out["removed_end_s"] = float(est.removed.end_s.iloc[0])
    return out


def run_least_squares(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``least_squares``: the estimators' cvxpy LS core on a table ``a0..ak, y, sd`` (CSV).

    ``lower`` optional bounds; ``loss``. Metrics ``p0..``, ``se0..`` (unscaled covariance), ``J``."""
    from .estimation.lsq import solve_weighted

    inputs = scenario["inputs"]
    table = pd.read_csv(folder / inputs["table"])
    cols = sorted((c for c in table.columns if c.startswith("a")), key=lambda c: int(c[1:]))
    lower = inputs.get("lower")
    fit = solve_weighted(table[cols].to_numpy(), table["y"].to_numpy(), 1.0 / table["sd"].to_numpy(),
                         names=tuple(cols), lower=None if lower is None else np.array(lower, dtype=float),
                         loss=inputs.get("loss", "squared"), solver=inputs.get("solver"), context=folder.name)
    out: Metrics = {"J": fit.J}
    for j in range(len(cols)):
        out[f"p{j}"] = float(fit.p[j])
        out[f"se{j}"] = float(np.sqrt(fit.cov_unscaled[j, j]))
    return out


def run_demand(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``demand``: [`evopt.predict_demand`][evopt.predict_demand]; metrics ``kwh_per_km``,
    ``energy_kwh.<vehicle_id>``."""
    from .demand.prediction import predict_demand

    inputs = scenario["inputs"]
    trips = [_trip(t, folder) for t in inputs.get("station_trips", [])] or None
    vehicle = _vehicle(inputs["vehicle"], folder) if "vehicle" in inputs else None
    table = predict_demand(inputs["range_km"], vehicle, station_trips=trips, kwh_per_km=inputs.get("kwh_per_km"),
                           method=inputs.get("method", "per_trip"), vehicle_ids=inputs.get("vehicle_ids"))
    out: Metrics = {"kwh_per_km": float(table.kwh_per_km.iloc[0])}
    for vid, e in zip(table.vehicle_id, table.energy_kwh):
        out[f"energy_kwh.{vid}"] = float(e)
    return out


def _station_inputs(inputs: dict[str, Any], folder: Path):
    """Station, vehicles and series from inline tables or CSVs in the folder."""
    from .station.model import Station, Storage

    st = dict(inputs["station"])
    storage = st.pop("storage", None)
    station = Station(**st, storage=Storage(**storage) if storage else None)
    veh = inputs["vehicles"]
    vehicles = pd.read_csv(folder / veh) if isinstance(veh, str) else pd.DataFrame(veh)
    ser = inputs["series"]
    if isinstance(ser, str):
        series = pd.read_csv(folder / ser, index_col=0, parse_dates=True)
    else:
        ser = dict(ser)
        n = max(len(v) for v in ser.values() if isinstance(v, list))
        index = pd.date_range(ser.pop("start"), periods=n, freq=ser.pop("freq"))
        series = pd.DataFrame({k: (v if isinstance(v, list) else [v] * n) for k, v in ser.items()}, index=index)
    return station, vehicles, series


def run_station_lp(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``station_lp``: [`evopt.schedule_day`][evopt.schedule_day] (or ``uncontrolled = true``) on a small day.

    Metrics: ``cost``, ``cost.<part>``, ``delivered_kwh``, ``shortfall_kwh``, ``served``,
    ``partly_served``, ``rejected``, ``delivered.<id>``, ``shortfall.<id>``, ``ess_final_kwh``, ``peak_ev_kw``.
    """
    from .station.schedule import schedule_day, uncontrolled_day

    inputs = scenario["inputs"]
    station, vehicles, series = _station_inputs(inputs, folder)
    opts = dict(inputs.get("options", {}))
    if opts.pop("uncontrolled", False):
        res = uncontrolled_day(station, vehicles, series, **opts)
    else:
        res = schedule_day(station, vehicles, series, progress=False, **opts)
    summary = res.summary
    out: Metrics = {"cost": res.cost, "delivered_kwh": summary["energy_delivered_kwh"],
                    "shortfall_kwh": summary["shortfall_kwh"], "served": float(summary["served"]),
                    "partly_served": float(summary["partly_served"]), "rejected": float(summary["rejected"]),
                    "peak_ev_kw": summary["peak_ev_kw"], "ess_final_kwh": float(res.power.ess_energy_kwh.iloc[-1])}
    for part, value in res.costs.items():
        out[f"cost.{part}"] = float(value)
    for row in res.vehicles.itertuples():
        out[f"delivered.{row.vehicle_id}"] = float(row.delivered_kwh)
        out[f"shortfall.{row.vehicle_id}"] = float(row.shortfall_kwh)
    return out


def run_queue_kind(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``queue``: [`evopt.run_queue`][evopt.run_queue] on ``vehicles`` (inline or CSV) at ``capacity_kw``.

    Metrics: the summary's numbers, ``queue_length@K`` for every step K, and per vehicle
    ``start.ID``/``finish.ID`` (minutes from the first step, -1 if never), ``waiting.ID``, ``delivered.ID``.
    """
    from .station.queue import run_queue

    inputs = scenario["inputs"]
    veh = inputs["vehicles"]
    vehicles = pd.read_csv(folder / veh) if isinstance(veh, str) else pd.DataFrame(veh)
    if "max_kw" in inputs:  # every vehicle's charger, when the table does not say
        vehicles["max_kw"] = vehicles["max_kw"].fillna(inputs["max_kw"]) if "max_kw" in vehicles else inputs["max_kw"]
    res = run_queue(float(inputs["capacity_kw"]), vehicles, **inputs.get("options", {}))
    t0 = res.steps.time.iloc[0]
    out: Metrics = {k: float(v) for k, v in res.summary.items()}
    for k, q in enumerate(res.steps.queue_length):
        out[f"queue_length@{k}"] = float(q)
    for row in res.vehicles.itertuples():
        out[f"start.{row.vehicle_id}"] = (row.start - t0) / pd.Timedelta("1min") if pd.notna(row.start) else -1.0
        out[f"finish.{row.vehicle_id}"] = (row.finish - t0) / pd.Timedelta("1min") if pd.notna(row.finish) else -1.0
        out[f"waiting.{row.vehicle_id}"] = float(row.waiting_min)
        out[f"delivered.{row.vehicle_id}"] = float(row.delivered_kwh)
    return out


_ROLLING_CACHE: dict[str, pd.DataFrame] = {}


def run_rolling_day(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``rolling_day``: the thesis's four tests (`evopt.cost_analysis`) on `evopt.thesis_day`.

    Metrics ``cost.T``, ``ratio.T`` (T = 1.1, 1.2, 2.1, 3.1), ``delivered.T``, ``shortfall.T``, and
    ``v2g_saving`` (ratio 1.2 less ratio 2.1: what V2G saves).
    """
    from .station.scenarios import cost_analysis, thesis_day

    inputs = scenario.get("inputs", {})
    key = repr(sorted(inputs.get("scenario", {}).items())) + inputs.get("policy", "thesis")
    if key not in _ROLLING_CACHE:  # several instances check the same day: solve it once per process
        _ROLLING_CACHE[key] = cost_analysis(thesis_day(**inputs.get("scenario", {})),
                                            policy=inputs.get("policy", "thesis"), progress=False)
    table = _ROLLING_CACHE[key]
    out: Metrics = {}
    for row in table.itertuples():
        out[f"cost.{row.test}"] = float(row.cost)
        out[f"ratio.{row.test}"] = float(row.ratio)
        out[f"delivered.{row.test}"] = float(row.delivered_kwh)
        out[f"shortfall.{row.test}"] = float(row.shortfall_kwh)
    if "ratio.1.2" in out and "ratio.2.1" in out:
        # what V2G saves on the optimised day (1.2 without it, 2.1 with it), as a share of test 1.1
        out["v2g_saving"] = out["ratio.1.2"] - out["ratio.2.1"]
    return out


def run_load_sensitivity(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``load_sensitivity``: `evopt.station.scenarios.load_peak_sensitivity` over ``peaks_kw``.

    Metrics per peak P: ``ratio@P`` (test 1.2 / 1.1, site costs), ``ev_ratio@P`` (EV costs only);
    ``ratio_min``, ``ratio_max``, ``ratio_increases`` (1 if the ratio rises with every step of the
    peak), ``ev_ratio_spread`` (max - min of the EV ratio over the peaks).
    """
    from .station.scenarios import load_peak_sensitivity

    inputs = scenario.get("inputs", {})
    table = load_peak_sensitivity(inputs.get("peaks_kw", [400.0, 800.0, 1200.0]), seed=int(inputs.get("seed", 2024)))
    out: Metrics = {}
    for row in table.itertuples():
        out[f"ratio@{row.load_peak_kw:g}"] = float(row.ratio)
        out[f"ev_ratio@{row.load_peak_kw:g}"] = float(row.ev_ratio)
    out["ratio_min"], out["ratio_max"] = float(table.ratio.min()), float(table.ratio.max())
    out["ratio_increases"] = float(bool((np.diff(table.ratio.to_numpy()) > 0).all()))
    out["ev_ratio_spread"] = float(table.ev_ratio.max() - table.ev_ratio.min())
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
    from .validation import real_trip_hvac_floor, real_trip_summary, real_trip_table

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


def run_real_day(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``real_day``: one bundled real charging day (`evopt.station.real_days.real_day`).

    inputs: source (``acn`` or ``dundee``), date (local), site (Dundee), resolution, capacity_share.
    Metrics: vehicles; offline_ev_cost, offline_delivered_kwh; energy_ratio, cost_ratio,
    cost_per_kwh_ratio (the default rolling policy against the offline optimum);
    worse_than_uncontrolled (1 if the policy delivers less and costs more than uncontrolled
    charging, else 0); energy_over_uncontrolled_kwh; policy_seconds.
    """
    import pandas as pd

    from .station.real_days import bundled_sessions, real_day, real_day_figures

    inputs = scenario["inputs"]
    log = bundled_sessions(inputs["source"])
    date = pd.Timestamp(inputs["date"]).tz_localize(log.zone)
    run = real_day(log, date, site=inputs.get("site"), resolution=inputs.get("resolution", "5min"),
                   capacity_share=float(inputs.get("capacity_share", 0.5)))
    f = real_day_figures(run)
    keys = ("offline_delivered_kwh", "energy_ratio", "cost_ratio", "cost_per_kwh_ratio", "worse_than_uncontrolled",
            "energy_over_uncontrolled_kwh", "policy_seconds")
    return {"vehicles": float(len(run["vehicles"])), "offline_ev_cost": f["offline_cost"], **{k: f[k] for k in keys}}


def run_epa_dyno(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``epa_dyno``: one row of `evopt.validation.epa_dyno_table` (``vehicle`` prefix and
    ``model_year``), with ``overrides`` of vehicle fields. Metrics: ``difference_pct.CYCLE``,
    ``wall_kwh_per_100km.CYCLE``, ``epa_kwh_per_100km.CYCLE`` for udds and hwfet."""
    from .validation import epa_dyno_table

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
    from .vehicles import population as pop

    mode = scenario.get("inputs", {}).get("mode", "defaults")
    if mode == "fit":
        return dict(pop.fit_chain(pop.population_features()))
    if mode == "one_figure":
        return {k: float(v) for k, v in pop.calibrated_spread().items()}
    if mode == "three_cars_one_figure":
        from .validation import epa_dyno_cross_table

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
    from .validation import thesis_table_3_2_gap

    table = thesis_table_3_2_gap()
    out: Metrics = {}
    for row in table.itertuples():
        out[f"thesis_model_kwh.{row.vehicle}"] = float(row.thesis_model_kwh)
        out[f"aux_needed_w.{row.vehicle}"] = float(row.aux_needed_w)
        out[f"f_rc_needed.{row.vehicle}"] = float(row.f_rc_needed)
    out["f_rc_needed_spread"] = float(table.f_rc_needed.max() / table.f_rc_needed.min())
    return out


def run_battery_side(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``battery_side``: battery-side estimation on the bundled real logs.

    ``mode = "stage_c"``: [`evopt.estimate_from_energy`][evopt.estimation.parameters.estimate_from_energy] on the
    logged battery energies of the
    bundled BMW i3 drives (``trips``: names, default all), ``parameters``, the logging car's mass.
    Metrics per parameter P: ``P``, ``P_se``, ``P_ci_low``, ``P_ci_high``, ``flag.P``; and
    ``epa_f_rc`` (the thesis-form projection of the i3's EPA coast-down, an independent reference).
    ``mode = "mass"``:
    [`evopt.estimation.estimate_battery_mass`][evopt.estimation.battery_model.estimate_battery_mass] of each bundled
    trip with the
    battery-side model estimated on all of them: ``mass_median_kg``, ``mass_iqr_kg``, ``flagged``.
    """
    import warnings

    from .estimation import estimate_battery_mass, estimate_battery_model, estimate_from_energy
    from .estimation.parameters import IdentifiabilityWarning
    from .io import list_trip_logs, load_trip_log
    from .validation import TUM_I3_MASS_KG

    inputs = scenario.get("inputs", {})
    logs = [load_trip_log(n) for n in inputs.get("trips", list_trip_logs())]
    veh = load_vehicle(inputs.get("vehicle", "bmw-i3-120ah")).replace(mass_kg=TUM_I3_MASS_KG)
    out: Metrics = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IdentifiabilityWarning)
        if inputs.get("mode", "stage_c") == "stage_c":
            est = estimate_from_energy(logs, [log.energy_kwh for log in logs], veh, scale="estimated",
                                       parameters=tuple(inputs.get("parameters", ("f_rc", "f_aero"))))
            for name in est.estimates.index:
                out[name], out[f"{name}_se"] = float(est.estimates[name]), float(est.std_errors[name])
                out[f"{name}_ci_low"], out[f"{name}_ci_high"] = (float(x) for x in est.ci.loc[name])
                out[f"flag.{name}"] = float(name in est.flags)
            epa = Vehicle.from_coastdown(veh, 129.0, 2.9553, 0.3962, test_mass_kg=1530.9).thesis_form()["f_rc"]
            out["epa_f_rc"] = epa
        else:
            model = estimate_battery_model(logs, veh, leave_one_out=False)
            masses = np.array([estimate_battery_mass(log, model).mass_kg for log in logs])
            out["mass_median_kg"] = float(np.median(masses))
            out["mass_iqr_kg"] = float(np.subtract(*np.percentile(masses, [75, 25])))
    return out


def run_fleet(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``fleet``: the scale-out's units, run on the serial path (the tests hold Dask's equal).

    ``mode = "characterise"``: a synthetic fleet
    ([`evopt.fleet.write_synthetic_fleet`][evopt.fleet.synthetic.write_synthetic_fleet] with
    ``vehicles``, ``trips``, ``seed``) characterised by [`evopt.fleet.characterise`][evopt.fleet.characterise];
    metrics
    ``ok`` (vehicles estimated), ``max_abs_z`` and ``z_sd`` (estimate - truth over its standard error,
    every parameter of every vehicle) and ``coverage95`` (share with |z| < 1.96); ``prior`` =
    ``"default"`` or ``"none"`` (the data alone: frequentist coverage needs no prior, or the true one).
    ``mode = "schedule_days"``: synthetic station-days
    ([`evopt.fleet.synthetic_station_day`][evopt.fleet.synthetic.synthetic_station_day],
    ``sizes``, ``seed``) by [`evopt.fleet.schedule_days`][evopt.fleet.days.schedule_days]; metrics ``cost_ev.K`` and
    ``delivered_kwh.K`` of day K.
    """
    import tempfile

    from . import fleet
    from .fleet.synthetic import REGEN_CAP_W

    inputs = scenario.get("inputs", {})
    out: Metrics = {}
    if inputs.get("mode", "characterise") == "characterise":
        with tempfile.TemporaryDirectory() as tmp:
            truth = fleet.write_synthetic_fleet(tmp, vehicles=int(inputs.get("vehicles", 6)),
                                                trips=int(inputs.get("trips", 8)), seed=int(inputs.get("seed", 0)))
            prior = inputs.get("prior", "default")
            est = fleet.characterise(tmp, workers=0, regen_cap_w=REGEN_CAP_W, friction_decel_mps2=9.0,
                                     prior=None if prior == "none" else prior)
        est = est.set_index("vehicle_id")
        names = list(truth.columns[1:])
        z = ((est[names] - truth.set_index("vehicle_id")[names]) / est[[f"{n}_se" for n in names]].to_numpy()).to_numpy()
        z = z[np.isfinite(z)]  # a parameter held fixed (the drive's cold loss with the HVAC estimated) has no z
        out.update(ok=float((est.status == "ok").sum()), max_abs_z=float(np.max(np.abs(z))),
                   z_sd=float(np.std(z)), coverage95=float(np.mean(np.abs(z) < 1.96)), values=float(z.size))
        return out
    seed = int(inputs.get("seed", 0))
    days = [fleet.synthetic_station_day(f"day-{k}", int(n), seed=seed) for k, n in enumerate(inputs["sizes"])]
    res = fleet.schedule_days(days, workers=0)
    for k, row in enumerate(res.days.itertuples()):
        out[f"cost_ev.{k}"] = float(row.cost_ev)
        out[f"delivered_kwh.{k}"] = float(row.energy_delivered_kwh)
    return out


def run_session_predictors(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``session_predictors``: the session predictors ([`evopt.demand.sessions`][evopt.demand.sessions]) rolled
    day
    by day over a bundled log (inputs: source, predictors, warmup_days). Metrics per predictor P:
    ``energy_mae_kwh.P``, ``departure_mae_h.P``, ``energy_coverage.P``, ``departure_coverage.P`` (all
    sessions predicted), ``sessions.P``; and ``energy_mae_ratio`` / ``departure_mae_ratio`` of the
    second predictor listed to the first, and the first's errors on the sessions with driver inputs
    (``stated_only_energy_mae_kwh``, ``stated_only_departure_mae_h``)."""
    from .demand.sessions import prediction_errors, rolling_predictions
    from .station.real_days import bundled_sessions

    inputs = scenario["inputs"]
    v = bundled_sessions(inputs["source"]).vehicles
    names = list(inputs["predictors"])
    out: Metrics = {}
    errs = {}
    for name in names:
        rolled = rolling_predictions(v, name, warmup_days=int(inputs.get("warmup_days", 14)))
        e = prediction_errors(rolled, "all").iloc[0]
        errs[name] = e
        for k in ("energy_mae_kwh", "departure_mae_h", "energy_coverage", "departure_coverage", "sessions"):
            out[f"{k}.{name}"] = float(e[k])
        if name == "stated" and "requested_kwh" in v:
            said = v.set_index("vehicle_id").requested_kwh.notna()
            only = prediction_errors(rolled[rolled.vehicle_id.map(said).to_numpy()], "all").iloc[0]
            out["stated_only_energy_mae_kwh"] = float(only.energy_mae_kwh)
            out["stated_only_departure_mae_h"] = float(only.departure_mae_h)
    if len(names) >= 2:
        a, b = errs[names[0]], errs[names[1]]
        out["energy_mae_ratio"] = float(b.energy_mae_kwh / a.energy_mae_kwh)
        out["departure_mae_ratio"] = float(b.departure_mae_h / a.departure_mae_h)
    return out


def run_session_day(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``session_day``: one real day of the value-of-prediction table
    ([`evopt.station.value.session_day`][evopt.station.value.session_day]; inputs: source, date, site, resolution,
    predictors,
    policies, capacity_share). Metrics: ``offline_delivered_kwh``, ``energy_ratio.I.P`` and
    ``cost_per_kwh_ratio.I.P`` for information I and policy P, ``max_online_energy_ratio`` (the
    most any row but the offline one delivers, against it) and ``margin.I.P.J.Q`` (energy_ratio of
    I.P less that of J.Q) for the pairs listed in ``margins`` ([I, P, J, Q] each)."""
    import pandas as pd

    from .station.real_days import bundled_sessions
    from .station.value import default_policies, session_day

    inputs = scenario["inputs"]
    log = bundled_sessions(inputs["source"])
    every = default_policies()
    policies = {k: every[k] for k in inputs.get("policies", list(every))}
    date = pd.Timestamp(inputs["date"]).tz_localize(log.zone)
    t = session_day(log, date, site=inputs.get("site"), predictors=tuple(inputs.get("predictors", ("stated", "user"))),
                    policies=policies, capacity_share=float(inputs.get("capacity_share", 0.5)),
                    resolution=inputs.get("resolution", "5min"))
    out: Metrics = {"offline_delivered_kwh": float(t.delivered_kwh.iat[0]), "sessions": float(t.sessions.iat[0])}
    for r in t.itertuples():
        out[f"energy_ratio.{r.information}.{r.policy}"] = float(r.energy_ratio)
        out[f"cost_per_kwh_ratio.{r.information}.{r.policy}"] = float(r.cost_per_kwh_ratio)
    out["max_online_energy_ratio"] = float(t.energy_ratio.iloc[1:].max())
    for i, p, j, q in inputs.get("margins", []):
        out[f"margin.{i}.{p}.{j}.{q}"] = out[f"energy_ratio.{i}.{p}"] - out[f"energy_ratio.{j}.{q}"]
    return out


def run_live_day(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``live_day``: a real day replayed through the live station
    ([`evopt.service.live.LiveStation`][evopt.service.live.LiveStation] on an SQLite file, restarted from it at step
    ``restart_at_step``; [`evopt.service.replay.replay_day`][evopt.service.replay.replay_day]'s simulated chargers) on
    the
    drivers' stated inputs (inputs: source, date, resolution, hours, restart, restart_at_step).
    Metrics: ``delivered_kwh``, ``cost`` (the EV charging's), ``sessions``, ``events_kept`` (events in
    the store over events acknowledged, ticks aside)."""
    import tempfile

    import pandas as pd

    from .demand.sessions import get_predictor
    from .service.live import LiveConfig, LiveStation
    from .service.replay import DayReplay
    from .service.store import SQLiteStore
    from .station.real_days import bundled_sessions
    from .station.unfolding import with_known
    from .station.value import session_day_inputs

    inputs = scenario["inputs"]
    log = bundled_sessions(inputs["source"])
    date = pd.Timestamp(inputs["date"]).tz_localize(log.zone)
    resolution = inputs.get("resolution", "5min")
    station, vehicles, series = session_day_inputs(log, date, resolution=resolution,
                                                   hours=float(inputs.get("hours", 24)))
    hist = log.vehicles[log.vehicles.departure <= date]
    known = with_known(vehicles, get_predictor("stated").fit(hist).predict(vehicles))
    config = LiveConfig(station=station, zone=log.zone, resolution=resolution, restart=inputs.get("restart", "30min"))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "state.sqlite"
        live = LiveStation(SQLiteStore(path))
        live.configure(config)
        rp = DayReplay(live.handle_many, station, known, series, resolution=resolution)
        rp.run(int(inputs.get("restart_at_step", rp.day.steps // 2)))
        live.store.close()
        live = LiveStation(SQLiteStore(path))  # the service restarted from its file
        rp.send = live.handle_many
        out = rp.run()
        kept = len(live.store.events())
        live.store.close()
    return {"delivered_kwh": out.delivered_kwh, "cost": out.cost, "sessions": float(len(known)),
            "events_kept": kept / (out.events - rp.day.steps)}


def rolling_window_case(inputs: dict[str, Any]):
    """The window of kind ``rolling_window``: a bundled real day (inputs: source, date, resolution,
    hours, site, capacity_share), MPC (``horizon``, 30-minute restarts, every arrival planned) run by its windows up to the
    first restart at or after ``at`` (a local clock time), each solved as a flow and committed.
    Returns (day, state, policy, w0, w1)."""
    import pandas as pd

    from .station.model import prepare_day
    from .station.policies import MPC
    from .station.real_days import bundled_sessions
    from .station.schedule import State, solve_window
    from .station.value import session_day_inputs

    log = bundled_sessions(inputs["source"])
    date = pd.Timestamp(inputs["date"]).tz_localize(log.zone)
    resolution = inputs.get("resolution", "1min")
    station, vehicles, series = session_day_inputs(log, date, resolution=resolution, hours=float(inputs.get("hours", 24)),
                                                   site=inputs.get("site"),
                                                   capacity_share=float(inputs.get("capacity_share", 0.5)))
    day = prepare_day(station, vehicles, series, resolution=resolution, past_end="cut")
    v = day.vehicles
    day.vehicles = v = v.assign(v2g=False, need_kwh=v["energy_kwh"].to_numpy(float), delivered_kwh=0.0)
    state = State(ev=np.zeros((len(v), day.steps)), scheduled=np.zeros(len(v), bool),
                  considered_from=v["first_step"].to_numpy(int).copy(), active=(v["status"] != "rejected").to_numpy())
    pol = MPC(horizon=inputs.get("horizon", "3h"), restart="30min", admit="arrival")
    restarts = [int(r) for r in pol.restarts(day)]
    at = (date + pd.Timedelta(inputs["at"]) - day.times[0]) / pd.Timedelta(resolution)
    w0 = min(r for r in restarts if r >= at)
    H = pol.horizon_steps(day)
    seen = np.zeros(len(v), bool)
    starts = [r for r in restarts if r < w0] + [w0]
    for a, b in zip(starts[:-1], starts[1:]):
        win = solve_window(day, state, pol, a, min(a + H, day.steps), seen=seen, use_flow=True)
        pol.commit(day, state, win.rows, win.ev, a, min(a + H, day.steps), b)
    return day, state, pol, w0, min(w0 + H, day.steps)


def window_objective(day, fleet_vehicles, lay, cells, short, terms, w0: int, w1: int) -> float:
    """A window's objective without the site's fixed flows [$]: EV energy at the step prices, the
    early-charging tie-break and the deferred energy at each vehicle's rate (the LP's cost terms)."""
    cell_cost, deferred = terms
    dt = day.dt_h
    kwh = cells * dt
    out = float(day.price[w0:w1][lay["step"]] @ kwh)
    if cell_cost is not None:
        out += float(cell_cost @ kwh)
    if deferred is not None and len(deferred["rows"]):
        energy = np.bincount(lay["veh"], weights=kwh, minlength=len(lay["need"]))
        rows = deferred["rows"]
        out += float(deferred["cost"] @ (lay["need"] - energy - short)[rows])
    return out


def run_rolling_window(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``rolling_window``: one MPC window of a real day from its state mid-day
    (`rolling_window_case`) solved as evopt solves it, a minimum-cost flow. Metrics:
    ``vehicles`` (in the window), ``shortfall_kwh`` (owed energy neither delivered nor left to the rest
    of a stay), ``objective`` (`window_objective`), ``seconds``."""
    import time

    from .station import flow
    from .station.builders import Context, EVFleet

    day, state, pol, w0, w1 = rolling_window_case(scenario["inputs"])
    t0 = time.perf_counter()
    rows = pol.select(day, state, w0)
    sub = pol.window_fleet(day, state, rows, w0, w1)
    ctx = Context(day=day, start=w0, stop=w1)
    fleet = EVFleet(sub)
    lay = fleet.layout(ctx)
    terms = flow.window_terms(pol.builders(day, state, fleet, w0, w1), ctx, lay)
    cells, short, _ = flow.solve_flow(lay, day.price[w0:w1], day.station.capacity_kw, day.dt_h, w1 - w0,
                                      cell_cost=terms[0], deferred=terms[1])
    seconds = time.perf_counter() - t0
    return {"vehicles": float(len(rows)), "shortfall_kwh": float(short.sum()),
            "objective": window_objective(day, sub, lay, cells, short, terms, w0, w1), "seconds": seconds}


#: problem kind -> function(scenario, folder) -> metrics
KINDS: dict[str, Callable[[dict[str, Any], Path], Metrics]] = {
    "epa_population": run_epa_population,
    "thesis_gap": run_thesis_gap,
    "drivetrain": run_drivetrain,
    "table_3_2": run_table_3_2,
    "state_estimation": run_state_estimation,
    "parameter_estimation": run_parameter_estimation,
    "least_squares": run_least_squares,
    "demand": run_demand,
    "station_lp": run_station_lp,
    "rolling_day": run_rolling_day,
    "queue": run_queue_kind,
    "load_sensitivity": run_load_sensitivity,
    "real_trips": run_real_trips,
    "epa_dyno": run_epa_dyno,
    "real_day": run_real_day,
    "battery_side": run_battery_side,
    "fleet": run_fleet,
    "session_predictors": run_session_predictors,
    "session_day": run_session_day,
    "live_day": run_live_day,
    "rolling_window": run_rolling_window,
}


# Runner ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Instance:
    """One zoo instance (a folder)."""

    name: str
    folder: Path
    scenario: dict[str, Any]
    reference: dict[str, Any]

    @property
    def kind(self) -> str:
        return str(self.scenario.get("kind", "?"))


@dataclass(frozen=True)
class CheckResult:
    instance: str
    kind: str
    metric: str
    value: float
    reference: str
    error: float
    passed: bool
    seconds: float


def default_root() -> Path:
    """The zoo folder: ``$EVOPT_PROBLEMS``, else ``problems/`` next to the source tree (a checkout),
    else the first ``problems/`` holding zoo instances in the working directory or a parent of it
    (an installed wheel run inside the repository), else the zoo the wheel ships (``evopt/problems``)."""
    import os

    env = os.environ.get("EVOPT_PROBLEMS")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in [*here.parents, Path.cwd(), *Path.cwd().parents]:
        candidate = parent / "problems"
        if candidate.is_dir() and any(candidate.glob("*/scenario.toml")):
            return candidate
    # an installed wheel carries the zoo inside the package (setup.py's build step)
    packaged = here.parent / "problems"
    if packaged.is_dir() and any(packaged.glob("*/scenario.toml")):
        return packaged
    raise InputError("no problem zoo found: run evopt zoo inside the evopt repository, or pass --root "
                     "(its problems/ folder), or set EVOPT_PROBLEMS")


def discover(root: Path | None = None) -> list[Instance]:
    """Every instance folder under ``root`` (folders whose name starts with ``_`` are skipped)."""
    root = default_root() if root is None else Path(root)
    if not root.is_dir():
        raise InputError(f"problem zoo folder {root} does not exist")
    out = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(("_", "."))):
        scen, ref = folder / "scenario.toml", folder / "reference.toml"
        if not scen.is_file() or not ref.is_file():
            raise InputError(f"zoo instance {folder.name}: needs scenario.toml and reference.toml")
        try:
            out.append(Instance(folder.name, folder, tomllib.loads(scen.read_text()), tomllib.loads(ref.read_text())))
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"zoo instance {folder.name}: invalid TOML: {exc}") from None
    names = {i.name for i in out}
    for inst in out:
        partner = inst.reference.get("paired_with")
        if partner is not None and partner not in names:
            raise InputError(f"zoo instance {inst.name}: paired_with = {partner!r} is not an instance")
    return out


def _metric(metrics: Metrics, name: str, instance: str) -> float:
    if name in metrics:
        return metrics[name]
    if "/" in name:
        num, den = name.split("/", 1)
        return _metric(metrics, num, instance) / _metric(metrics, den, instance)
    raise InputError(f"zoo instance {instance}: metric {name!r} not produced; available: {sorted(metrics)}")


#: how a reference may be obtained; ``how`` in reference.toml must be one of these
HOW = {
    "closed form": "worked by hand from the model's equations (a derivation is given)",
    "hand-worked": "a small case worked by hand, step by step",
    "second formulation": "the same problem formulated and solved separately (numpy, scipy, another solver)",
    "independent re-implementation": "a plain re-implementation of the rule that does not import evopt",
    "independent model": "another program's result on the same inputs (NREL FASTSim)",
    "published table": "a figure printed in the thesis or a public source",
    "statistical": "synthetic data with a known truth, over stated seeds, against a stated bound",
    "consistency check": "evopt's own model inverted on exact data it produced: a check of the "
                         "implementation, not of the model",
    "measured": "real measurements (logged battery energy of real trips), never fitted to the instance's data",
}


def _check(check: dict[str, Any], value: float) -> tuple[str, float, bool]:
    if "value" in check:
        ref = float(check["value"])
        rtol, atol = float(check.get("rtol", 0.0)), float(check.get("atol", 0.0))
        err = abs(value - ref)
        ok = math.isfinite(value) and err <= atol + rtol * abs(ref)
        rel = err / abs(ref) if ref != 0 else err
        tol = f"rtol {rtol:g}" if rtol else f"atol {atol:g}"
        return f"{ref:.6g} ({tol})", rel, ok
    lo, hi = float(check.get("min", -math.inf)), float(check.get("max", math.inf))
    ok = math.isfinite(value) and lo <= value <= hi
    err = max(lo - value, value - hi, 0.0) if math.isfinite(value) else math.inf
    return f"[{lo:g}, {hi:g}]", err, ok


def known_miss_table(instances: list["Instance"] | None = None) -> str:
    """The zoo's known misses as a Markdown table (instance, metric, reference, the band it is
    expected in), from the reference files: what ``problems/README.md`` lists, generated so that it
    cannot drift from them."""
    rows = ["| instance | metric | reference | expected in |", "|---|---|---|---|"]
    for inst in discover() if instances is None else instances:
        for c in inst.reference.get("check", []):
            if c.get("expect") != "miss":
                continue
            ref, _, _ = _check(c, float(c.get("value", c.get("min", 0.0))))
            lo, hi = c["band"]
            rows.append(f"| `{inst.name}` | {c['metric']} | {ref} | [{float(lo):g}, {float(hi):g}] |")
    return "\n".join(rows)


def known_miss_notes(prefix: str, instances: list["Instance"] | None = None, width: int = 110) -> list[str]:
    """One line per known miss whose instance name starts with ``prefix``: the instance, the band its
    value is held in and the first sentence of its reason, from the reference files (what
    ``evopt validate`` prints under each table, so that a miss is explained where it is shown)."""
    import re
    import textwrap

    out = []
    for inst in discover() if instances is None else instances:
        if not inst.name.startswith(prefix):
            continue
        bands = [f"{c['metric']} in [{float(c['band'][0]):g}, {float(c['band'][1]):g}]"
                 for c in inst.reference.get("check", []) if c.get("expect") == "miss"]
        if not bands:
            continue
        reason = " ".join(str(inst.reference.get("reason", "")).split())
        sentences, first = re.split(r"(?<=\.)\s(?=[A-Z(])", reason), ""
        for sentence in sentences:  # enough sentences to say why (some open with the measured values)
            first = f"{first} {sentence}".strip()
            if len(first) >= 120:
                break
        text = f"known miss {inst.name} ({'; '.join(bands)}): {first}"
        out.append(textwrap.fill(text, width, subsequent_indent="    "))
    return out


def validate_reference(inst: "Instance") -> None:
    """Refuse a reference.toml whose checks could not fail or whose label is not one of `HOW`."""
    ref = inst.reference
    how = ref.get("how")
    if how not in HOW:
        raise InputError(f"zoo instance {inst.name}: how = {how!r} must be one of {sorted(HOW)}")
    if how == "statistical" and "seeds" not in inst.scenario and "seed" not in inst.scenario.get("inputs", {}):
        raise InputError(f"zoo instance {inst.name}: a statistical reference must state its seeds "
                         "(inputs.seed, or seeds = {{first, count}})")
    scale = inst.scenario.get("inputs", {}).get("noise_scale")
    if scale is not None and float(scale) != 1.0:
        reason = inst.scenario.get("noise_scale_reason") or inst.scenario.get("inputs", {}).get("noise_scale_reason")
        if not reason or not ref.get("paired_with"):
            raise InputError(f"zoo instance {inst.name}: noise_scale = {scale} is chosen freely: state "
                             "noise_scale_reason in scenario.toml and paired_with (the realistic-noise instance "
                             "held to the thesis's own figure) in reference.toml")
    if "expect_error" in ref:
        return
    checks = ref.get("check", [])
    if not checks:
        raise InputError(f"zoo instance {inst.name}: reference.toml has no [[check]]")
    for c in checks:
        if "metric" not in c or not ({"value", "min", "max"} & set(c)):
            raise InputError(f"zoo instance {inst.name}: every check needs a metric and a value, min or max "
                             f"(a check without a bound cannot fail): {c}")
        if "value" in c and "rtol" not in c and "atol" not in c and float(c["value"]) != float(c["value"]):
            raise InputError(f"zoo instance {inst.name}: check {c['metric']!r} has a NaN value")
    misses = [c for c in checks if c.get("expect") == "miss"]
    if ref.get("expect") == "miss" or misses:
        if not ref.get("reason"):
            raise InputError(f"zoo instance {inst.name}: a known miss must give its reason")
        if not misses:
            raise InputError(f"zoo instance {inst.name}: expect = 'miss' needs at least one check with "
                             "expect = 'miss' and its band = [low, high]")
    for c in misses:
        band = c.get("band")
        if not (isinstance(band, list) and len(band) == 2 and float(band[0]) < float(band[1])):
            raise InputError(f"zoo instance {inst.name}: check {c.get('metric')!r} is a known miss and needs "
                             "band = [low, high], the range it is expected in")


def evaluate(inst: "Instance", metrics: Metrics, seconds: float = 0.0) -> tuple[str, list["CheckResult"]]:
    """The status of an instance from its metrics (see the module docstring for the rules).

    A check marked ``expect = "miss"`` must leave its reference *and* stay inside its ``band``:
    outside the band (or NaN) is ``FAIL``, passing the reference is ``unexpected-pass``.
    """
    validate_reference(inst)
    results, status = [], "pass"
    misses = 0
    for check in inst.reference["check"]:
        value = _metric(metrics, check["metric"], inst.name)
        ref, err, ok = _check(check, value)
        if check.get("expect") == "miss":
            lo, hi = (float(x) for x in check["band"])
            in_band = math.isfinite(value) and lo <= value <= hi
            ref = f"{ref}; known miss, band [{lo:g}, {hi:g}]"
            if ok:
                status = "FAIL" if status == "FAIL" else "unexpected-pass"
            elif not in_band:
                status = "FAIL"
            else:
                misses += 1
            ok = in_band and not ok
        elif not ok:
            status = "FAIL"
        results.append(CheckResult(inst.name, inst.kind, check["metric"], value, ref, err, ok, seconds))
    if status == "pass" and misses:
        status = "known-miss"
    return status, results


def _seeded_metrics(inst: "Instance") -> Metrics:
    """Run an instance once per seed of ``seeds = {first, count}``: metrics ``mean.M``, ``min.M``, ``max.M``."""
    spec = inst.scenario["seeds"]
    if not (isinstance(spec, dict) and {"first", "count"} <= set(spec)):
        raise InputError(f"zoo instance {inst.name}: seeds must be {{first = N, count = K}}")
    runs = []
    for seed in range(int(spec["first"]), int(spec["first"]) + int(spec["count"])):
        scenario = {**inst.scenario, "inputs": {**inst.scenario.get("inputs", {}), "seed": seed}}
        runs.append(KINDS[inst.kind](scenario, inst.folder))
    common = set.intersection(*(set(r) for r in runs))
    out: Metrics = {"seeds": float(len(runs))}
    for name in sorted(common):
        values = np.array([r[name] for r in runs], dtype=float)
        out[f"mean.{name}"], out[f"min.{name}"], out[f"max.{name}"] = (float(values.mean()), float(values.min()),
                                                                       float(values.max()))
    return out


def run_instance(inst: Instance, metrics: Metrics | None = None) -> tuple[str, list[CheckResult]]:
    """Run one instance; returns its status and one result per check. ``metrics`` already computed by
    `instance_metrics` are evaluated as they are (the instance is not run again)."""
    if inst.kind not in KINDS:
        raise InputError(f"zoo instance {inst.name}: unknown kind {inst.kind!r}; known: {sorted(KINDS)}")
    validate_reference(inst)
    start = time.perf_counter()
    expected_error = inst.reference.get("expect_error")
    if expected_error is not None:
        # a degenerate member: the right answer is a clear error saying why
        try:
            KINDS[inst.kind](inst.scenario, inst.folder)
        except InputError as exc:
            ok = expected_error.lower() in str(exc).lower()
            result = CheckResult(inst.name, inst.kind, "raises InputError", float(ok), f"contains {expected_error!r}",
                                 0.0 if ok else 1.0, ok, time.perf_counter() - start)
            return ("pass" if ok else "FAIL"), [result]
        return "FAIL", [CheckResult(inst.name, inst.kind, "raises InputError", 0.0, f"contains {expected_error!r}",
                                    1.0, False, time.perf_counter() - start)]
    if metrics is None:
        metrics = instance_metrics(inst)
    return evaluate(inst, metrics, time.perf_counter() - start)


def instance_metrics(inst: Instance) -> Metrics:
    """The metrics of one instance (its kind's function, over its seeds if it has them)."""
    return _seeded_metrics(inst) if "seeds" in inst.scenario else KINDS[inst.kind](inst.scenario, inst.folder)


def status_ok(status: str) -> bool:
    """Whether a status leaves the zoo green."""
    return status in ("pass", "known-miss")


def run(names: list[str] | None = None, root: Path | None = None) -> pd.DataFrame:
    """Run the zoo (or the named instances) and return one row per check."""
    instances = discover(root)
    if names:
        known = {i.name for i in instances}
        unknown = [n for n in names if n not in known]
        if unknown:
            raise InputError(f"unknown zoo instances {unknown}; see `evopt zoo list`")
        instances = [i for i in instances if i.name in names]
    rows = []
    for inst in instances:
        status, results = run_instance(inst)
        for r in results:
            rows.append({"instance": r.instance, "kind": r.kind, "status": status, "metric": r.metric,
                         "value": r.value, "reference": r.reference, "error": r.error,
                         "check_passed": r.passed, "time_s": r.seconds})
    return pd.DataFrame(rows)
