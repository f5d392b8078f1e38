"""Input checks shared by every edge of evopt: numbers, times, flags, output paths and strict JSON.

Each check raises `InputError` with one line that names the culprit (the
file, column, row, key or vehicle) and, where it can, the likely fix. Nothing here guesses:

- times are ISO 8601 unless a ``date_format`` or ``dayfirst=True`` is given (``01/02/2025`` is
  never silently read as either 1 February or 2 January);
- a column whose offsets change (a DST day written with ``+01:00`` and ``+02:00``) is converted to
  UTC, then to the time zone of the series it is compared with: the documented conversion;
- naive and time-zone-aware times are never compared: that is an error;
- booleans are ``True``/``False``, ``1``/``0``, ``yes``/``no``, ``y``/``n``, ``true``/``false``
  (any case); a blank is False; anything else is an error, never ``bool("no") == True``.
"""

from __future__ import annotations

import re

import json
import math
import os
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import pandas as pd

from .errors import InputError

_TRUE = {"true", "1", "yes", "y", "t", "1.0"}
_FALSE = {"false", "0", "no", "n", "f", "0.0", ""}


def shown(value: Any) -> str:
    """A value as an error names it: ``NaN`` for a missing number, else its Python repr (no numpy types)."""
    x = value.item() if hasattr(value, "item") else value
    return "NaN" if isinstance(x, float) and math.isnan(x) else repr(x)


