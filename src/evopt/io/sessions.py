"""Readers for real charging-session logs into evopt's vehicles table, with a per-row report.

Two formats:

- [`read_acn`][evopt.io.sessions.read_acn]: ACN-Data JSON (the Caltech Adaptive Charging Network's API records: a
list,
  or a dict with ``_items``). Times are RFC 1123 strings in GMT; each record's ``timezone`` is
  the site's, and the table is in that zone. The driver's own inputs (``userInputs``; the latest
  revision counts) become ``requested_kwh``, ``requested_departure``, ``miles_requested``,
  ``wh_per_mile`` and ``minutes_available``, with ``user_id`` (the account; None for a guest), and
  ``done_charging`` (doneChargingTime: when the car stopped drawing, inside the stay, else NaT). A
  ``label`` and ``deadline`` mark the requested departure when it is before the car actually left.
- [`read_dundee`][evopt.io.sessions.read_dundee]: the Dundee City Council CSV (one row per charging event: CP ID,
  Connector, Start/End Date dd/mm/yyyy and Time in local UK time, Total kWh, Site, Model).

Both return a [`SessionLog`][evopt.io.sessions.SessionLog]: ``vehicles`` (the rows kept, in evopt's columns:
vehicle_id,
arrival, departure, energy_kwh, max_kw, port, label, deadline) and ``report`` (one row per input
row that was refused or changed, with the row number, the session id and the reason). Nothing is
dropped silently: every input row is either in ``vehicles`` or in ``report`` as refused.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..checks import is_number
from ..errors import InputError

#: a session is on a DC port if its mean power exceeds this [kW] (no AC Level 2 port exceeds 7.7 kW
#: single-phase or ~19 kW three-phase in North America; 22 kW in Europe)
DC_MEAN_KW = 20.0
#: the power of an ACN Level 2 port [kW] (the ACN's EVSEs: 6.6 kW, 32 A at 208 V less the
#: pilot's margin; Lee, Li, Low 2019) and of its DC fast charger [kW]
ACN_L2_KW, ACN_DC_KW = 6.6, 50.0
#: the fastest port of each kind [kW]: an AC port at 80 A and 240 V, a DC charger of today
PORT_CEILING_KW = {"l2": 19.2, "dc": 350.0}
#: the largest energy a session can plausibly deliver [kWh]
MAX_SESSION_KWH = 250.0


@dataclass
class SessionLog:
    """Sessions read from a log: the vehicles table and what was refused or changed, row by row.

    Attributes
    ----------
    vehicles
        Evopt's vehicles table (see the module docstring)
    report
        Columns row (0-based position in the input), vehicle_id, action ("refused" or "kept,
        changed"), reason
    source
        The file
    zone
        The site's time zone.
    """

    vehicles: pd.DataFrame
    report: pd.DataFrame
    source: str
    zone: str | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def refused(self) -> pd.DataFrame:
        return self.report[self.report.action == "refused"]

    def port_groups(self) -> list:
        """The port groups the sessions use, each with the most sessions seen on it at once and its power."""
        from ..station.model import PortGroup

        v = self.vehicles
        groups = []
        for port, rows in v.groupby("port", sort=True):
            events = np.concatenate([np.ones(len(rows)), -np.ones(len(rows))])
            times = np.concatenate([pd.DatetimeIndex(rows.arrival).as_unit("ns").asi8,
                                    pd.DatetimeIndex(rows.departure).as_unit("ns").asi8])
            order = np.lexsort((events, times))  # a departure frees its port before an arrival at the same time
            peak = int(np.cumsum(events[order]).max())
            groups.append(PortGroup(str(port), max(peak, 1), float(rows.max_kw.max())))
        return groups

    def day(self, date, *, hours: float = 24.0) -> pd.DataFrame:
        """The sessions arriving on a local ``date`` (a day of ``hours`` from local midnight)."""
        start = pd.Timestamp(date)
        start = start.tz_localize(self.zone) if start.tz is None and self.zone else start
        end = start + pd.Timedelta(hours=hours)
        v = self.vehicles
        return v[(v.arrival >= start) & (v.arrival < end)].reset_index(drop=True)

    def summary(self) -> dict:
        return {"source": self.source, "rows": int(len(self.vehicles) + (self.report.action == "refused").sum()),
                "kept": int(len(self.vehicles)), "refused": int((self.report.action == "refused").sum()),
                "changed": int((self.report.action == "kept, changed").sum())}


def _report_frame(rows: list[tuple]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=["row", "vehicle_id", "action", "reason"])


# ACN-Data -------------------------------------------------------------------------------------
def read_acn(path: str | Path, *, energy: str = "delivered", l2_kw: float = ACN_L2_KW,
             dc_kw: float = ACN_DC_KW) -> SessionLog:
    """ACN-Data sessions (JSON) as a vehicles table (the module docstring lists what is refused and
    what is changed, and why).

    Parameters
    ----------
    path
        An ACN-Data API JSON file (``_items`` or a list of sessions), optionally gzipped.
    energy
        ``"delivered"`` (default: kWhDelivered, what the car took, so that the logged stay can
        deliver it) or ``"requested"`` (the driver's kWhRequested; a session without one is refused).
    l2_kw, dc_kw
        Port powers [kW]. A space is a DC port if any of its sessions' mean power was above
        ``DC_MEAN_KW`` (what no Level 2 port delivers); the rest are Level 2.

    Returns
    -------
    SessionLog
        The vehicles table, the per-row report and the port groups.
    """
    if energy not in ("delivered", "requested"):
        raise InputError(f"read_acn: energy = {energy!r} must be 'delivered' or 'requested'")
    path = Path(path)
    items = _acn_items(path)
    report: list[tuple] = []
    rows = []
    zones = set()
    seen: dict[str, int] = {}
    for k, rec in enumerate(items):
        row = _acn_record(rec, k, energy, seen, report)
        if row is not None:
            zones.add(rec.get("timezone"))
            rows.append(row)
    zones.discard(None)
    if len(zones) > 1:
        raise InputError(f"{path}: sessions from several time zones {sorted(zones)}: read one site at a time")
    zone = next(iter(zones)) if zones else None
    if not rows:
        return SessionLog(vehicles=_empty_vehicles(), report=_report_frame(report), source=str(path), zone=zone)
    vehicles, notes = _acn_vehicles(pd.DataFrame(rows), zone, energy, l2_kw, dc_kw, report)
    return SessionLog(vehicles=vehicles, report=_report_frame(sorted(report, key=lambda r: r[0])), source=str(path),
                      zone=zone, notes=notes)


def _acn_items(path: Path) -> list:
    """The session records of an ACN-Data JSON file (optionally gzipped)."""
    try:
        data = path.read_bytes()
        if path.suffix == ".gz":
            import gzip

            data = gzip.decompress(data)
        raw = json.loads(data.decode("utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (UnicodeDecodeError, json.JSONDecodeError, OSError, EOFError) as exc:
        raise InputError(f"{path}: not ACN-Data JSON ({type(exc).__name__}: {exc})") from None
    items = raw.get("_items") if isinstance(raw, dict) else raw
    if not isinstance(items, list):
        raise InputError(f"{path}: expected a list of session records (or a dict with '_items')")
    return items


def _acn_time(text, k: int, sid, name: str, report: list, needed: bool = True):
    """An RFC 1123 GMT time; None if absent, NaT (and a report row) if unreadable."""
    if text in (None, ""):
        return None
    try:
        return pd.Timestamp(pd.to_datetime(text, format="%a, %d %b %Y %H:%M:%S GMT", utc=True))
    except (ValueError, TypeError):
        # a session needs its connection and disconnection; a bad optional time is left out
        report.append((k, sid, "refused" if needed else "kept, changed",
                       f"{name} {text!r} is not an RFC 1123 GMT time" + ("" if needed else ": left out")))
        return pd.NaT


def _acn_record(rec, k: int, energy: str, seen: dict, report: list) -> dict | None:
    """One session record checked: its row, or None with the reason in ``report``."""
    if not isinstance(rec, dict):
        report.append((k, None, "refused", f"record is a {type(rec).__name__}, not an object"))
        return None
    sid = rec.get("sessionID")
    if not sid:
        report.append((k, None, "refused", "no sessionID"))
        return None
    sid = str(sid)
    if sid in seen:
        report.append((k, sid, "refused", f"duplicate sessionID (first at row {seen[sid]})"))
        return None
    seen[sid] = k
    arr = _acn_time(rec.get("connectionTime"), k, sid, "connectionTime", report)
    dep = _acn_time(rec.get("disconnectTime"), k, sid, "disconnectTime", report)
    if arr is pd.NaT or dep is pd.NaT:
        return None
    if arr is None or dep is None:
        report.append((k, sid, "refused", f"no {'connectionTime' if arr is None else 'disconnectTime'}"))
        return None
    if dep <= arr:
        report.append((k, sid, "refused", f"disconnectTime {dep} is not after connectionTime {arr}"))
        return None
    delivered = rec.get("kWhDelivered")
    if not isinstance(delivered, (int, float)) or isinstance(delivered, bool) or not np.isfinite(delivered) \
            or delivered < 0:
        report.append((k, sid, "refused", f"kWhDelivered = {delivered!r} is not a number >= 0"))
        return None
    if delivered > MAX_SESSION_KWH:
        report.append((k, sid, "refused", f"kWhDelivered = {delivered:g} is more than a session delivers "
                                          f"({MAX_SESSION_KWH:g} kWh)"))
        return None
    inputs = [u for u in (rec.get("userInputs") or []) if isinstance(u, dict)]
    latest = max(inputs, key=lambda u: str(_acn_time(u.get("modifiedAt"), k, sid, "modifiedAt", report, False)
                                           or "")) if inputs else None
    requested = latest.get("kWhRequested") if latest else None
    req_dep = _acn_time(latest.get("requestedDeparture"), k, sid, "requestedDeparture", report, False) \
        if latest else None
    if len(inputs) > 1:
        report.append((k, sid, "kept, changed", f"{len(inputs)} revisions of the driver's inputs: the latest counts"))
    if energy == "requested":
        if requested is None:
            report.append((k, sid, "refused", "no kWhRequested from the driver (energy='requested')"))
            return None
        if not (is_number(requested) and np.isfinite(requested) and 0 <= requested <= MAX_SESSION_KWH):
            report.append((k, sid, "refused", f"kWhRequested = {requested!r} is not a number in "
                                              f"[0, {MAX_SESSION_KWH:g}] kWh (energy='requested')"))
            return None
    done = _acn_time(rec.get("doneChargingTime"), k, sid, "doneChargingTime", report, False)

    def number(key):
        x = latest.get(key) if latest else None
        return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) else np.nan

    user = rec.get("userID")
    return {"row": k, "vehicle_id": sid, "arrival": arr, "departure": dep, "delivered_kwh": float(delivered),
            "requested_kwh": number("kWhRequested"),
            "requested_departure": req_dep if isinstance(req_dep, pd.Timestamp) else pd.NaT,
            "miles_requested": number("milesRequested"), "wh_per_mile": number("WhPerMile"),
            "minutes_available": number("minutesAvailable"),
            "user_id": str(user) if user not in (None, "") else None,
            "space": str(rec.get("spaceID", "")),
            # a done time outside the stay is a logging artefact: the car drew until it left
            "done_charging": done if isinstance(done, pd.Timestamp) and arr < done <= dep else pd.NaT}


def _acn_vehicles(t: pd.DataFrame, zone: str | None, energy: str, l2_kw: float, dc_kw: float, report: list
                  ) -> tuple[pd.DataFrame, list[str]]:
    """The kept sessions as a vehicles table: local times, ports (DC where a space's mean power says so),
    energies, powers, deadlines; what cannot have happened refused, what was changed reported."""
    for col in ("arrival", "departure", "requested_departure", "done_charging"):
        t[col] = pd.to_datetime(t[col], utc=True)
        if zone:
            t[col] = t[col].dt.tz_convert(zone)
    hours = (t.departure - t.arrival) / pd.Timedelta(hours=1)
    mean_kw = t.delivered_kwh / hours
    dc_spaces = set(t.space[mean_kw > DC_MEAN_KW])
    t["port"] = np.where(t.space.isin(dc_spaces), "dc", "l2")
    t["max_kw"] = np.where(t.port == "dc", dc_kw, l2_kw)
    t["energy_kwh"] = t.delivered_kwh if energy == "delivered" else t.requested_kwh
    # what the port can deliver in the stay: a logged energy beyond it is a logging error or a
    # faster port than stated; scheduled at the port's power it would be short by construction
    room = t.max_kw * hours
    absurd = (mean_kw > t.port.map(PORT_CEILING_KW)).to_numpy()
    for i in np.flatnonzero(absurd):
        report.append((int(t.row.iat[i]), t.vehicle_id.iat[i], "refused",
                       f"{t.delivered_kwh.iat[i]:.3f} kWh in {hours.iat[i] * 60:.1f} min is a mean power of "
                       f"{mean_kw.iat[i]:.0f} kW, more than any {t.port.iat[i].upper()} port delivers "
                       f"({PORT_CEILING_KW[t.port.iat[i]]:g} kW)"))
    t, hours, room = t[~absurd].reset_index(drop=True), hours[~absurd].reset_index(drop=True), room[~absurd].reset_index(drop=True)
    # a logged energy beyond the port happened: the port was faster than stated. A driver's request
    # beyond it did not: the port stays as it is and the schedule says what it could not serve
    over = (t.energy_kwh > room + 1e-9) & (energy == "delivered")
    for i in np.flatnonzero(over.to_numpy()):
        report.append((int(t.row.iat[i]), t.vehicle_id.iat[i], "kept, changed",
                       f"energy {t.energy_kwh.iat[i]:.3f} kWh is more than {t.max_kw.iat[i]:g} kW x the "
                       f"{hours.iat[i]:.2f} h stay ({room.iat[i]:.3f} kWh): max_kw raised to "
                       f"{t.energy_kwh.iat[i] / hours.iat[i]:.2f} kW, the mean power it took"))
    t["max_kw"] = np.where(over, t.energy_kwh / hours * (1 + 1e-9), t.max_kw)
    t["label"] = t.requested_departure.notna() & (t.requested_departure < t.departure) \
        & (t.requested_departure > t.arrival)
    t["deadline"] = t.requested_departure.where(t.label)
    no_input = t.requested_kwh.isna()
    for i in np.flatnonzero(no_input.to_numpy()):
        report.append((int(t.row.iat[i]), t.vehicle_id.iat[i], "kept, changed", "no driver inputs: unlabelled"))
    vehicles = t[["vehicle_id", "arrival", "departure", "energy_kwh", "max_kw", "port", "label", "deadline",
                  "delivered_kwh", "requested_kwh", "requested_departure", "miles_requested", "wh_per_mile",
                  "minutes_available", "done_charging", "user_id", "space", "row"]].reset_index(drop=True)
    return vehicles, [f"{len(dc_spaces)} DC space(s) {sorted(dc_spaces)} (mean power above {DC_MEAN_KW:g} kW)"]


def _empty_vehicles() -> pd.DataFrame:
    return pd.DataFrame({"vehicle_id": pd.Series(dtype=object), "arrival": pd.Series(dtype="datetime64[ns, UTC]"),
                         "departure": pd.Series(dtype="datetime64[ns, UTC]"), "energy_kwh": pd.Series(dtype=float),
                         "max_kw": pd.Series(dtype=float), "port": pd.Series(dtype=object),
                         "label": pd.Series(dtype=bool)})


# Dundee -----------------------------------------------------------------------------------------
DUNDEE_COLUMNS = ("Charging event", "CP ID", "Connector", "Start Date", "Start Time", "End Date", "End Time",
                  "Total kWh", "Site", "Model")
#: charger power by the words of the Model column when it names no kW (APT "Rapid" units: 50 kW DC)
DUNDEE_RAPID_KW = 50.0


def _charger_kw(model: str) -> float:
    found = re.search(r"(\d+(?:\.\d+)?)\s*kW", model or "", re.IGNORECASE)
    if found:
        return float(found.group(1))
    if "rapid" in (model or "").lower():
        return DUNDEE_RAPID_KW
    return float("nan")


def read_dundee(path: str | Path, *, zone: str = "Europe/London", site: str | None = None) -> SessionLog:
    """Dundee City Council charging events (CSV) as a vehicles table.

    Refused, each with its reason: a missing start, end or energy; an end not after the start (in
    absolute time); a negative energy; an energy above what the charger can deliver in the stay
    (``Model``'s kW x the stay, +10 %) or above any session's; an event that overlaps an earlier one
    on the same connector. ``port`` is the charger type (``rapid`` at 50 kW DC or more, else
    ``ac<kW>``), ``max_kw`` its power.

    Parameters
    ----------
    path
        The council's CSV export, optionally gzipped.
    zone
        The time zone the log's day-first local times are in (default Europe/London). A time that
        does not exist (the spring clock change) is moved forward, an ambiguous one (autumn) is taken
        as the first.
    site
        Keep one site's rows; the others are reported as not selected (default: all sites).

    Returns
    -------
    SessionLog
        The vehicles table, the per-row report and the port groups.
    """
    from ..checks import read_csv

    path = Path(path)
    raw = read_csv(path, "Dundee charging events", dtype=str, keep_default_na=False)
    missing = [c for c in DUNDEE_COLUMNS if c not in raw.columns]
    if missing:
        raise InputError(f"{path}: missing columns {missing}: not the Dundee charging-event format")
    report: list[tuple] = []
    ids = raw["Charging event"].str.strip()
    selected = np.ones(len(raw), bool)
    if site is not None:
        selected = (raw["Site"].str.strip() == site).to_numpy()
        if not selected.any():
            raise InputError(f"{path}: no row has Site {site!r}")
        for k in np.flatnonzero(~selected):
            report.append((int(k), ids.iat[k], "not selected", f"site {raw['Site'].iat[k]!r}"))

    def local(date: pd.Series, clock: pd.Series) -> pd.Series:
        naive = pd.to_datetime(date.str.strip() + " " + clock.str.strip(), format="%d/%m/%Y %H:%M", errors="coerce")
        # ambiguous True: summer time, the first of the autumn's two occurrences (as documented)
        return naive.dt.tz_localize(zone, nonexistent="shift_forward", ambiguous=np.ones(len(naive), bool))

    start = local(raw["Start Date"], raw["Start Time"])
    end = local(raw["End Date"], raw["End Time"])
    kwh = pd.to_numeric(raw["Total kWh"].str.strip(), errors="coerce")
    kw = raw["Model"].map(_charger_kw)
    dup = (ids.duplicated() & (ids != "")).to_numpy()
    hours = ((end - start) / pd.Timedelta(hours=1)).to_numpy(dtype=float)
    e, p = kwh.to_numpy(dtype=float), kw.to_numpy(dtype=float)
    # the first test that fails names the reason (vectorised: one pass per test, not per row)
    tests = [
        (ids.to_numpy() == "", lambda k: "no Charging event id"),
        (dup, lambda k: f"duplicate Charging event {ids.iat[k]}"),
        (start.isna().to_numpy(), lambda k: f"start {raw['Start Date'].iat[k]!r} {raw['Start Time'].iat[k]!r} is "
                                            "missing or not dd/mm/yyyy HH:MM"),
        (end.isna().to_numpy(), lambda k: f"end {raw['End Date'].iat[k]!r} {raw['End Time'].iat[k]!r} is missing "
                                          "or not dd/mm/yyyy HH:MM"),
        (~(hours > 0), lambda k: f"end {end.iat[k]} is not after start {start.iat[k]}"),
        (~np.isfinite(e), lambda k: f"Total kWh {raw['Total kWh'].iat[k]!r} is missing or not a number"),
        (e < 0, lambda k: f"Total kWh {e[k]:g} is negative"),
        (e > MAX_SESSION_KWH, lambda k: f"Total kWh {e[k]:g} is more than a session delivers ({MAX_SESSION_KWH:g} kWh)"),
        (~np.isfinite(p), lambda k: f"Model {raw['Model'].iat[k]!r} names no charger power"),
        (e > 1.1 * p * hours + 0.5, lambda k: f"Total kWh {e[k]:g} is more than the {p[k]:g} kW charger delivers "
                                              f"in the {hours[k]:.2f} h stay"),
    ]
    keep = selected.copy()
    with np.errstate(invalid="ignore"):
        for mask, why in tests:
            hit = keep & np.asarray(mask, bool)
            for k in np.flatnonzero(hit):
                report.append((int(k), ids.iat[k], "refused", why(k)))
            keep &= ~hit
    t = pd.DataFrame({"row": np.arange(len(raw)), "vehicle_id": ids, "arrival": start, "departure": end,
                      "energy_kwh": kwh, "max_kw": kw, "connector": raw["CP ID"].str.strip() + "/" +
                      raw["Connector"].str.strip(), "site": raw["Site"].str.strip(), "model": raw["Model"].str.strip()})
    t = t[keep].sort_values(["connector", "arrival"], kind="stable")
    # a connector holds one car at a time: an event starting before the previous one ended is refused
    prev_end = t.groupby("connector").departure.shift()
    overlap = (t.arrival < prev_end).to_numpy()
    prev_id = t.groupby("connector").vehicle_id.shift()
    for i in np.flatnonzero(overlap):
        report.append((int(t.row.iat[i]), t.vehicle_id.iat[i], "refused",
                       f"overlaps event {prev_id.iat[i]} on connector {t.connector.iat[i]} (it ended {prev_end.iat[i]})"))
    t = t[~overlap]
    if not len(t):  # every row refused: an empty log, each row's reason in the report
        return SessionLog(vehicles=_empty_vehicles(), report=_report_frame(sorted(report, key=lambda r: r[0])),
                          source=str(path), zone=zone)
    t["port"] = np.where(t.max_kw >= DUNDEE_RAPID_KW, "rapid", "ac" + t.max_kw.map(lambda x: f"{x:g}"))
    t["label"] = False
    vehicles = t.sort_values("arrival", kind="stable")[["vehicle_id", "arrival", "departure", "energy_kwh", "max_kw",
                                                        "port", "label", "connector", "site", "row"]]
    return SessionLog(vehicles=vehicles.reset_index(drop=True), report=_report_frame(sorted(report, key=lambda r: r[0])),
                      source=str(path), zone=zone)
