"""Zoo kinds of estimation: states, parameters, least squares, battery-side estimation, fleets."""

from __future__ import annotations

import math
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import fleet
from ..errors import InputError
from ..estimation import estimate_battery_mass, estimate_battery_model, estimate_from_energy, parameters as par
from ..estimation.lsq import solve_weighted
from ..estimation.parameters import IdentifiabilityWarning
from ..estimation.state_estimation import estimate_states
from ..fleet.synthetic import REGEN_CAP_W
from ..io import list_trip_logs, load_trip_log
from ..validation import TUM_I3_MASS_KG
from ..vehicles.drivetrain import simulate
from ..vehicles.vehicle import Vehicle, load_vehicle
from .inputs import Metrics, measurements_input, trip_input, truth_and_prior, vehicle_input


def run_state_estimation(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``state_estimation``: synthetic trip ->
    [`evopt.estimate_states`][evopt.estimation.state_estimation.estimate_states], against the truth."""

    inputs = scenario["inputs"]
    vehicle = vehicle_input(inputs["vehicle"], folder)
    m = measurements_input(inputs, vehicle, folder)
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


    inputs = scenario["inputs"]
    truth, prior = truth_and_prior(inputs, folder)
    stage = inputs["stage"]
    options = dict(inputs.get("options", {}))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", par.IdentifiabilityWarning)
        if stage in ("A", "B"):
            m = measurements_input(inputs, truth, folder)
            fn = par.estimate_road_load if stage == "A" else par.estimate_mass
            est = fn(m, prior, **options)
        elif stage == "C":
            trips = [trip_input(t, folder) for t in inputs["trips"]]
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
