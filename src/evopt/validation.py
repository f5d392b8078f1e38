"""Validation against published figures: thesis Table 3.2 and official cycle consumption.

Table 3.2 of the thesis multiplies each car's WLTC class 3b battery consumption [kWh/km] by its
WLTP range and compares the product with the manufacturer's usable battery energy; the thesis's
bar is 5 %. `validate_table` reproduces it with the bundled, cited vehicle data and the
shared defaults (no per-car factor), beside the thesis's own computed figures.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Iterable

import numpy as np
import pandas as pd

from .vehicles.cycles import load_cycle
from .vehicles.drivetrain import simulate_many
from .vehicles.vehicle import Vehicle, load_vehicle

#: Thesis Table 3.2: manufacturer usable kWh, thesis computed kWh, thesis difference %.
THESIS_TABLE_3_2: dict[str, tuple[float, float, float]] = {
    "bmw-i3-120ah": (37.90, 39.20, 3.43),
    "renault-zoe-ze50-r135": (52.00, 52.33, 0.63),
    "nissan-leaf-40kwh": (36.00, 37.60, 4.44),
    "peugeot-e208": (45.00, 46.49, 3.31),
    "tesla-model3-lr-awd": (72.50, 71.60, 1.24),
}

#: The thesis's bar for Table 3.2 [%].
TABLE_3_2_TOLERANCE_PCT = 5.0

_KWH_PER_GALLON_EQUIVALENT = 33.705  # US EPA's MPGe definition
_KM_PER_MILE = 1.609344


def _mpge_to_kwh_per_100km(mpge: float) -> float:
    return _KWH_PER_GALLON_EQUIVALENT / mpge / _KM_PER_MILE * 100.0


#: US EPA label figures (fueleconomy.gov), city (UDDS-based) and highway (HWFET-based), MPGe.
#: Label values are at the wall and include the EPA's 0.7 derating for on-road conditions, so they
#: are not the raw battery-side cycle consumption; `cycle_consumption_table` converts them.
EPA_LABEL_MPGE: dict[str, dict[str, float]] = {
    "bmw-i3-120ah": {"udds": 124.0, "hwfet": 102.0},  # 2019 BMW i3 (120 Ah)
    "nissan-leaf-40kwh": {"udds": 124.0, "hwfet": 99.0},  # 2019 Nissan Leaf (40 kWh)
}
#: label -> raw battery-side: x 0.7 (the EPA derating) x 0.88 (typical level-2 wall-to-battery)
EPA_LABEL_TO_BATTERY = 0.7 * 0.88


def _vehicles(vehicles: Iterable[str | Vehicle] | None) -> list[Vehicle]:
    names = list(THESIS_TABLE_3_2) if vehicles is None else list(vehicles)
    return [load_vehicle(v) for v in names]


def validate_table(vehicles: Iterable[str | Vehicle] | None = None, *, cycle: str = "wltc_3b", bench: bool = True,
                   **overrides: object) -> pd.DataFrame:
    """Reproduce thesis Table 3.2 on WLTC class 3b.

    Parameters
    ----------
    vehicles
        vehicles or their names; default the five thesis cars.
    cycle
        the cycle (default WLTC class 3b, as the thesis).
    bench
        the WLTP range is measured on a chassis dynamometer: simulate in test-bench mode (the
        dynamometer standby draw ``bench_aux_power_w``, no HVAC); False: the road standby draw.
    **overrides
        vehicle fields applied to every car alike (e.g. ``brake_blending="regen_first"``),
        after the bench mode.

    Returns
    -------
    pandas.DataFrame
        One row per car: ``kwh_per_km`` (battery, aux included), ``computed_kwh`` = kWh/km x WLTP
        range, ``difference_pct`` against the manufacturer's usable kWh, the thesis's computed kWh
        and difference, and whether the row is within the thesis's 5 % bar.
    """
    from .vehicles.population import bench as bench_mode

    cars = [bench_mode(v) if bench else v for v in _vehicles(vehicles)]
    cars = [v.replace(**overrides) if overrides else v for v in cars]
    trip = load_cycle(cycle)
    results = simulate_many((car, trip) for car in cars)
    rows = []
    for car, res in zip(cars, results):
        thesis = THESIS_TABLE_3_2.get(car.name)
        battery = car.battery_usable_kwh if car.battery_usable_kwh is not None else (thesis[0] if thesis else None)
        range_km = car.wltp_range_km
        computed = res.kwh_per_km * range_km if range_km is not None else float("nan")
        diff = (computed - battery) / battery * 100.0 if battery else float("nan")
        rows.append({
            "vehicle": car.name,
            "traction": car.traction,
            "wltp_range_km": range_km,
            "battery_usable_kwh": battery,
            "kwh_per_km": res.kwh_per_km,
            "computed_kwh": computed,
            "difference_pct": diff,
            "within_5pct": bool(abs(diff) <= TABLE_3_2_TOLERANCE_PCT),
            "thesis_computed_kwh": thesis[1] if thesis else float("nan"),
            "thesis_difference_pct": thesis[2] if thesis else float("nan"),
            "trace_miss_count": res.trace_miss_count,
        })
    return pd.DataFrame(rows)


#: the thesis's model as its section 3.2 states it (reproduction mode): constant efficiencies, the
#: axle-load braking split, 750 W of auxiliaries, a tyre-only rolling resistance
THESIS_MODEL = {"drivetrain_losses": "constant", "brake_blending": "axle_load", "aux_power_w": 750.0, "f_rc": 0.004}


def thesis_table_3_2_gap(vehicles: Iterable[str | Vehicle] | None = None) -> pd.DataFrame:
    """Why thesis Table 3.2 cannot be reached with the thesis's stated model and the cars' public specs.

    For each car: the thesis model's computed kWh (`THESIS_MODEL`), the thesis's printed figure,
    and what the model would need to print it: the auxiliary power at f_rc 0.004 (``aux_needed_w``,
    negative: no auxiliary load is low enough) and the rolling-resistance constant at 750 W
    (``f_rc_needed``; NaN: none in [0, 0.03] reaches it). One stated model reproduces the table only
    if one setting serves every car.
    """
    from scipy.optimize import brentq

    trip = load_cycle("wltc_3b")
    rows = []
    for car in _vehicles(vehicles):
        thesis = THESIS_TABLE_3_2[car.name]
        rng = car.wltp_range_km

        def kwh(**kw: float) -> float:
            return simulate_many([(car.replace(**{**THESIS_MODEL, **kw}), trip)])[0].kwh_per_km * rng

        e750, e0 = kwh(), kwh(aux_power_w=0.0)
        aux_needed = 750.0 * (thesis[1] - e0) / (e750 - e0)  # the energy is linear in the auxiliary power
        gap = lambda f: kwh(f_rc=f) - thesis[1]  # noqa: E731
        f_needed = brentq(gap, 0.0, 0.03, xtol=1e-7) if gap(0.0) < 0 < gap(0.03) else float("nan")
        rows.append({"vehicle": car.name, "thesis_model_kwh": e750, "thesis_printed_kwh": thesis[1],
                     "model_vs_printed_pct": 100 * (e750 / thesis[1] - 1), "aux_needed_w": aux_needed,
                     "f_rc_needed": f_needed})
    return pd.DataFrame(rows)


def cycle_consumption_table(vehicles: Iterable[str | Vehicle] | None = None,
                            cycles: Iterable[str] = ("udds", "hwfet"), **overrides: object) -> pd.DataFrame:
    """kWh/100 km on UDDS and HWFET (battery side, aux included) beside EPA label figures.

    ``epa_label_kwh_per_100km`` is the published label value (at the wall, derated);
    ``epa_battery_estimate_kwh_per_100km`` = label x `EPA_LABEL_TO_BATTERY`, a rough
    battery-side equivalent. NaN where no official figure exists (cars not sold in the US).
    """
    cars = [v.replace(**overrides) if overrides else v for v in _vehicles(vehicles)]
    rows = []
    for cycle in cycles:
        trip = load_cycle(cycle)
        for car, res in zip(cars, simulate_many((car, trip) for car in cars)):
            mpge = EPA_LABEL_MPGE.get(car.name, {}).get(cycle)
            label = _mpge_to_kwh_per_100km(mpge) if mpge else float("nan")
            rows.append({
                "vehicle": car.name,
                "cycle": cycle,
                "kwh_per_100km": res.kwh_per_km * 100.0,
                "epa_label_kwh_per_100km": label,
                "epa_battery_estimate_kwh_per_100km": label * EPA_LABEL_TO_BATTERY,
            })
    return pd.DataFrame(rows)


# Real trips -------------------------------------------------------------------------------
#: the TUM logging car: a BMW i3 60 Ah, kerb mass 1195 kg (BMW i3 2013 technical data, DIN) + a 75 kg driver
TUM_I3_MASS_KG = 1195.0 + 75.0


def _drive_only(log):
    """A log whose battery power is the drive's alone (the logged HVAC power taken out)."""
    from .io import TripLog

    table = log.table.assign(battery_power_w=log.table.battery_power_w - log.table.hvac_power_w)
    return TripLog(table=table.drop(columns=["hvac_power_w"]), name=log.name, notes=log.notes + ["HVAC taken out"])