def is_number(value: Any) -> bool:
    """Whether ``value`` is a real number (Python or numpy), not a bool and not a string."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def as_float(value: Any, what: str, *, positive: bool = False, nonnegative: bool = False,
             allow_none: bool = False) -> float | None:
    """``value`` as a finite float; ``what`` names it in the error ("Station: slot_kw")."""
    if value is None and allow_none:
        return None
    if not is_number(value) or not math.isfinite(float(value)):
        raise InputError(f"{what} = {value!r} must be a finite number"
                         + (" (a bool is not a number)" if isinstance(value, (bool, np.bool_)) else ""))
    x = float(value)
    if positive and not x > 0:
        raise InputError(f"{what} = {value!r} must be > 0")
    if nonnegative and not x >= 0:
        raise InputError(f"{what} = {value!r} must be >= 0")
    return x


def check_flag(value: Any, what: str) -> bool:
    """A true/false setting: a bool only (``"no"`` or 1 is refused, not read as true)."""
    if not isinstance(value, (bool, np.bool_)):
        raise InputError(f"{what} = {value!r} must be true or false")
    return bool(value)


def check_tou(rows: Any, what: str) -> tuple[tuple[float, float, float], ...]:
    """A time-of-use table: ``[start hour, end hour, price per kWh]`` rows with
    ``0 <= start < end <= 24``, finite prices (a bool is not one), no two rows overlapping, every
    hour of the day covered. The error names the row."""
    if not isinstance(rows, (list, tuple)) or not rows:
        raise InputError(f"{what} must be a non-empty list of [start hour, end hour, price per kWh]")
    out = []
    for k, r in enumerate(rows):
        if not (isinstance(r, (list, tuple)) and len(r) == 3):
            raise InputError(f"{what} row {k} = {r!r}: must be [start hour, end hour, price per kWh]")
        for x, name in zip(r, ("start hour", "end hour", "price")):
            if not is_number(x) or not math.isfinite(float(x)):
                raise InputError(f"{what} row {k} = {list(r)!r}: its {name} {x!r} is not a finite number")
        h0, h1, p = (float(x) for x in r)
        if not 0 <= h0 < h1 <= 24:
            raise InputError(f"{what} row {k} = {list(r)!r}: hours must satisfy 0 <= start < end <= 24")
        out.append((h0, h1, p))
    spans = sorted(out)
    for (a0, a1, _), (b0, b1, _) in zip(spans, spans[1:]):
        if b0 < a1:
            raise InputError(f"{what}: rows [{a0:g}, {a1:g}] and [{b0:g}, {b1:g}] overlap (each hour has one price)")
    edges = [0.0] + [x for a0, a1, _ in spans for x in (a0, a1)] + [24.0]
    gaps = [(a, b) for a, b in zip(edges[::2], edges[1::2]) if b > a]
    if gaps:
        raise InputError(f"{what}: no price from hour {gaps[0][0]:g} to {gaps[0][1]:g} (the rows must cover the day)")
    return tuple(out)


def parse_bool(values: pd.Series, what: str, ids: Sequence[str] | None = None) -> np.ndarray:
    """A column of flags as bools (see the module docstring); the error names the vehicle."""
    out = np.zeros(len(values), dtype=bool)
    for k, x in enumerate(values.tolist()):
        if x is None or (isinstance(x, float) and math.isnan(x)):
            continue
        if isinstance(x, (bool, np.bool_)):
            out[k] = bool(x)
            continue
        text = str(x).strip().lower()
        if text in _TRUE:
            out[k] = True
        elif text not in _FALSE:
            who = f"vehicle {ids[k]!r}" if ids is not None else f"row {k}"
            raise InputError(f"{what} of {who} is {x!r}: not a boolean (use true/false, yes/no or 1/0)")
    return out


def parse_times(values: pd.Series | pd.Index | Sequence, what: str, ids: Sequence[str] | None = None, *,
                dayfirst: bool = False, date_format: str | None = None) -> pd.Series:
    """Timestamps from strings or datetimes (see the module docstring for the rules).

    Returns a datetime64 Series (naive, or time-zone-aware: UTC when the offsets differ).
    """
    s = pd.Series(values).reset_index(drop=True)
    if pd.api.types.is_datetime64_any_dtype(s):
        return s
    given = s.notna() & (s.astype(str).str.strip() != "")
    if s.map(lambda x: isinstance(x, pd.Timestamp)).where(given, True).all():
        return _unify(pd.Series([pd.Timestamp(x) if g else pd.NaT for x, g in zip(s, given)], dtype=object), what)
    text = s.where(given, None).astype(object)
    kwargs: dict[str, Any]
    if date_format is not None:
        kwargs = {"format": date_format}
    elif dayfirst:
        kwargs = {"dayfirst": True, "format": "mixed"}
    else:
        kwargs = {"format": "ISO8601"}
    import warnings

    stripped = text.map(lambda x: None if x is None else str(x).strip())
    try:
        with warnings.catch_warnings():
            # mixed offsets (a DST day) come back as Timestamps with their own offsets: _unify decides
            warnings.simplefilter("ignore", FutureWarning)
            whole = pd.to_datetime(stripped, **kwargs)
        return _unify(pd.Series(list(whole), dtype=object), what)
    except (ValueError, TypeError, OverflowError):
        pass  # a bad element, or offsets that change (pandas refuses them together): one by one
    parsed = []
    for k, x in enumerate(stripped.tolist()):
        if x is None:
            parsed.append(pd.NaT)
            continue
        try:
            parsed.append(pd.to_datetime(x, **kwargs))
        except (ValueError, TypeError, OverflowError):
            who = f"vehicle {ids[k]!r}" if ids is not None else f"row {k}"
            if date_format is not None:
                why = f"it does not match date_format {date_format!r}"
            elif dayfirst:
                why = "not a day-first date such as '31/01/2025 09:00'"
            else:
                why = ("not an ISO 8601 time such as '2025-01-31 09:00'; pass date_format (e.g. '%d/%m/%Y %H:%M') "
                       "or dayfirst=True")
            raise InputError(f"{what} of {who} is {x!r}: {why}") from None
    return _unify(pd.Series(parsed, dtype=object), what)


def _unify(s: pd.Series, what: str) -> pd.Series:
    """One dtype for a column of Timestamps: naive, one zone, or UTC when offsets differ."""
    stamps = [x for x in s if not pd.isna(x)]
    if not stamps:
        return pd.Series(pd.NaT, index=s.index, dtype="datetime64[ns]")
    aware = [x.tzinfo is not None for x in stamps]
    if any(aware) and not all(aware):
        k = aware.index(not aware[0])
        raise InputError(f"{what}: mixes times with and without a time zone ({stamps[0]} and {stamps[k]}); "
                         "give every time an offset, or none")
    if not any(aware):
        return pd.to_datetime(s)
    zones = {str(x.tzinfo) for x in stamps}
    if len(zones) == 1:
        return pd.to_datetime(s)
    return pd.to_datetime(s, utc=True)  # offsets change (a DST day): one instant scale


def align_zone(times: pd.Series | pd.Timestamp, zone, what: str, series_what: str = "the time series"):
    """``times`` (a column, or one time) in the time zone ``zone`` of the series (None: naive);
    mixing aware and naive is an error."""
    one = isinstance(times, pd.Timestamp)
    if not one and len(times) == 0:  # no vehicle, no zone to disagree with
        return pd.Series(pd.DatetimeIndex([], tz=zone), index=times.index, name=times.name)
    tz = times.tzinfo if one else getattr(times.dt, "tz", None)
    if (tz is None) != (zone is None):
        has, lacks = (what, series_what) if tz is not None else (series_what, what)
        raise InputError(f"{has} has a time zone and {lacks} does not: give both time zones (or neither)")
    if tz is None:
        return times
    return times.tz_convert(zone) if one else times.dt.tz_convert(zone)


def _parse_one(value: Any, what: str, kind: type, example: str):
    try:
        out = kind(value)
    except (ValueError, TypeError, OverflowError):
        out = None
    if out is None or pd.isna(out):
        raise InputError(f"{what} = {value!r} is not a {example}")
    return out


def parse_timedelta(value: Any, what: str) -> pd.Timedelta:
    """A duration ("30min", "3h", a Timedelta); the error names the option."""
    return _parse_one(value, what, pd.Timedelta, "duration (e.g. '1min', '15min', '3h')")


def parse_timestamp(value: Any, what: str) -> pd.Timestamp:
    """One time (ISO 8601); the error names the option."""
    if isinstance(value, pd.Timestamp):
        return value
    return _parse_one(value, what, pd.Timestamp, "time (ISO 8601, e.g. '2025-01-31 09:00')")


def check_currency(value: Any, what: str = "currency") -> str | None:
    """A tariff's currency as an ISO 4217 code (three letters, e.g. ``"USD"``, ``"AUD"``), or None."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    if not isinstance(value, str) or not re.fullmatch(r"[A-Za-z]{3}", value.strip()):
        raise InputError(f"{what} = {value!r} must be a three-letter ISO 4217 code such as 'USD', 'EUR' or 'AUD'")
    return value.strip().upper()


