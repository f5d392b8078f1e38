"""Battery-side trip logs: what real users log, read with a stated sign convention.

A [`TripLog`][evopt.io.trip_logs.TripLog] is a DataFrame on a regular grid with ``time_s``, ``speed_mps`` and
``battery_power_w`` (discharge positive: the power the battery gives), and optionally
``altitude_m``, ``ambient_c``, ``hvac_power_w`` (heating + air conditioning, as logged),
``motor_torque_nm``. Logs at 10-20 Hz are reduced to ``dt_s`` (default 1 s) by block means: the
mean of the power over a block is its energy over its length, and the mean speed its distance
over its length, so energy and distance are conserved exactly (not averaged away).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from ..checks import read_csv
from ..errors import InputError

#: the standard columns of a trip log [SI]


@dataclass(frozen=True)
class LogColumns:
    """Which column of a log file is which, with units and the current's sign convention.

    time, speed, voltage, current (or power): column names; ``speed_unit`` "kph" or "mps";
    ``current_sign``: +1 if the logged current is positive when discharging, -1 if negative
    (the TUM i3 logs: about -2 A at standstill); ``power_unit`` "w" or "kw". ``hvac``: columns
    whose sum is the HVAC power, with ``hvac_unit``. ``sep``, ``encoding``: of the file; ``sep=None``
    (the default) sniffs the delimiter from the file's first lines among , ; tab and | and says in
    the log's notes which it used. ``optional``: ``"required"`` (every optional column named here must
    be in the file) or ``"if_present"`` (read those the file has, note those it lacks).
    """

    time: str = "time_s"
    speed: str = "speed_mps"
    speed_unit: str = "mps"
    voltage: str | None = None
    current: str | None = None
    current_sign: int = +1
    power: str | None = "battery_power_w"
    power_unit: str = "w"
    altitude: str | None = None
    ambient: str | None = None
    hvac: tuple[str, ...] = ()
    hvac_unit: str = "w"
    torque: str | None = None
    sep: str | None = None
    encoding: str = "utf-8"
    optional: str = "required"

    def __post_init__(self) -> None:
        if self.speed_unit not in ("kph", "mps"):
            raise InputError(f"LogColumns: speed_unit = {self.speed_unit!r} must be 'kph' or 'mps'")
        if self.current_sign not in (1, -1):
            raise InputError(f"LogColumns: current_sign = {self.current_sign!r} must be +1 or -1")
        if (self.voltage is None) != (self.current is None):
            raise InputError("LogColumns: give voltage and current together (or a power column)")
        if self.voltage is None and self.power is None:
            raise InputError("LogColumns: a log needs battery voltage and current, or battery power")
        if self.optional not in ("required", "if_present"):
            raise InputError(f"LogColumns: optional = {self.optional!r} must be 'required' or 'if_present'")
        if self.sep is not None and (not isinstance(self.sep, str) or len(self.sep) != 1):
            raise InputError(f"LogColumns: sep = {self.sep!r} must be one character, or None to sniff it")


#: the TUM "Battery and Heating Data in Real Driving Cycles" BMW i3 logs (10 Hz, ';', latin-1);
#: battery current is negative when discharging (checked: -2 A at standstill, and its correlation
#: with motor torque is -0.7 to -0.9 on every trip)
TUM_I3 = LogColumns(time="Time [s]", speed="Velocity [km/h]", speed_unit="kph", voltage="Battery Voltage [V]",
                    current="Battery Current [A]", current_sign=-1, power=None, altitude="Elevation [m]",
                    ambient="Ambient Temperature [°C]", hvac=("Heating Power CAN [kW]", "AirCon Power [kW]"),
                    hvac_unit="kw", torque="Motor Torque [Nm]", encoding="latin-1")


@dataclass
class TripLog:
    """A battery-side trip log on a regular grid (see the module docstring)."""

    table: pd.DataFrame
    name: str = "trip"
    notes: list[str] = field(default_factory=list)

    @property
    def energy_kwh(self) -> float:
        """Net battery energy of the trip [kWh] (rectangle rule on block means: exact)."""
        t = self.table
        dt = np.diff(t["time_s"].to_numpy())
        return float(np.sum(t["battery_power_w"].to_numpy()[1:] * dt) / 3.6e6)

    @property
    def distance_km(self) -> float:
        t = self.table
        dt = np.diff(t["time_s"].to_numpy())
        v = t["speed_mps"].to_numpy()
        return float(np.sum(0.5 * (v[1:] + v[:-1]) * dt) / 1e3)

    @property
    def mean_ambient_c(self) -> float | None:
        return float(self.table["ambient_c"].mean()) if "ambient_c" in self.table else None

    def trip(self, *, smooth_s: float = 30.0, max_grade: float = 0.3) -> pd.DataFrame:
        """The speed trace with its road grade, as `evopt.as_trip` takes it (no power signal).

        Loggers quantise altitude (1 m steps) and splice it (TripB02: 25 m at a standstill), so the
        altitude is smoothed over ``smooth_s`` before the grade is taken over the distance driven,
        and the grade is clipped at ``max_grade``; steps shorter than 0.5 m carry no grade.
        """
        t = self.table["time_s"].to_numpy(float)
        v = self.table["speed_mps"].to_numpy(float)
        out = pd.DataFrame({"time_s": t, "speed_mps": v})
        if "altitude_m" not in self.table:
            return out
        width = max(1, int(round(smooth_s / float(np.median(np.diff(t))))))
        alt = self.table["altitude_m"].rolling(width, center=True, min_periods=1).mean().to_numpy(float)
        dist = 0.5 * (v[1:] + v[:-1]) * np.diff(t)
        step = np.clip(np.where(dist > 0.5, np.diff(alt) / np.maximum(dist, 0.5), 0.0), -max_grade, max_grade)
        out["grade"] = np.r_[step[0], 0.5 * (step[1:] + step[:-1]), step[-1]]
        return out


#: evopt's own column names: the bundled logs and any log already in SI; the optional columns
#: (altitude_m, ambient_c, hvac_power_w, motor_torque_nm) are read where the file has them
EVOPT_LOG = LogColumns(altitude="altitude_m", ambient="ambient_c", hvac=("hvac_power_w",), torque="motor_torque_nm",
                       optional="if_present")

#: delimiters a log may use, in the order a tie is broken
DELIMITERS = (",", ";", "\t", "|")


def sniff_delimiter(head: str, origin: str = "log") -> str:
    """The delimiter of a CSV from its first lines: the candidate (`DELIMITERS`) that splits the
    header into the most fields and every following line into as many; an error if none splits it."""
    lines = [ln for ln in head.splitlines()[:50] if ln.strip()]
    if len(lines) > 1 and not head.endswith("\n"):
        lines = lines[:-1]  # the last line of a sample may be cut
    if not lines:
        raise InputError(f"{origin} is empty")
    import csv

    best, best_n = None, 1
    for d in DELIMITERS:
        counts = [len(row) for row in csv.reader(lines, delimiter=d)]
        if counts[0] > best_n and all(c == counts[0] for c in counts[1:]):
            best, best_n = d, counts[0]
    if best is None:
        raise InputError(f"{origin}: cannot tell the delimiter: no one of , ; tab | splits the header and the "
                         "rows alike into two or more fields; give LogColumns(sep=...)")
    return best
_BUNDLED = "bmw_i3_tum"


def list_trip_logs() -> list[str]:
    """Names of the bundled real trip logs (the TUM BMW i3 drives, 1 Hz; provenance in their SOURCES.md)."""
    from importlib import resources

    folder = resources.files("evopt") / "data" / "trips" / _BUNDLED
    return sorted(p.name.split(".")[0] for p in folder.iterdir() if p.name.endswith(".csv.gz"))


def load_trip_log(name: str) -> TripLog:
    """A bundled real trip log by name (see [`list_trip_logs`][evopt.io.trip_logs.list_trip_logs]).

    Parameters
    ----------
    name
        ``"TripA01"`` ... (60 real BMW i3 drives, logged at 10 Hz, bundled as 1 s means).

    Returns
    -------
    TripLog
        The trip's table (time, speed, altitude and grade, battery V and I, ambient temperature as logged), its name and the reader's notes.
    """
    from importlib import resources

    if name not in list_trip_logs():
        raise InputError(f"unknown trip log {name!r}: the bundled logs are {list_trip_logs()[:3]}... "
                         "(evopt.io.list_trip_logs())")
    with resources.as_file(resources.files("evopt") / "data" / "trips" / _BUNDLED / f"{name}.csv.gz") as path:
        table = pd.read_csv(path)
    return TripLog(table=table, name=name, notes=["bundled 1 Hz copy (block means of the 10 Hz log)"])


def _column(frame: pd.DataFrame, name: str, origin: str) -> np.ndarray:
    # headers of real logs carry stray spaces and brackets ("Velocity [km/h]]]"): match leniently
    if name not in frame.columns:
        norm = {str(c).strip().rstrip("]").rstrip(): c for c in frame.columns}
        key = name.strip().rstrip("]").rstrip()
        if key not in norm:
            raise InputError(f"{origin}: missing column {name!r}; found {list(frame.columns)}")
        name = norm[key]
    values = pd.to_numeric(frame[name], errors="coerce").to_numpy(dtype=float)
    return values


def read_trip_log(path: str | Path, columns: LogColumns = TUM_I3, *, dt_s: float = 1.0,
                  name: str | None = None) -> TripLog:
    """Read a battery-side trip log and reduce it to ``dt_s`` (see the module docstring).

    Rows whose time, speed, voltage or current is missing are an error naming the row, except a
    run of missing values at the very end of the log (loggers stop column by column), which is
    dropped and reported in ``notes``. Optional columns (altitude, ambient, HVAC, torque) may have
    gaps: they are interpolated in time and the count is reported.

    Parameters
    ----------
    path
        The log file (CSV, optionally gzipped).
    columns
        Which column is which, with units and the current's sign ([`LogColumns`][evopt.io.trip_logs.LogColumns];
        default the
        TUM BMW i3 logs' layout).
    dt_s
        The step to reduce to [s] (default 1 s: means over each step, so energy is kept).
    name
        The trip's name (default the file's stem).

    Returns
    -------
    TripLog
        The trip's table (time, speed, altitude and grade, battery V and I, ambient temperature as logged), its name and the reader's notes.
    """
    path = Path(path)
    origin = str(path)
    notes: list[str] = []
    sep = columns.sep
    if sep is None:
        sep = sniff_delimiter(_head(path, columns.encoding), f"trip log {path}")
        notes.append(f"delimiter {sep!r} sniffed from the file")
    if path.suffix == ".gz":
        try:
            frame = pd.read_csv(path, sep=sep, encoding=columns.encoding)
        except (OSError, ValueError, UnicodeDecodeError) as exc:
            raise InputError(f"trip log {path} cannot be read: {exc}") from None
    else:
        frame = read_csv(path, "trip log", sep=sep, encoding=columns.encoding)
    if len(frame) < 3:
        raise InputError(f"{origin}: a trip log needs at least 3 rows, got {len(frame)}")
    if columns.optional == "if_present":
        present = {str(c).strip().rstrip("]").rstrip() for c in frame.columns}
        lacking = [c for c in (columns.altitude, columns.ambient, columns.torque, *columns.hvac)
                   if c is not None and c.strip().rstrip("]").rstrip() not in present]
        if lacking:
            notes.append(f"optional columns not in the file: {', '.join(lacking)}")
            drop = set(lacking)
            columns = replace(columns, altitude=None if columns.altitude in drop else columns.altitude,
                              ambient=None if columns.ambient in drop else columns.ambient,
                              torque=None if columns.torque in drop else columns.torque,
                              hvac=tuple(c for c in columns.hvac if c not in drop))
    t = _column(frame, columns.time, origin)
    v = _column(frame, columns.speed, origin) * (1 / 3.6 if columns.speed_unit == "kph" else 1.0)
    if columns.voltage is not None:
        p = columns.current_sign * _column(frame, columns.voltage, origin) * _column(frame, columns.current, origin)
    else:
        p = _column(frame, columns.power, origin) * (1e3 if columns.power_unit == "kw" else 1.0)
    core = {"time_s": t, "speed_mps": v, "battery_power_w": p}
    bad = ~np.isfinite(np.column_stack(list(core.values()))).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        if bad[first:].all():
            notes.append(f"{int(bad.sum())} trailing rows without time, speed or battery power dropped")
        else:
            col = next(k for k, x in core.items() if not np.isfinite(x[first]))
            raise InputError(f"{origin}: column for {col} is missing or not a number at row {first}")
    keep = ~bad
    out = {k: x[keep] for k, x in core.items()}
    optional = {"altitude_m": (columns.altitude, 1.0), "ambient_c": (columns.ambient, 1.0),
                "motor_torque_nm": (columns.torque, 1.0)}
    for key, (col, scale) in optional.items():
        if col is not None:
            out[key] = _column(frame, col, origin)[keep] * scale
    if columns.hvac:
        scale = 1e3 if columns.hvac_unit == "kw" else 1.0
        out["hvac_power_w"] = sum(np.nan_to_num(_column(frame, c, origin)[keep]) for c in columns.hvac) * scale
    for key in ("altitude_m", "ambient_c", "motor_torque_nm"):
        if key in out:
            x = out[key]
            gaps = ~np.isfinite(x)
            if gaps.all():
                del out[key]
                notes.append(f"{key}: no values")
            elif gaps.any():
                out[key] = np.interp(out["time_s"], out["time_s"][~gaps], x[~gaps])
                notes.append(f"{key}: {int(gaps.sum())} missing values interpolated")
    table = pd.DataFrame(out)
    if (np.diff(table.time_s) <= 0).any():
        k = int(np.flatnonzero(np.diff(table.time_s) <= 0)[0]) + 1
        raise InputError(f"{origin}: column {columns.time!r} does not increase at row {k}")
    if (table.speed_mps < -0.5).any():
        k = int(np.flatnonzero(table.speed_mps < -0.5)[0])
        raise InputError(f"{origin}: column {columns.speed!r} is negative at row {k} (reverse gear is not modelled)")
    table["speed_mps"] = table.speed_mps.clip(lower=0.0)
    log = TripLog(table=table, name=name or path.name.split(".")[0], notes=notes)
    return reduce_log(log, dt_s) if dt_s else log


def _head(path: Path, encoding: str, size: int = 65536) -> str:
    """The first ``size`` bytes of a (gzipped) text file, decoded leniently (for sniffing only)."""
    import gzip

    try:
        if path.suffix == ".gz":
            with gzip.open(path, "rb") as fh:
                raw = fh.read(size)
        else:
            with open(path, "rb") as fh:
                raw = fh.read(size)
    except FileNotFoundError:
        raise InputError(f"trip log {path} does not exist") from None
    except IsADirectoryError:
        raise InputError(f"trip log {path} is a directory, not a CSV file") from None
    except (OSError, EOFError) as exc:
        raise InputError(f"trip log {path} cannot be read: {exc}") from None
    return raw.decode(encoding, errors="replace")


def reduce_log(log: TripLog, dt_s: float = 1.0) -> TripLog:
    """``log`` on a grid of ``dt_s`` by block means (energy and distance conserved, see module docstring).

    The rows of a block [k dt, (k+1) dt) are averaged with their own step lengths as weights;
    the block's mean is placed at the block's end, so the rectangle rule over the new grid
    integrates exactly what the original's did. A log already at ``dt_s`` or coarser is returned.
    """
    t = log.table["time_s"].to_numpy()
    step = float(np.median(np.diff(t)))
    if not dt_s > 0:
        raise InputError(f"dt_s = {dt_s!r} must be > 0")
    if step >= dt_s * (1 - 1e-9):
        return log
    # each row i > 0 closes the step (t[i-1], t[i]] and carries that step's values (rectangle rule)
    dt = np.diff(t)
    block = np.floor((t[1:] - t[0]) / dt_s - 1e-9).astype(int)
    n = int(block.max()) + 1
    span = np.bincount(block, weights=dt, minlength=n)
    ok = span > 0
    cols = {}
    for c in log.table.columns:
        if c == "time_s":
            continue
        x = log.table[c].to_numpy()
        if c == "speed_mps":  # distance of a step is its mean speed x dt
            x = 0.5 * (x[1:] + x[:-1])
        else:
            x = x[1:]
        cols[c] = np.bincount(block, weights=x * dt, minlength=n)[ok] / span[ok]
    ends = t[0] + np.cumsum(span)[ok]
    first = {c: float(log.table[c].iloc[0]) for c in log.table.columns if c != "time_s"}
    table = pd.DataFrame({"time_s": np.r_[t[0], ends], **{c: np.r_[first[c], x] for c, x in cols.items()}})
    # block speeds are block means of the step speeds: the mean speed of a step between two new
    # samples is then not the block mean; keep the distance exact by re-deriving sample speeds
    table["speed_mps"] = _speeds_for_distance(table["time_s"].to_numpy(), np.r_[0.0, cols["speed_mps"]],
                                              float(log.table["speed_mps"].iloc[0]))
    return TripLog(table=table, name=log.name, notes=log.notes + [f"reduced from {step:g} s to {dt_s:g} s by block means"])


def _speeds_for_distance(t: np.ndarray, block_mean: np.ndarray, v0: float) -> np.ndarray:
    """Sample speeds whose trapezoid over each block equals the block's mean speed (distance exact).

    v_k = 2 vbar_k - v_(k-1) is exact but oscillates; the smooth choice used here is the mean of
    the neighbouring block means, with the last sample corrected so that the total distance is
    exact (the per-block error is second order in the acceleration change).
    """
    vb = block_mean[1:]
    v = np.empty(len(t))
    v[0] = v0
    v[1:-1] = 0.5 * (vb[:-1] + vb[1:])
    v[-1] = vb[-1]
    dt = np.diff(t)
    dist = float(np.sum(vb * dt))
    approx = float(np.sum(0.5 * (v[1:] + v[:-1]) * dt))
    v[-1] = max(v[-1] + 2 * (dist - approx) / dt[-1], 0.0)
    return np.clip(v, 0.0, None)
