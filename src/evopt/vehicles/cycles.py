"""Drive cycles and trips: bundled standard cycles, user tables and GPS fixes.

A *trip* is a DataFrame with columns ``time_s`` [s, strictly increasing], ``speed_mps`` [m/s,
>= 0], ``grade`` [rise/run] and ``wind_mps`` [m/s, head wind positive: it adds to the air
speed]. `as_trip` turns any accepted table into one and checks it, naming the row at fault.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..units import G_MPS2, MPS_PER_KPH

#: Bundled cycles: name -> file under evopt/data/cycles (provenance in SOURCES.md there).
CYCLES: dict[str, str] = {
    "wltc_3b": "wltc_3b.csv",
    "udds": "udds.csv",
    "hwfet": "hwfet.csv",
    "us06": "us06.csv",
    "nedc": "nedc.csv",
    "tsdc_42648": "tsdc_trip_42648_graded.csv",
}
_ALIASES = {"wltc": "wltc_3b", "wltp": "wltc_3b", "wltc3b": "wltc_3b", "ftp72": "udds"}
_RENAME = {"cycSecs": "time_s", "cycMps": "speed_mps", "cycGrade": "grade", "mps": "speed_mps"}

#: Faster than any road vehicle (540 km/h): a unit error (km/h named m/s) or a bad fix.
MAX_PLAUSIBLE_SPEED_MPS = 150.0
#: A trace that asks for more than 2 g is a logging error, not driving.
MAX_PLAUSIBLE_ACCEL_MPS2 = 2.0 * G_MPS2


def list_cycles() -> list[str]:
    """Names of the bundled cycles."""
    return sorted(CYCLES)


def is_bundled_cycle(name: str) -> bool:
    """Whether ``name`` names a bundled cycle (or one of its aliases, e.g. ``"wltp"``)."""
    text = str(name).lower()
    return _ALIASES.get(text, text) in CYCLES


def load_cycle(name_or_path: str | Path | pd.DataFrame) -> pd.DataFrame:
    """A bundled cycle by name (``"wltc_3b"``, ``"udds"``, ...) or a trip CSV by path, as a trip."""
    if isinstance(name_or_path, pd.DataFrame):
        return as_trip(name_or_path)
    text = str(name_or_path)
    key = _ALIASES.get(text.lower(), text.lower())
    if key in CYCLES:
        with resources.as_file(resources.files("evopt") / "data" / "cycles" / CYCLES[key]) as path:
            frame = pd.read_csv(path)
        return as_trip(frame, origin=f"cycle {key!r}")
    path = Path(text)
    if path.is_dir():
        raise InputError(f"trip file {path} is a directory, not a CSV file")
    if not path.is_file():
        raise InputError(f"unknown cycle {text!r}: not a bundled cycle {list_cycles()} nor a CSV file")
    from ..checks import read_csv

    frame = read_csv(path, "trip file")
    if {"lat", "lon"} <= set(frame.columns):
        return trip_from_gps(frame, origin=str(path))
    return as_trip(frame, origin=str(path))


def _row_error(origin: str, column: str, mask: np.ndarray, why: str, frame_index: pd.Index) -> InputError:
    rows = np.flatnonzero(mask)
    first = frame_index[rows[0]]
    more = f" (and {len(rows) - 1} more rows)" if len(rows) > 1 else ""
    return InputError(f"{origin}: column {column!r} {why} at row {first}{more}")


def as_trip(
    frame: pd.DataFrame,
    *,
    origin: str = "trip",
    max_accel_mps2: float = MAX_PLAUSIBLE_ACCEL_MPS2,
) -> pd.DataFrame:
    """Check and normalise a trip table.

    Accepts ``time_s`` and ``speed_mps`` or ``speed_kph`` (or ``speed_kmh``), optional ``grade``
    (rise/run) or ``altitude_m`` (grade from altitude over distance), optional ``wind_mps``.
    FASTSim's ``cycSecs``/``cycMps``/``cycGrade`` are accepted too. Returns a new DataFrame with
    exactly ``time_s, speed_mps, grade, wind_mps`` (float64, default RangeIndex).
    """
    if not isinstance(frame, pd.DataFrame):
        raise InputError(f"{origin}: expected a pandas DataFrame, got {type(frame).__name__}")
    df = frame.rename(columns={k: v for k, v in _RENAME.items() if k in frame.columns})
    if "speed_mps" not in df.columns:
        for kph in ("speed_kph", "speed_kmh"):
            if kph in df.columns:
                df = df.assign(speed_mps=pd.to_numeric(df[kph], errors="coerce") * MPS_PER_KPH)
                break
    missing = [c for c in ("time_s", "speed_mps") if c not in df.columns]
    if missing:
        raise InputError(
            f"{origin}: missing columns {missing}; found {list(frame.columns)}. A trip needs time_s and "
            "speed_mps (or speed_kph), optionally grade or altitude_m, and wind_mps"
        )
    if len(df) < 2:
        raise InputError(f"{origin}: a trip needs at least 2 rows, got {len(df)}")

    def column(name: str) -> np.ndarray:
        values = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if bad.any():
            raise _row_error(origin, name, bad, "is NaN, infinite or not a number", df.index)
        return values

    t = column("time_s")
    v = column("speed_mps")
    dt = np.diff(t)
    if (dt <= 0).any():
        raise _row_error(origin, "time_s", np.r_[False, dt <= 0], "does not increase", df.index)
    if (v < 0).any():
        raise _row_error(origin, "speed_mps", v < 0, "is negative", df.index)
    accel = np.diff(v) / dt
    too_fast = np.abs(accel) > max_accel_mps2
    if too_fast.any():
        k = int(np.flatnonzero(too_fast)[0])
        raise InputError(
            f"{origin}: implausible acceleration {accel[k]:.1f} m/s^2 between rows {df.index[k]} and "
            f"{df.index[k + 1]} (limit {max_accel_mps2:.1f} m/s^2); is speed in km/h but named speed_mps?"
        )
    fast = v > MAX_PLAUSIBLE_SPEED_MPS
    if fast.any():
        raise _row_error(origin, "speed_mps", fast, f"is above {MAX_PLAUSIBLE_SPEED_MPS:g} m/s, faster than any road "
                         "vehicle (is it km/h? name the column speed_kph)", df.index)
    if "grade" in df.columns:
        grade = column("grade")
    elif "altitude_m" in df.columns:
        alt = column("altitude_m")
        _check_altitude(origin, alt, 0.5 * (v[1:] + v[:-1]) * dt, df.index)
        grade = grade_from_altitude(t, v, alt)
    else:
        grade = np.zeros_like(t)
    if (np.abs(grade) > 1.0).any():
        raise _row_error(origin, "grade", np.abs(grade) > 1.0, "is steeper than 100 % (rise/run)", df.index)
    wind = column("wind_mps") if "wind_mps" in df.columns else np.zeros_like(t)
    return pd.DataFrame({"time_s": t, "speed_mps": v, "grade": grade, "wind_mps": wind})


def _check_altitude(origin: str, altitude_m: np.ndarray, step_m: np.ndarray, index: pd.Index) -> None:
    """Refuse an altitude step no road has: more than 10 m and steeper than 50 % over its distance."""
    rise = np.abs(np.diff(altitude_m))
    spike = (rise > 10.0) & (rise > 0.5 * step_m)
    if spike.any():
        k = int(np.flatnonzero(spike)[0]) + 1
        raise InputError(f"{origin}: column 'altitude_m' jumps {altitude_m[k] - altitude_m[k - 1]:+.0f} m at row "
                         f"{index[k]} over {step_m[k - 1]:.0f} m travelled: a spike, not a road; remove or correct it")


def grade_from_altitude(time_s: np.ndarray, speed_mps: np.ndarray, altitude_m: np.ndarray,
                        *, min_step_m: float = 1.0) -> np.ndarray:
    """Road grade (rise/run) at each sample from altitude over travelled distance.

    Steps shorter than ``min_step_m`` (standing, creeping) carry no usable slope; their grade is
    carried over from the neighbouring moving samples.
    """
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (speed_mps[1:] + speed_mps[:-1]) * np.diff(time_s))])
    ddist = np.diff(dist)
    dalt = np.diff(altitude_m)
    step_grade = np.where(ddist >= min_step_m, dalt / np.maximum(ddist, min_step_m), np.nan)
    grade = np.concatenate([step_grade, step_grade[-1:]])
    series = pd.Series(grade).ffill().bfill().fillna(0.0)
    return series.to_numpy()


def haversine_m(lat1: np.ndarray, lon1: np.ndarray, lat2: np.ndarray, lon2: np.ndarray) -> np.ndarray:
    """Great-circle distance between points given in degrees [m] (mean Earth radius 6371 km)."""
    phi1, phi2 = np.radians(lat1), np.radians(lat2)
    dphi = phi2 - phi1
    dlmb = np.radians(lon2 - lon1)
    h = np.sin(dphi / 2) ** 2 + np.cos(phi1) * np.cos(phi2) * np.sin(dlmb / 2) ** 2
    return 2.0 * 6_371_000.0 * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))


def trip_from_gps(frame: pd.DataFrame, *, smooth_s: float = 5.0, origin: str = "GPS trip") -> pd.DataFrame:
    """A trip from GPS fixes (``time_s``, ``lat``, ``lon``, optional ``altitude_m``).

    Speed is haversine distance over time, smoothed by a centred moving average over about
    ``smooth_s`` seconds (GPS position noise differentiates into large speed noise); grade is
    the smoothed altitude over distance.
    """
    missing = [c for c in ("time_s", "lat", "lon") if c not in frame.columns]
    if missing:
        raise InputError(f"{origin}: missing columns {missing}; GPS fixes need time_s, lat, lon (altitude_m optional)")
    cols = {}
    for name in ("time_s", "lat", "lon") + (("altitude_m",) if "altitude_m" in frame.columns else ()):
        values = pd.to_numeric(frame[name], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if bad.any():
            raise _row_error(origin, name, bad, "is NaN or not a number", frame.index)
        cols[name] = values
    t = cols["time_s"]
    if (np.diff(t) <= 0).any():
        raise _row_error(origin, "time_s", np.r_[False, np.diff(t) <= 0], "does not increase", frame.index)
    if (np.abs(cols["lat"]) > 90).any():
        raise _row_error(origin, "lat", np.abs(cols["lat"]) > 90, "is outside [-90, 90] degrees", frame.index)
    if (np.abs(cols["lon"]) > 180).any():
        raise _row_error(origin, "lon", np.abs(cols["lon"]) > 180, "is outside [-180, 180] degrees", frame.index)
    step = haversine_m(cols["lat"][:-1], cols["lon"][:-1], cols["lat"][1:], cols["lon"][1:])
    step_speed = step / np.diff(t)
    jump = step_speed > MAX_PLAUSIBLE_SPEED_MPS
    if jump.any():
        k = int(np.flatnonzero(jump)[0]) + 1
        raise InputError(f"{origin}: GPS fix at row {frame.index[k]} (columns 'lat', 'lon') jumps {step[k - 1]:.0f} m "
                         f"from the previous one in {np.diff(t)[k - 1]:g} s ({step_speed[k - 1]:.0f} m/s, above "
                         f"{MAX_PLAUSIBLE_SPEED_MPS:g} m/s): a bad fix; remove or correct it")
    if "altitude_m" in cols:
        _check_altitude(origin, cols["altitude_m"], np.r_[step, 0.0][:-1], frame.index)
    # a step's speed belongs to its midpoint; sample speeds are the mean of the two adjacent steps
    speed = np.concatenate([[step_speed[0]], 0.5 * (step_speed[1:] + step_speed[:-1]), [step_speed[-1]]])
    window = max(1, int(round(smooth_s / float(np.median(np.diff(t))))))
    speed = pd.Series(speed).rolling(window, center=True, min_periods=1).mean().to_numpy()
    out = {"time_s": t, "speed_mps": speed}
    if "altitude_m" in cols:
        alt = pd.Series(cols["altitude_m"]).rolling(window, center=True, min_periods=1).mean().to_numpy()
        out["grade"] = grade_from_altitude(t, speed, alt)
    return as_trip(pd.DataFrame(out), origin=origin)
