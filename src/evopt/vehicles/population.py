"""Cars in general: the US EPA battery-electric population, the "chain" defaults fitted on it, and how far
an unfitted prediction can be trusted.

The bundled US EPA Test Car List rows (``data/vehicles/epa_bev_population.csv``: 198 configurations of 25
makes, model years 2011-2023, UDDS and HWFET at the wall) give each car's own coast-down road load, test
weight, motor rating and driven axles. Every row becomes a vehicle on the generic compact drivetrain with
those values ([`population_vehicle`][evopt.vehicles.population.population_vehicle]) and is simulated in test-bench
mode: no HVAC, the road load at
its reference, the dynamometer standby draw (``bench_aux_power_w``). With ``drivetrain_losses="chain"``
the battery energy of a cycle is linear in the three defaults,

    E_batt = E_traction / eta_traction - eta_regen E_recoverable + P_standby t,

where E_traction is the positive wheel energy and E_recoverable the braking energy the driven axles can
recover within the motor envelope and above the low-speed cut-off; [`fit_chain`][evopt.vehicles.population.fit_chain]
fits them by
non-negative least squares on the relative errors at the wall.
[`leave_one_make_out`][evopt.vehicles.population.leave_one_make_out] refits without
each make in turn and predicts that make's cars: the error a car of a make the defaults never saw should
expect, which is what `UNFITTED_SPREAD` reports and [`evopt.predict_demand`][evopt.predict_demand] turns into the
interval of a car with no logs.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

import numpy as np
import pandas as pd
from scipy.optimize import nnls

from ..errors import InputError
from ..units import J_PER_KWH
from .cycles import load_cycle
from .drivetrain import simulate_arrays, trip_arrays
from .vehicle import SHARED_DEFAULTS, Vehicle, load_vehicle

#: EPA drive-system codes -> evopt's traction
DRIVES = {"FWD": "FWD", "RWD": "RWD", "AWD": "4WD", "4WD": "4WD", "4WD(part-time)": "4WD"}
#: the EPA's wall-to-battery link used in the fit (SHARED_DEFAULTS["charger_efficiency"])
CYCLES = ("udds", "hwfet")

#: Relative error of an unfitted car's cycle energy, measured / predicted - 1, over the EPA population
#: with each make predicted by defaults fitted without it
#: ([`leave_one_make_out`][evopt.vehicles.population.leave_one_make_out], both cycles):
#: quantiles 2.5 % / 50 % / 97.5 % and the robust sd of log(measured / predicted). Recomputed from the
#: bundled table by the tests; [`unfitted_interval`][evopt.vehicles.population.unfitted_interval] uses it.
UNFITTED_SPREAD: dict[str, float] = {"q025": -0.1626, "q50": -0.0025, "q975": 0.3168, "robust_sd": 0.0956}


def epa_population(*, include_flagged: bool = False) -> pd.DataFrame:
    """The bundled US EPA battery-electric rows (provenance in ``data/vehicles/SOURCES.md``).

    Parameters
    ----------
    include_flagged
        Keep the rows the table's own quality flags mark (judged data errors, a test value far from
        the label, atypical vehicles); default False.

    Returns
    -------
    DataFrame
        One row per configuration and cycle: make, model, model_year, config_id, etw_kg, a_n,
        b_n_per_mps, c_n_per_mps2, cycle, wall_kwh_per_100km, motor_kw, drive, quality_flag, ...
    """
    with resources.files("evopt").joinpath("data", "vehicles", "epa_bev_population.csv").open("r") as fh:
        table = pd.read_csv(fh)
    if not include_flagged:
        table = table[table.quality_flag.isna()]
    return table.reset_index(drop=True)


def population_vehicle(row: pd.Series | dict, base: Vehicle | str = "generic-compact-ev") -> Vehicle:
    """One EPA row as a vehicle: ``base``'s drivetrain with the row's road load, test weight, motor and axles.

    A negative published B (18 configurations) is kept as 0 with A and C as published (a coast-down
    fit's trade between B and the others; the model needs B >= 0). A missing motor rating keeps
    ``base``'s. The torque limit follows from the rating at ``base``'s base speed.
    """
    veh = load_vehicle(base)
    drive = str(row["drive"])
    if drive not in DRIVES:
        raise InputError(f"EPA row {row.get('config_id', '?')}: drive {drive!r} is not one of {sorted(DRIVES)}")
    kw = float(row["motor_kw"]) if pd.notna(row["motor_kw"]) else veh.motor_max_power_w / 1e3
    power = kw * 1e3
    return veh.replace(name=str(row.get("config_id", "epa-row")), mass_kg=float(row["etw_kg"]),
                       road_load_a_n=float(row["a_n"]), road_load_b_n_per_mps=max(float(row["b_n_per_mps"]), 0.0),
                       road_load_c_n_per_mps2=float(row["c_n_per_mps2"]), motor_max_power_w=power,
                       motor_max_torque_nm=power / veh.motor_base_speed_radps, traction=DRIVES[drive],
                       # HWFET reaches 27 m/s; a car slower than the generic one would only miss the trace
                       top_speed_mps=max(veh.top_speed_mps, 40.0))


def bench(veh: Vehicle) -> Vehicle:
    """``veh`` as on a chassis dynamometer: the bench standby draw instead of the road's."""
    return veh.replace(aux_power_w=SHARED_DEFAULTS["bench_aux_power_w"])


@lru_cache(maxsize=4)
def _features(include_flagged: bool, base: str) -> pd.DataFrame:
    table = epa_population(include_flagged=include_flagged)
    cycles = {c: trip_arrays(load_cycle(c)) for c in CYCLES}
    rows = []
    for _, r in table.iterrows():
        veh = population_vehicle(r, base).replace(drivetrain_losses="chain", eta_traction=1.0, eta_regen=1.0,
                                                  aux_power_w=0.0)
        res = simulate_arrays(veh, *cycles[r.cycle])
        a = res.arrays
        rows.append({"traction_j": float(np.sum(np.maximum(a["wheel_power_w"], 0.0) * a["dt_s"])),
                     "recoverable_j": res.regen_j, "duration_s": res.duration_s, "distance_m": res.distance_m,
                     "trace_miss_count": res.trace_miss_count})
    feats = pd.DataFrame(rows)
    wall_j = table.wall_kwh_per_100km.to_numpy() / 100.0 * feats.distance_m.to_numpy() / 1e3 * J_PER_KWH
    return pd.concat([table, feats], axis=1).assign(wall_j=wall_j)


def population_features(*, include_flagged: bool = False, base: str = "generic-compact-ev") -> pd.DataFrame:
    """[`epa_population`][evopt.vehicles.population.epa_population] with each row's cycle terms [J, s]: traction_j
    (positive wheel energy),
    recoverable_j (what the driven axles can recuperate), duration_s, distance_m, and wall_j (measured)."""
    return _features(include_flagged, base).copy()


def _design(feats: pd.DataFrame, charger_efficiency: float) -> tuple[np.ndarray, np.ndarray]:
    X = np.column_stack([feats.traction_j, -feats.recoverable_j, feats.duration_s]) / charger_efficiency
    return X, feats.wall_j.to_numpy()


def fit_chain(feats: pd.DataFrame, *, charger_efficiency: float = SHARED_DEFAULTS["charger_efficiency"]) -> dict[str, float]:
    """eta_traction, eta_regen and the bench standby draw [W] that fit ``feats`` best (relative errors,
    non-negative least squares, every row weighing the same)."""
    X, y = _design(feats, charger_efficiency)
    if len(y) < 3:
        raise InputError(f"fit_chain: {len(y)} rows cannot fit 3 coefficients")
    theta, _ = nnls(X / y[:, None], np.ones(len(y)))
    if theta[0] <= 0:
        raise InputError("fit_chain: the rows give no traction energy")
    return {"eta_traction": float(1.0 / theta[0]), "eta_regen": float(theta[1]), "bench_aux_power_w": float(theta[2])}


def predict_wall_j(feats: pd.DataFrame, coef: dict[str, float], *,
                   charger_efficiency: float = SHARED_DEFAULTS["charger_efficiency"]) -> np.ndarray:
    """Wall energy of each row [J] with the chain coefficients ``coef``."""
    X, _ = _design(feats, charger_efficiency)
    return X @ np.array([1.0 / coef["eta_traction"], coef["eta_regen"], coef["bench_aux_power_w"]])


def leave_one_make_out(feats: pd.DataFrame | None = None) -> pd.DataFrame:
    """Each make predicted by the chain defaults fitted on the other makes (both cycles).

    Returns ``feats`` with predicted_wall_j, rel_error (predicted / measured - 1) and the coefficients
    of the fit that predicted each row.
    """
    feats = population_features() if feats is None else feats
    out = feats.copy()
    out["predicted_wall_j"] = np.nan
    for key in ("eta_traction", "eta_regen", "bench_aux_power_w"):
        out[key] = np.nan
    for make in feats.make.unique():
        held = (feats.make == make).to_numpy()
        coef = fit_chain(feats[~held])
        out.loc[held, "predicted_wall_j"] = predict_wall_j(feats[held], coef)
        for key, value in coef.items():
            out.loc[held, key] = value
    out["rel_error"] = out.predicted_wall_j / out.wall_j - 1
    return out


def unfitted_spread(table: pd.DataFrame | None = None) -> dict[str, float]:
    """`UNFITTED_SPREAD` computed from a leave-one-make-out table (default: the bundled population)."""
    table = leave_one_make_out() if table is None else table
    ratio = 1.0 / (1.0 + table.rel_error.to_numpy())  # measured / predicted
    log_r = np.log(ratio)
    mad = float(np.median(np.abs(log_r - np.median(log_r))))
    q = np.quantile(ratio - 1.0, [0.025, 0.5, 0.975])
    return {"q025": float(q[0]), "q50": float(q[1]), "q975": float(q[2]), "robust_sd": 1.4826 * mad}


def unfitted_interval(energy_kwh: float | np.ndarray, confidence: float = 0.95,
                      spread: dict[str, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The interval [kWh] of an energy predicted for a car with no logs, from the population spread.

    At 0.95 the empirical 2.5 % and 97.5 % quantiles of measured / predicted over unseen makes
    (``spread``, default `UNFITTED_SPREAD`; `CALIBRATED_SPREAD` for a car calibrated to
    one published figure); at another level the log-normal with the population's robust sd.
    """
    from scipy import stats

    if not 0 < confidence < 1:
        raise InputError(f"confidence = {confidence!r} must be in (0, 1)")
    spread = UNFITTED_SPREAD if spread is None else spread
    e = np.asarray(energy_kwh, dtype=float)
    if abs(confidence - 0.95) < 1e-12:
        return e * (1 + spread["q025"]), e * (1 + spread["q975"])
    z = float(stats.norm.ppf(0.5 + confidence / 2))
    s = spread["robust_sd"]
    return e * np.exp(-z * s), e * np.exp(z * s)


def spread_for(vehicle: Vehicle) -> dict[str, float]:
    """The population spread that applies to a vehicle with no logs: `CALIBRATED_SPREAD` when its
    eta_traction was calibrated to a published figure
    ([`calibrate_to_figure`][evopt.vehicles.population.calibrate_to_figure]), else
    `UNFITTED_SPREAD`."""
    calibrated = str(vehicle.sources.get("eta_traction", "")).startswith(CALIBRATED)
    return CALIBRATED_SPREAD if calibrated else UNFITTED_SPREAD


def epa_population_table(**overrides: object) -> pd.DataFrame:
    """Every unflagged EPA row simulated with evopt's defaults (bench mode), against its measured result.

    ``overrides`` are vehicle fields applied to every car (e.g. ``drivetrain_losses="operating_point"``).
    Columns: make, model, model_year, cycle, motor_kw, drive, wall_kwh_per_100km (measured),
    model_kwh_per_100km, difference_pct (model / measured - 1, in %), within_5pct.
    """
    table = epa_population()
    cycles = {c: trip_arrays(load_cycle(c)) for c in CYCLES}
    model = []
    for _, r in table.iterrows():
        veh = bench(population_vehicle(r))
        veh = veh.replace(**overrides) if overrides else veh
        res = simulate_arrays(veh, *cycles[r.cycle])
        model.append(res.energy_kwh / veh.charger_efficiency / res.distance_km * 100.0)
    out = table[["make", "model", "model_year", "config_id", "cycle", "motor_kw", "drive", "wall_kwh_per_100km"]].copy()
    out["model_kwh_per_100km"] = model
    out["difference_pct"] = 100.0 * (out.model_kwh_per_100km / out.wall_kwh_per_100km - 1.0)
    out["within_5pct"] = out.difference_pct.abs() <= 5.0
    return out


def population_summary(table: pd.DataFrame, error: str = "difference_pct") -> pd.DataFrame:
    """Mean |error|, median error and share within 5 % by cycle, and by cycle and era, motor rating,
    drive, make. ``error`` is the column in % (``difference_pct``), or ``rel_error`` (relative)."""
    t = table.copy()
    t["_e"] = t[error] * (100.0 if error == "rel_error" else 1.0)
    t["era"] = pd.cut(t.model_year, [2010, 2015, 2018, 2020, 2023], labels=["2011-15", "2016-18", "2019-20", "2021-23"])
    t["rating"] = pd.cut(t.motor_kw.fillna(105.0), [0, 120, 200, 300, 450, 5000],
                         labels=["< 120 kW", "120-200 kW", "200-300 kW", "300-450 kW", "> 450 kW"])
    rows = []
    groups = [("all", None), ("era", "era"), ("motor rating", "rating"), ("drive", "drive"), ("make", "make")]
    for by, col in groups:
        for cycle, g in t.groupby("cycle", sort=True):
            parts = [("all", g)] if col is None else list(g.groupby(col, observed=True))
            for name, h in parts:
                rows.append({"by": by, "group": str(name), "cycle": cycle, "rows": len(h),
                             "mae_pct": float(h._e.abs().mean()), "median_pct": float(h._e.median()),
                             "within_5pct": float(100.0 * (h._e.abs() <= 5.0).mean())})
    return pd.DataFrame(rows)


# One published figure ------------------------------------------------------------------------
#: Relative error (measured / predicted - 1) of a car's other cycle once its eta_traction is calibrated
#: to one published cycle figure ([`calibrate_to_figure`][evopt.vehicles.population.calibrate_to_figure]), over the
#: bundled EPA population (each
#: configuration's HWFET fixing its UDDS and the reverse, pooled): quantiles 2.5 / 50 / 97.5 % and the
#: robust sd of the log ratio. Recomputed from the bundled table by the tests
#: ([`calibrated_spread`][evopt.vehicles.population.calibrated_spread]).
CALIBRATED_SPREAD: dict[str, float] = {"q025": -0.0946, "q50": 0.0, "q975": 0.1020, "robust_sd": 0.0516}
#: what vehicle.sources["eta_traction"] says after
#: [`calibrate_to_figure`][evopt.vehicles.population.calibrate_to_figure]
CALIBRATED = "calibrated to a published figure"


def _eta_for(traction_j: float, recoverable_j: float, duration_s: float, battery_j: float, veh: Vehicle) -> float:
    return traction_j / (battery_j + veh.eta_regen * recoverable_j - veh.aux_power_w * duration_s)


def calibrate_to_figure(vehicle: Vehicle | str, cycle: str | pd.DataFrame, wall_kwh_per_100km: float, *,
                        origin: str = "") -> Vehicle:
    """``vehicle`` with the eta_traction that reproduces one published consumption figure.

    A car's own figure on one cycle (an EPA UDDS or HWFET result, a WLTP consumption), at the wall,
    measured on a chassis dynamometer, fixes the one number a published spec sheet lacks: how
    efficient its drivetrain is. The cycle is simulated in test-bench mode; the energy is linear in
    1 / eta_traction, so the value is exact. Over the bundled EPA population one cycle's figure
    predicts the other cycle within `CALIBRATED_SPREAD` (measured), against
    `UNFITTED_SPREAD` without it.

    Parameters
    ----------
    vehicle
        A vehicle (``drivetrain_losses="chain"``) or its name.
    cycle
        The cycle the figure is for: a name (``"udds"``, ``"hwfet"``, ``"wltc_3b"``) or a trip table.
    wall_kwh_per_100km
        The published figure at the wall [kWh/100 km] (charging losses included, as the EPA and WLTP
        state it).
    origin
        Where the figure comes from, kept in ``sources["eta_traction"]``.

    Returns
    -------
    Vehicle
        With ``eta_traction`` calibrated and ``sources["eta_traction"]`` saying so.
    """
    veh = load_vehicle(vehicle)
    if veh.drivetrain_losses != "chain":
        raise InputError(f"calibrate_to_figure: vehicle {veh.name!r} has drivetrain_losses = "
                         f"{veh.drivetrain_losses!r}; the calibration sets eta_traction of the 'chain' losses")
    if isinstance(wall_kwh_per_100km, bool) or not (isinstance(wall_kwh_per_100km, (int, float, np.floating))
                                                    and 3.0 < wall_kwh_per_100km < 200.0):
        raise InputError(f"calibrate_to_figure: wall_kwh_per_100km = {wall_kwh_per_100km!r} must be a consumption "
                         "in kWh/100 km within (3, 200) (is it Wh/km, or MPGe?)")
    test = bench(veh)
    arrays = trip_arrays(cycle)
    res = simulate_arrays(test.replace(eta_traction=1.0), *arrays)
    traction_j = float(np.sum(np.maximum(res.arrays["wheel_power_w"], 0.0) * res.arrays["dt_s"]))
    battery_j = wall_kwh_per_100km / 100.0 * res.distance_m / 1e3 * J_PER_KWH * veh.charger_efficiency
    eta = _eta_for(traction_j, res.regen_j, res.duration_s, battery_j, test)
    if not 0.5 <= eta <= 1.0:
        raise InputError(f"calibrate_to_figure: {wall_kwh_per_100km:g} kWh/100 km on {cycle if isinstance(cycle, str) else 'the trip'} "
                         f"would need eta_traction = {eta:.3g} for vehicle {veh.name!r}, outside [0.5, 1]: is the figure "
                         "for this car, at the wall and unadjusted (not a label's derated value)?")
    note = f"{CALIBRATED}: {wall_kwh_per_100km:g} kWh/100 km on {cycle if isinstance(cycle, str) else 'a trip'}"
    return veh.replace(eta_traction=float(eta), sources={**veh.sources, "eta_traction": note + (f" ({origin})" if origin else "")})


def calibrated_spread(feats: pd.DataFrame | None = None) -> dict[str, float]:
    """`CALIBRATED_SPREAD` from the population: each configuration's eta_traction from one cycle,
    its other cycle predicted (both directions, pooled); also ``mae`` and ``within_5pct`` (share)."""
    feats = population_features() if feats is None else feats
    veh = bench(load_vehicle("generic-compact-ev"))
    eta_ch = veh.charger_efficiency
    by = feats.set_index(["config_id", "cycle"])
    ratios = []
    for cfg in feats.config_id.unique():
        if (cfg, "udds") not in by.index or (cfg, "hwfet") not in by.index:
            continue
        for src, dst in (("hwfet", "udds"), ("udds", "hwfet")):
            a, b = by.loc[(cfg, src)], by.loc[(cfg, dst)]
            eta = _eta_for(a.traction_j, a.recoverable_j, a.duration_s, a.wall_j * eta_ch, veh)
            predicted = (b.traction_j / eta - veh.eta_regen * b.recoverable_j + veh.aux_power_w * b.duration_s) / eta_ch
            ratios.append(b.wall_j / predicted)
    r = np.array(ratios)
    log_r = np.log(r)
    q = np.quantile(r - 1.0, [0.025, 0.5, 0.975])
    err = 1.0 / r - 1.0  # predicted / measured - 1
    return {"q025": float(q[0]), "q50": float(q[1]), "q975": float(q[2]),
            "robust_sd": 1.4826 * float(np.median(np.abs(log_r - np.median(log_r)))),
            "mae": float(np.mean(np.abs(err))), "within_5pct": float(np.mean(np.abs(err) <= 0.05)), "pairs": len(r)}


def cycle_error_correlation(table: pd.DataFrame | None = None) -> float:
    """Correlation across configurations of a car's UDDS and HWFET errors (``rel_error`` of a
    [`leave_one_make_out`][evopt.vehicles.population.leave_one_make_out] table, default the bundled population): near
    1, the errors are the
    cars' own efficiencies, which a car's own figure or logs must tell."""
    table = leave_one_make_out() if table is None else table
    both = table.pivot_table(index="config_id", columns="cycle", values="rel_error").dropna()
    return float(np.corrcoef(both["udds"], both["hwfet"])[0, 1])