def check_solver(name: Any, default: str | None = None) -> str:
    """The cvxpy name of an installed solver (``default`` when ``name`` is None); an unknown or
    missing one is an error, never a silent fallback."""
    import cvxpy as cp

    if name is None and default is not None:
        return default
    installed = cp.installed_solvers()
    if not isinstance(name, str) or name.upper() not in installed:
        raise InputError(f"unknown solver {name!r}: installed solvers are {sorted(installed)}")
    return name.upper()


# Files -----------------------------------------------------------------------------------
def read_csv(path: str | Path, what: str, **kwargs) -> pd.DataFrame:
    """A CSV file, with one clear error for a missing, empty, binary, ragged or mis-encoded file."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{what} {p} is a directory, not a CSV file")
    if not p.exists():
        raise InputError(f"{what} {p} does not exist")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{what} {p} cannot be read: {exc.strerror or exc}") from None
    if p.suffix == ".gz":
        import gzip

        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise InputError(f"{what} {p} is not a readable gzip file ({exc})") from None
    if not raw.strip():
        raise InputError(f"{what} {p} is empty")
    if b"\x00" in raw[:4096]:
        raise InputError(f"{what} {p} is not a text CSV (it has NUL bytes: binary, or UTF-16; save it as UTF-8)")
    encoding = kwargs.get("encoding", "utf-8")
    try:
        text = raw.decode(encoding)
    except UnicodeDecodeError as exc:
        name = "UTF-8" if encoding.lower().replace("-", "") == "utf8" else encoding
        raise InputError(f"{what} {p} is not {name} text (byte {exc.start}); save it as {name}") from None
    import csv

    # pandas silently turns extra leading fields into an index: count the fields ourselves
    width = None
    for line_no, row in enumerate(csv.reader(text.splitlines(), delimiter=kwargs.get("sep", ",")), start=1):
        if not row or all(not f.strip() for f in row):
            continue
        if width is None:
            width = len(row)
        elif len(row) != width:
            raise InputError(f"{what} {p} is ragged: line {line_no} has {len(row)} fields, the header has {width}")
    try:
        import io

        frame = pd.read_csv(io.StringIO(text), **kwargs)
    except pd.errors.ParserError as exc:
        raise InputError(f"{what} {p} is not a regular CSV: {str(exc).strip().splitlines()[-1]}") from None
    except (ValueError, pd.errors.EmptyDataError) as exc:
        raise InputError(f"{what} {p} cannot be read as CSV: {exc}") from None
    return frame


def write_table(frame: pd.DataFrame, path: str | Path, **kwargs: Any) -> Path:
    """Write ``frame`` to ``path`` as CSV (Parquet for a ``.parquet`` name), atomically: into a
    temporary file beside it, then renamed over it. An interrupted run (Ctrl-C, a kill) leaves the
    old file or none, never a truncated one beside complete ones."""
    import os
    import tempfile

    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    try:
        if path.suffix == ".parquet":
            frame.to_parquet(tmp, **kwargs)
        else:
            frame.to_csv(tmp, **kwargs)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def check_output_file(path: str | Path | None, option: str, inputs: Iterable[str | Path | None] = ()) -> Path | None:
    """Check, before any work, that ``path`` can be written and is not one of the inputs."""
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{option} {p} is an existing directory; give a file name")
    for inp in inputs:
        same = inp is not None and (p.resolve() == Path(inp).resolve()
                                    or (p.exists() and Path(inp).exists() and os.path.samefile(p, inp)))
        if same:  # samefile: a hard link is the same file under another name
            raise InputError(f"{option} {p} would overwrite the input {inp}")
    if not p.parent.exists():
        raise InputError(f"{option} {p}: folder {p.parent} does not exist")
    existed = p.exists()
    try:
        with open(p, "a"):
            pass
    except OSError as exc:
        raise InputError(f"{option} {p} cannot be written: {exc.strerror or exc}") from None
    if not existed:
        p.unlink()
    return p


def check_output_dir(path: str | Path | None, option: str) -> Path | None:
    """Check, before any work, that ``path`` is (or can become) a writable folder."""
    if path is None:
        return None
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{option} {p} is an existing file; give a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / ".evopt-write-check"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise InputError(f"{option} {p} cannot be written: {exc.strerror or exc}") from None
    return p


# JSON ------------------------------------------------------------------------------------
def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_plain(v) for v in obj.tolist()]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if obj is None or isinstance(obj, (int, str)):
        return obj
    if obj is pd.NaT:
        return None
    if isinstance(obj, (pd.Timestamp, pd.Timedelta)):
        return obj.isoformat()
    if isinstance(obj, pd.DataFrame):
        return _plain(obj.to_dict(orient="records"))
    if isinstance(obj, pd.Series):
        return _plain(obj.to_dict())
    try:
        if pd.isna(obj):
            return None
    except (TypeError, ValueError):
        pass
    return str(obj)


def strict_json(obj: Any, **kwargs) -> str:
    """JSON text that a strict parser accepts: NaN and infinities become ``null``."""
    return json.dumps(_plain(obj), allow_nan=False, **kwargs)
