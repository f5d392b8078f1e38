"""The zoo's inputs: vehicles, trips, measurements and station days from an instance's tables or files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import InputError
from ..estimation.measurements import GrossError, SensorNoise, synthesize_measurements
from ..estimation.parameters import apply_estimates
from ..station.model import Station, Storage
from ..units import MPS_PER_KPH
from ..vehicles.cycles import as_trip, load_cycle
from ..vehicles.vehicle import Vehicle, load_vehicle


Metrics = dict[str, float]


def vehicle_input(spec: Any, folder: Path) -> Vehicle:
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


def trip_input(spec: Any, folder: Path) -> pd.DataFrame:
    """A trip from a cycle name, a CSV in the folder, or a generator table.

    Generators: ``{kind = "constant", speed_kph, duration_s, dt_s}``;
    ``{kind = "ramp", points = [[t_s, speed_kph], ...], dt_s}`` (piecewise-linear speed);
    ``{kind = "slice", cycle, start_s, end_s}`` (part of a cycle, time from 0).
    """
    if isinstance(spec, str):
        path = folder / spec
        return load_cycle(path if path.exists() else spec)
    if isinstance(spec, dict) and spec.get("kind") == "slice":
        cyc = trip_input(spec["cycle"], folder)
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


def measurements_input(inputs: dict[str, Any], vehicle: Vehicle, folder: Path):
    """Synthetic measurements: ``seed``, ``noise`` (SensorNoise fields) or ``noise_scale`` (x the
    logger defaults), ``gross_errors`` ([{start_s, end_s, torque_nm}]), ``corrupt`` ([{row, sensor, add}])."""

    if "noise_scale" in inputs:
        k = float(inputs["noise_scale"])
        base = SensorNoise()
        noise = SensorNoise(base.speed_sd_mps * k, base.wheel_speed_rel_sd * k, base.power_rel_sd * k,
                            base.power_abs_sd_w * k, base.wheel_speed_floor_radps * k)
    else:
        noise = SensorNoise(**inputs.get("noise", {}))
    errors = [GrossError(**e) for e in inputs.get("gross_errors", [])]
    m = synthesize_measurements(vehicle, trip_input(inputs["trip"], folder), seed=int(inputs["seed"]), noise=noise,
                                gross_errors=errors or None)
    for c in inputs.get("corrupt", []):
        m.table.loc[int(c["row"]), c["sensor"]] += float(c["add"])
    return m


def truth_and_prior(inputs: dict[str, Any], folder: Path) -> tuple[Vehicle, Vehicle]:
    """``vehicle`` with ``[inputs.truth]`` overrides (the data's) and ``[inputs.prior]`` (the estimator's)."""

    base = vehicle_input(inputs["vehicle"], folder)
    truth = apply_estimates(base, inputs.get("truth", {}))
    return truth, apply_estimates(truth, inputs.get("prior", {}))


def station_inputs(inputs: dict[str, Any], folder: Path):
    """Station, vehicles and series from inline tables or CSVs in the folder."""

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
