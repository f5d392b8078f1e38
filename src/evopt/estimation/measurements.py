"""Trip measurements: the table a vehicle logger gives, and a generator with known truth.

A measurement table has ``time_s``, GPS ``speed_mps``, ``wheel_speed_radps`` and ``power_w``
(power applied at the wheels), optional ``grade``; each sensor has a standard deviation
(`SensorNoise`). `synthesize_measurements` makes such a table from the drivetrain
model for a known vehicle, with seeded Gaussian noise and optional gross errors, so that every
estimator can be tested against the truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..vehicles.drivetrain import simulate
from ..errors import InputError
from ..vehicles.vehicle import Vehicle, load_vehicle

MEASUREMENT_COLUMNS = ("time_s", "speed_mps", "wheel_speed_radps", "power_w")


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the sensors (defaults: what a real logger has).

    Attributes
    ----------
    speed_sd_mps
        GPS speed [m/s].
    wheel_speed_rel_sd
        Wheel speed, relative to the reading [-].
    power_rel_sd, power_abs_sd_w
        Power sd = rel x |reading| + abs [-, W].
    """

    speed_sd_mps: float = 0.1
    wheel_speed_rel_sd: float = 0.005
    power_rel_sd: float = 0.02
    power_abs_sd_w: float = 200.0
    #: floor on the wheel-speed sd where the reading is ~0 [rad/s]
    wheel_speed_floor_radps: float = 0.01

    def __post_init__(self) -> None:
        for name in ("speed_sd_mps", "wheel_speed_rel_sd", "power_rel_sd", "power_abs_sd_w",
                     "wheel_speed_floor_radps"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"SensorNoise.{name} = {value!r} must be a finite number >= 0")
        if self.speed_sd_mps == 0 or self.power_abs_sd_w == 0 or self.wheel_speed_floor_radps == 0:
            raise InputError("SensorNoise: absolute standard deviations must be > 0 (weights are 1/variance)")

    def sd(self, frame: pd.DataFrame) -> pd.DataFrame:
        """Per-sample standard deviations of the three sensors for a table of readings."""
        return pd.DataFrame({
            "speed_mps": np.full(len(frame), self.speed_sd_mps),
            "wheel_speed_radps": np.maximum(self.wheel_speed_rel_sd * np.abs(frame["wheel_speed_radps"].to_numpy()),
                                            self.wheel_speed_floor_radps),
            "power_w": self.power_rel_sd * np.abs(frame["power_w"].to_numpy()) + self.power_abs_sd_w,
        })


@dataclass(frozen=True)
class GrossError:
    """A gross error added to the torque-derived power between two times (thesis Fig. 3.15).

    ``torque_nm`` is added to the wheel torque, so power gets torque_nm x wheel speed.
    """

    start_s: float = 44.0
    end_s: float = 50.0
    torque_nm: float = 500.0


@dataclass(frozen=True)
class Measurements:
    """A measurement table with its sensor noise, and the truth when synthesised."""

    table: pd.DataFrame
    noise: SensorNoise = field(default_factory=SensorNoise)
    truth: pd.DataFrame | None = None
    vehicle: Vehicle | None = None
    corrupted: np.ndarray | None = None  #: rows whose power carries a gross error

    @property
    def sd(self) -> pd.DataFrame:
        """Per-sample sensor standard deviations (from the readings)."""
        return self.noise.sd(self.table)


def check_measurements(table: pd.DataFrame, origin: str = "measurements") -> pd.DataFrame:
    """Validate a measurement table; the error names the column and row at fault."""
    if not isinstance(table, pd.DataFrame):
        raise InputError(f"{origin}: expected a DataFrame, got {type(table).__name__}")
    missing = [c for c in MEASUREMENT_COLUMNS if c not in table.columns]
    if missing:
        raise InputError(f"{origin}: missing sensor columns {missing}; found {list(table.columns)}")
    for col in MEASUREMENT_COLUMNS:
        values = pd.to_numeric(table[col], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if bad.any():
            rows = np.flatnonzero(bad)
            raise InputError(f"{origin}: column {col!r} is NaN or not a number at row {table.index[rows[0]]}"
                             + (f" (and {len(rows) - 1} more rows)" if len(rows) > 1 else ""))
    t = table["time_s"].to_numpy(dtype=float)
    if (np.diff(t) <= 0).any():
        k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise InputError(f"{origin}: column 'time_s' does not increase at row {table.index[k]}")
    if len(table) < 3:
        raise InputError(f"{origin}: at least 3 samples are needed, got {len(table)}")
    return table


def synthesize_measurements(vehicle: Vehicle | str, trip: pd.DataFrame | str, *, seed: int,
                            noise: SensorNoise | None = None,
                            gross_errors: list[GrossError] | None = None) -> Measurements:
    """Measurements of a simulated trip, with seeded Gaussian noise and optional gross errors.

    The truth (columns ``torque_nm``, ``wheel_speed_radps``, ``speed_mps``, ``power_w``, per
    sample, and the wheel radius in ``vehicle``) is the drivetrain model's: at sample i, the
    wheel torque and mean wheel speed of step i-1 -> i; speed = wheel speed x r_d and power =
    torque x wheel speed hold exactly for the truth.
    """
    veh = load_vehicle(vehicle)
    noise = SensorNoise() if noise is None else noise
    res = simulate(veh, trip)
    a = res.arrays
    truth = pd.DataFrame({
        "time_s": a["time_s"],
        "torque_nm": a["wheel_torque_nm"],
        "wheel_speed_radps": a["wheel_speed_radps"],
        "speed_mps": a["wheel_speed_radps"] * veh.wheel_radius_m,
        "power_w": a["wheel_torque_nm"] * a["wheel_speed_radps"],
        "accel_mps2": a["accel_mps2"],
        "grade": a["grade"],
    })
    rng = np.random.default_rng(seed)
    sd = noise.sd(truth)
    n = len(truth)
    table = pd.DataFrame({
        "time_s": truth["time_s"],
        "speed_mps": truth["speed_mps"] + rng.normal(0.0, 1.0, n) * sd["speed_mps"],
        "wheel_speed_radps": truth["wheel_speed_radps"] + rng.normal(0.0, 1.0, n) * sd["wheel_speed_radps"],
        "power_w": truth["power_w"] + rng.normal(0.0, 1.0, n) * sd["power_w"],
        "grade": truth["grade"],
    })
    corrupted = np.zeros(n, dtype=bool)
    for err in gross_errors or []:
        rows = (truth["time_s"] >= err.start_s) & (truth["time_s"] <= err.end_s)
        table.loc[rows, "power_w"] += err.torque_nm * truth.loc[rows, "wheel_speed_radps"]
        corrupted |= rows.to_numpy()
    return Measurements(table=table, noise=noise, truth=truth, vehicle=veh, corrupted=corrupted)


def read_measurements(path: str, noise: SensorNoise | None = None) -> Measurements:
    """Read a measurement CSV (``time_s``, ``speed_mps`` or ``speed_kph``, ``wheel_speed_radps``,
    ``power_w`` or ``power_kw``, optional ``grade``) into `Measurements`."""
    from ..checks import read_csv

    table = read_csv(path, "measurement file")
    if "speed_mps" not in table.columns and "speed_kph" in table.columns:
        table["speed_mps"] = pd.to_numeric(table.pop("speed_kph"), errors="coerce") / 3.6
    if "power_w" not in table.columns and "power_kw" in table.columns:
        table["power_w"] = pd.to_numeric(table.pop("power_kw"), errors="coerce") * 1e3
    check_measurements(table, origin=str(path))
    return Measurements(table=table, noise=noise or SensorNoise())