def real_trip_table(*, seed: int = 2024, confidence: float = 0.95, vehicle: str = "bmw-i3-120ah",
                    drive_only: bool = False) -> pd.DataFrame:
    """Battery energy of the 60 bundled real BMW i3 trips, predicted from speed, altitude and ambient only.

    Two-fold cross-validation on a seeded split: the trips are shuffled (``seed``) into two halves;
    each half is predicted by the battery-side model
    ([`evopt.estimation.battery_model.estimate_battery_model`][evopt.estimation.battery_model.estimate_battery_model],
    with its default priors) estimated on the other, whose trip-level error comes from leaving each of
    its own trips out. No power signal of a predicted trip is used. Beside it, the unfitted default
    model: the bundled ``vehicle`` at the logging car's mass, simulated on the same trace at the
    logged ambient temperature (evopt's defaults: the chain losses, the road standby draw, HVAC and
    the road load from the ambient temperature).

    ``drive_only``: the logged HVAC power is taken out of every log (the drive's energy alone), the
    estimator runs with ``hvac="off"`` and the default model without its HVAC law; the trip whose HVAC
    channel logs more than the battery gave (TripA06) is left out.

    Columns: trip, fold, ambient_c, mean_speed_kph, distance_km, energy_kwh (measured), predicted_kwh,
    low_kwh, high_kwh, covered, rel_error, default_kwh, default_rel_error.
    """
    # the same split is asked for by the zoo, the docs and the CLI in one process: computed once
    return _real_trip_table(int(seed), float(confidence), str(vehicle), bool(drive_only)).copy()


