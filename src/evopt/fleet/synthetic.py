"""A synthetic fleet with known truth, for tests and benchmarks of the scale-out.

Each vehicle's true battery-side parameters are drawn around a base set (seeded by the fleet's
seed and the vehicle's index, so a vehicle's data do not depend on the fleet's size), and each
trip's battery power is the battery-side model's own
([`evopt.estimation.battery_model`][evopt.estimation.battery_model]) on a
standard cycle at a random ambient temperature, plus Gaussian noise. The estimator must invert it:
a consistency check of the implementation and of the scale-out, not of the model. The generator
has no friction braking: estimate with ``friction_decel_mps2`` above any deceleration (9 m/s^2)
and ``regen_cap_w`` = `REGEN_CAP_W`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..estimation.battery_model import PARAMETERS, regressor_columns, trip_steps
from ..units import G_MPS2
from ..vehicles.cycles import load_cycle
from ..vehicles.vehicle import load_vehicle

#: the base truth (a compact car's battery side) the vehicles are drawn around
BASE = pd.Series({"sigma": 1.08, "road_load_a_n": 140.0, "road_load_b_n_per_mps": 2.5, "road_load_c_n_per_mps2": 0.40,
                  "copper_w_per_nm2": 0.15, "conversion_loss": 0.05, "base_w": 350.0, "heating_w_per_k": 150.0,
                  "cooling_w_per_k": 120.0, "warmup_j_per_k": 4.0e4, "cold_loss_per_k": 0.0,
                  "payload_kg": 80.0})
#: the recuperation limit of the synthetic cars [W]
REGEN_CAP_W = 60e3
CYCLES = ("wltc_3b", "udds", "hwfet", "us06", "nedc")


def write_synthetic_fleet(folder: str | Path, vehicles: int = 10, trips: int = 10, *, seed: int = 0,
                          vehicle: str = "bmw-i3-120ah", noise_w: float = 500.0, spread: float = 0.1) -> pd.DataFrame:
    """Write a fleet folder (one sub-folder of Parquet trips per vehicle) and return the truth.

    Parameters
    ----------
    folder
        Where to write (created); ``vehicles.csv`` (the prior of each vehicle) and ``truth.csv``
        are written at its top.
    vehicles, trips
        How many vehicles, and trips per vehicle.
    seed
        The fleet's seed; vehicle k's data come from (seed, k) alone.
    vehicle
        The base vehicle (mass, wheel, gear) of every vehicle.
    noise_w
        Sd of the Gaussian noise on each 1 s battery power sample [W].
    spread
        Relative sd of each vehicle's parameters around `BASE`.

    Returns
    -------
    DataFrame
        ``vehicle_id`` and the true parameters of each vehicle.
    """
    if not (isinstance(vehicles, int) and vehicles >= 1 and isinstance(trips, int) and trips >= 3):
        raise InputError(f"vehicles = {vehicles!r} must be >= 1 and trips = {trips!r} >= 3 (integers)")
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    veh = load_vehicle(vehicle)
    cycles = {c: load_cycle(c) for c in CYCLES}
    truths = []
    for k in range(vehicles):
        rng = np.random.default_rng([seed, k])
        truth = BASE * np.exp(rng.normal(0.0, spread, len(BASE)))
        truth["sigma"] = 1.0 + (BASE["sigma"] - 1.0) * np.exp(rng.normal(0.0, spread))
        vid = f"ev{k:05d}"
        out = root / vid
        out.mkdir(exist_ok=True)
        # ambient temperatures stratified over -5..35 degC, so that heating and cooling are both seen
        ambients = rng.permutation(-5.0 + 40.0 * (np.arange(trips) + rng.uniform(0, 1, trips)) / trips)
        for j in range(trips):
            trip = cycles[CYCLES[int(rng.integers(len(CYCLES)))]]
            ambient = float(ambients[j])
            table = trip[["time_s", "speed_mps"]].assign(
                altitude_m=200 + 20 * np.sin(trip.time_s / 200 + rng.uniform(0, 6.3)), ambient_c=ambient)
            s = trip_steps(table)
            power = regressor_columns(s, veh, truth) @ truth.reindex(PARAMETERS).to_numpy() + veh.mass_kg * G_MPS2 * s.sin * s.v
            power = np.maximum(power, -REGEN_CAP_W) + rng.normal(0.0, noise_w, len(power))
            table.assign(battery_power_w=np.r_[power[0], power]).to_parquet(out / f"trip-{j:03d}.parquet", index=False)
        truths.append({"vehicle_id": vid, **truth.to_dict()})
    pd.DataFrame({"vehicle_id": [t["vehicle_id"] for t in truths], "vehicle": vehicle}).to_csv(root / "vehicles.csv",
                                                                                               index=False)
    truth_table = pd.DataFrame(truths)
    truth_table.to_csv(root / "truth.csv", index=False)
    return truth_table


def synthetic_station_day(name: str, vehicles: int, *, seed: int = 0, share: float = 0.15,
                          policy: str = "offline"):
    """A one-minute day 09:00-22:00 with ``vehicles`` random arrivals and a binding capacity.

    Capacity ``share`` x vehicles x 7 kW; stays of 1-5 h; demands of 2-12 kWh that every stay can
    deliver at its slot's power; a daily price curve on 5-minute steps. Seeded: the same (name,
    vehicles, seed) gives the same day.
    """
    from ..station.model import Station
    from .days import StationDay

    rng = np.random.default_rng([seed, vehicles, *name.encode()])
    t0 = pd.Timestamp("2025-01-31 09:00")
    steps = 780
    idx = pd.date_range(t0, periods=steps // 5, freq="5min")
    hours = np.arange(len(idx)) * 5 / 60
    price = 0.15 + 0.1 * np.sin(hours / 13 * 2 * np.pi) + rng.uniform(-0.02, 0.02, len(idx))
    series = pd.DataFrame({"price_per_kwh": price, "load_kw": 200.0, "pv_kw": 0.0}, index=idx)
    start = rng.integers(0, steps - 120, vehicles)
    stay = np.minimum(rng.integers(60, 300, vehicles), steps - start)
    table = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(vehicles)],
                          "arrival": t0 + pd.to_timedelta(start, "min"),
                          "departure": t0 + pd.to_timedelta(start + stay, "min"),
                          "energy_kwh": np.minimum(rng.uniform(2, 12, vehicles), 7.0 * stay / 60 * 0.9)})
    station = Station(slots=vehicles, slot_kw=7.0, capacity_kw=share * vehicles * 7.0, name=name)
    return StationDay(name, station, table, series, {"policy": policy, "progress": False})