@lru_cache(maxsize=64)
def _real_trip_table(seed: int, confidence: float, vehicle: str, drive_only: bool) -> pd.DataFrame:
    """The uncached `real_trip_table`."""
    from .estimation.battery_model import estimate_battery_model
    from .vehicles.drivetrain import simulate_arrays
    from .io import list_trip_logs, load_trip_log

    logs = [load_trip_log(n) for n in list_trip_logs()]
    veh = load_vehicle(vehicle).replace(mass_kg=TUM_I3_MASS_KG)
    hvac = "on"
    if drive_only:
        logs = [_drive_only(log) for log in logs if log.table.hvac_power_w.mean() < log.table.battery_power_w.mean()]
        veh = veh.replace(hvac_heating_w_per_k=0.0, hvac_cooling_w_per_k=0.0)
        hvac = "off"
    order = np.random.default_rng(seed).permutation(len(logs))
    folds = [order[: len(logs) // 2], order[len(logs) // 2:]]
    rows = []
    for k, test in enumerate(folds):
        train = folds[1 - k]
        model = estimate_battery_model([logs[i] for i in train], veh, confidence=confidence, hvac=hvac)
        for i in test:
            log = logs[i]
            pred = model.predict(log, confidence=confidence)
            # the default model sees the log's grade from its smoothed altitude (TripLog.trip)
            tt = log.trip()
            default = simulate_arrays(veh, tt.time_s.to_numpy(float), tt.speed_mps.to_numpy(float),
                                      tt.grade.to_numpy(float), np.zeros(len(tt)),
                                      ambient_c=log.table.ambient_c.to_numpy(float))
            dur_h = (log.table.time_s.iloc[-1] - log.table.time_s.iloc[0]) / 3600
            rows.append({"trip": log.name, "fold": k, "ambient_c": log.mean_ambient_c,
                         "mean_speed_kph": log.distance_km / dur_h, "distance_km": log.distance_km,
                         "energy_kwh": log.energy_kwh, "predicted_kwh": pred["energy_kwh"], "low_kwh": pred["low_kwh"],
                         "high_kwh": pred["high_kwh"], "default_kwh": default.energy_kwh,
                         "implausible_flags": sum(v.startswith("implausible") for v in model.flags.values())})
    table = pd.DataFrame(rows).sort_values("trip").reset_index(drop=True)
    table["covered"] = (table.low_kwh <= table.energy_kwh) & (table.energy_kwh <= table.high_kwh)
    table["rel_error"] = table.predicted_kwh / table.energy_kwh - 1
    table["default_rel_error"] = table.default_kwh / table.energy_kwh - 1
    return table


#: the seeds of the real-trip splits every statistical figure is reported over
SPLIT_SEEDS = tuple(range(10))


def real_trip_splits(seeds: Iterable[int] = SPLIT_SEEDS, *, drive_only: bool = False) -> pd.DataFrame:
    """`real_trip_table` over several seeded two-fold splits: one row per seed with mae_pct,
    mean_error_pct, coverage_pct, the fitted models' implausibility flags (both folds) and the unfitted default's mae and
    mean error; summarise with ``.agg(["mean", "min", "max"])``."""
    rows = []
    for seed in seeds:
        t = real_trip_table(seed=seed, drive_only=drive_only)
        rows.append({"seed": seed, "trips": len(t), "mae_pct": 100 * t.rel_error.abs().mean(),
                     "mean_error_pct": 100 * t.rel_error.mean(), "coverage_pct": 100 * t.covered.mean(),
                     "implausible_flags": int(t.groupby("fold").implausible_flags.first().sum()),
                     "default_mae_pct": 100 * t.default_rel_error.abs().mean(),
                     "default_mean_error_pct": 100 * t.default_rel_error.mean()})
    return pd.DataFrame(rows)


def real_trip_summary(table: pd.DataFrame) -> pd.DataFrame:
    """Mean absolute and mean error, interval coverage, by ambient-temperature and mean-speed bins and overall."""
    t = table.assign(ambient_bin=pd.cut(table.ambient_c, [-40, 5, 15, 25, 50], labels=["< 5 C", "5-15 C", "15-25 C", "> 25 C"]),
                     speed_bin=pd.cut(table.mean_speed_kph, [0, 30, 45, 300], labels=["< 30 km/h", "30-45 km/h", "> 45 km/h"]))
    out = []
    for by, groups in (("all", [("all", t)]), ("ambient", t.groupby("ambient_bin", observed=True)),
                       ("mean speed", t.groupby("speed_bin", observed=True))):
        for name, g in groups:
            out.append({"by": by, "bin": str(name), "trips": len(g), "mae_pct": 100 * g.rel_error.abs().mean(),
                        "mean_error_pct": 100 * g.rel_error.mean(), "coverage_pct": 100 * g.covered.mean(),
                        "default_mae_pct": 100 * g.default_rel_error.abs().mean(),
                        "default_mean_error_pct": 100 * g.default_rel_error.mean()})
    return pd.DataFrame(out)


def real_trip_hvac_floor(*, heat_below_c: float = 18.0, cool_above_c: float = 24.0) -> dict:
    """How well any model can do on the bundled real trips from the ambient temperature alone.

    The logs carry the heating and air-conditioning power, which a prediction may not use. Each
    trip's mean HVAC power [W] is predicted, leaving that trip out, by the same law the models use
    (a base plus W/K below ``heat_below_c`` and above ``cool_above_c``, fitted by ordinary least
    squares on the other trips); the error of that HVAC energy, relative to the trip's whole
    battery energy, is what a perfect drive model would still miss by. Trips whose logged HVAC
    energy exceeds their battery energy (a broken channel) are left out and counted.

    Returns mae (relative), mae_winter (ambient below 10 degC), mae_summer, trips, excluded.
    """
    from .io import list_trip_logs, load_trip_log

    rows = []
    for name in list_trip_logs():
        t = load_trip_log(name).table
        dt = np.diff(t.time_s.to_numpy(float))
        hvac_j = float(np.sum(t.hvac_power_w.to_numpy(float)[1:] * dt))
        energy_j = float(np.sum(t.battery_power_w.to_numpy(float)[1:] * dt))
        rows.append((t.ambient_c.mean(), hvac_j / dt.sum(), dt.sum(), hvac_j, energy_j))
    amb, hvac_w, dur, hvac_j, energy_j = (np.array(c) for c in zip(*rows))
    ok = hvac_j < energy_j
    X = np.column_stack([np.ones(len(amb)), np.maximum(heat_below_c - amb, 0), np.maximum(amb - cool_above_c, 0)])
    err = np.full(len(amb), np.nan)
    for i in np.flatnonzero(ok):
        train = ok.copy()
        train[i] = False
        coef, *_ = np.linalg.lstsq(X[train], hvac_w[train], rcond=None)
        err[i] = (X[i] @ coef * dur[i] - hvac_j[i]) / energy_j[i]
    e = np.abs(err[ok])
    return {"mae": float(e.mean()), "mae_winter": float(np.abs(err[ok & (amb < 10)]).mean()),
            "mae_summer": float(np.abs(err[ok & (amb >= 10)]).mean()), "trips": int(ok.sum()),
            "excluded": int((~ok).sum())}


# US EPA dynamometer ------------------------------------------------------------------------
#: the EPA rows' test vehicles -> the bundled car whose drivetrain stands in for them
EPA_BASE = {"BMW": "bmw-i3-120ah", "Nissan": "nissan-leaf-40kwh", "Tesla": "tesla-model3-lr-awd"}
#: kWh per US gallon of gasoline equivalent (the EPA's MPGe definition)
KWH_PER_GALLON_E = 33.705
M_PER_MILE = 1609.344


def epa_road_load_table() -> pd.DataFrame:
    """The bundled US EPA Test Car List rows (coast-down A, B, C; test mass; unadjusted dyno results).

    Columns: vehicle, model_year, a_n, b_n_per_mps, c_n_per_mps2, test_mass_kg, udds_mpge, hwfet_mpge
    (the unadjusted charge-depleting results at the wall, mean over the configurations a row lists),
    source, notes. Provenance: ``data/vehicles/SOURCES.md``.
    """
    import re
    from importlib import resources

    with resources.files("evopt").joinpath("data", "vehicles", "epa_test_car_road_load.csv").open("r") as fh:
        table = pd.read_csv(fh)

    def mean_of(pattern: str, text: str) -> float:
        found = re.search(pattern + r" ([\d.]+)(?:/([\d.]+))?", text)
        return float(np.mean([float(x) for x in found.groups() if x])) if found else float("nan")

    table["udds_mpge"] = [mean_of("CD-UDDS", n) for n in table.notes]
    table["hwfet_mpge"] = [mean_of("CD-HWY", n) for n in table.notes]
    return table


def epa_dyno_table(**overrides) -> pd.DataFrame:
    """Each EPA row simulated on UDDS and HWFET with its own road load and test mass, at the wall.

    The bundled car gives the drivetrain (efficiencies, envelope, traction); the road load and
    mass are the EPA's; the standby draw is the dynamometer's (``bench_aux_power_w``, test-bench
    mode); the battery energy is divided by the charger efficiency. Columns: vehicle,
    model_year, cycle, wall_kwh_per_100km, epa_kwh_per_100km, difference_pct. ``overrides`` are
    vehicle fields applied to every car alike.
    """
    from .vehicles.drivetrain import simulate
    from .vehicles.population import bench

    rows = []
    for r in epa_road_load_table().itertuples():
        base = load_vehicle(EPA_BASE[r.vehicle.split()[0]])
        veh = bench(Vehicle.from_coastdown(base, r.a_n, r.b_n_per_mps, r.c_n_per_mps2, test_mass_kg=r.test_mass_kg))
        veh = veh.replace(**overrides) if overrides else veh
        for cycle, mpge in (("udds", r.udds_mpge), ("hwfet", r.hwfet_mpge)):
            res = simulate(veh, cycle)
            wall = res.energy_kwh / veh.charger_efficiency / res.distance_km * 100
            epa = KWH_PER_GALLON_E / mpge / (M_PER_MILE / 1000) * 100
            rows.append({"vehicle": r.vehicle.split(";")[0], "model_year": r.model_year.split(" (")[0], "cycle": cycle,
                         "wall_kwh_per_100km": wall, "epa_kwh_per_100km": epa, "difference_pct": 100 * (wall / epa - 1)})
    return pd.DataFrame(rows)


def epa_dyno_cross_table() -> pd.DataFrame:
    """Each EPA row of the three-car file with its eta_traction calibrated to one cycle's measured result,
    predicting the other cycle
    ([`evopt.vehicles.population.calibrate_to_figure`][evopt.vehicles.population.calibrate_to_figure]).

    Columns: vehicle, model_year, calibrated_on, cycle (predicted), wall_kwh_per_100km,
    epa_kwh_per_100km, difference_pct, eta_traction.
    """
    from .vehicles.drivetrain import simulate
    from .vehicles.population import bench, calibrate_to_figure

    rows = []
    for r in epa_road_load_table().itertuples():
        base = load_vehicle(EPA_BASE[r.vehicle.split()[0]])
        veh = Vehicle.from_coastdown(base, r.a_n, r.b_n_per_mps, r.c_n_per_mps2, test_mass_kg=r.test_mass_kg)
        epa = {c: KWH_PER_GALLON_E / m / (M_PER_MILE / 1000) * 100 for c, m in (("udds", r.udds_mpge),
                                                                               ("hwfet", r.hwfet_mpge))}
        for src, dst in (("hwfet", "udds"), ("udds", "hwfet")):
            cal = calibrate_to_figure(veh, src, epa[src], origin="EPA Test Car List")
            res = simulate(bench(cal), dst)
            wall = res.energy_kwh / cal.charger_efficiency / res.distance_km * 100
            rows.append({"vehicle": r.vehicle.split(";")[0], "model_year": r.model_year.split(" (")[0],
                         "calibrated_on": src, "cycle": dst, "wall_kwh_per_100km": wall,
                         "epa_kwh_per_100km": epa[dst], "difference_pct": 100 * (wall / epa[dst] - 1),
                         "eta_traction": cal.eta_traction})
    return pd.DataFrame(rows)
