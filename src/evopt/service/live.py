"""A live station: sessions as they happen, the state kept, the rolling policy re-planned on events.

[`LiveStation`][evopt.service.live.LiveStation] is what sits between a station's chargers and the grid. It takes the
events a
station management system (REST, `evopt.service.app`) or the chargers themselves (OCPP,
[`evopt.service.ocpp`][evopt.service.ocpp]) report: a session starts (with what the driver said, if anything), its
meter advances, its car is full, it ends; a price or PV forecast arrives; time passes. Each event
is logged durably ([`evopt.service.store`][evopt.service.store]) before it is acknowledged, and the state is a
function of the log, so a killed service restarts where it was.

The plan is the rolling policy's ([`MPC`][evopt.station.policies.MPC], every vehicle's arrival
planned with everyone present) on the day as the operator knows it
([`evopt.station.unfolding`][evopt.station.unfolding]:
stated departures and energies, a car still there after its stated departure expected to stay
another ``overstay``, a full car needing nothing more). The live station re-plans when the
offline engine [`schedule_day`][evopt.station.schedule.schedule_day] would, from what it can observe:

- a vehicle arrives, a price or PV forecast or a stated need changes;
- the restart period passes (default 5 min, from the day's start);
- a vehicle leaves before the end the plan assumed;
- a full car is offered power, a car outstays the plan's end, or a car reaches the plan's energy
  and still draws.

So a day replayed through it gives the day [`schedule_day`][evopt.station.schedule.schedule_day] gives with the same
information
(the tests check this on a real ACN day). Times: every time is read in the station's zone, stated
once in its setup; a time with an offset is converted to it.
"""

from __future__ import annotations

import bisect

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ..checks import parse_timedelta
from ..errors import InputError
from ..station.model import PortGroup, Station, prepare_day
from ..station.policies import MPC, State
from ..station import flow
from ..station.schedule import solve_window
from ..station.unfolding import FULL_TOL_KWH, Beliefs
from .store import MemoryStore, Store

#: the events a live station takes, with the fields each must carry
EVENT_FIELDS = {
    "session_start": ("session_id",),
    "session_update": ("session_id",),
    "meter": ("session_id", "delivered_kwh"),
    "charging_state": ("session_id", "state"),
    "session_stop": ("session_id",),
    "prices": ("points",),
    "tick": (),
}
#: OCPP 2.0.1 ChargingStateEnumType values that say the car itself stopped drawing (its battery is full)
EV_DONE_STATES = ("SuspendedEV",)
CHARGING_STATES = ("Charging", "EVConnected", "SuspendedEV", "SuspendedEVSE", "Idle")
#: a session's known interval, as a predictor gives it (evopt.demand.sessions)
INTERVAL_FIELDS = ("departure_early", "departure_late", "energy_low_kwh", "energy_high_kwh")


@dataclass
class _Session:
    session_id: str
    arrival: pd.Timestamp
    port: str | None = None
    max_kw: float | None = None
    vehicle_id: str | None = None
    stated_departure: pd.Timestamp | None = None
    stated_energy_kwh: float | None = None
    charger: str | None = None
    evse: int | None = None
    #: (time [s since the epoch], delivered since the session's start [kWh]), in time order
    readings: list[tuple[float, float]] = field(default_factory=list)
    full: bool = False
    departure: pd.Timestamp | None = None
    #: the start event as taken (a retried start must match it)
    start: dict = field(default_factory=dict)
    #: the known interval (a predictor's): departure_early/late, energy_low/high_kwh
    interval: dict = field(default_factory=dict)
    #: what the station predicted of what the driver did not state
    #: ([`LiveStation.predict`][evopt.service.live.LiveStation.predict])
    predicted: dict = field(default_factory=dict)

    @property
    def delivered_kwh(self) -> float:
        return self.readings[-1][1] if self.readings else 0.0

    def delivered_at(self, t: np.ndarray) -> np.ndarray:
        """Delivered energy at epoch seconds ``t`` [kWh], linear between readings, 0 at arrival."""
        ts = np.array([self.arrival.timestamp()] + [r[0] for r in self.readings])
        es = np.array([0.0] + [r[1] for r in self.readings])
        return np.interp(t, ts, es, left=0.0, right=es[-1])


@dataclass
class LiveConfig:
    """A live station's setup: the station, its zone, the step, the policy's windows, the tariff.

    Attributes
    ----------
    station
        The [`Station`][evopt.station.model.Station] (ports or slots, capacity) without storage.
    zone
        The station's IANA time zone: days run from its local midnight, naive times are read in it.
    resolution
        The plan's step (default 1 min).
    horizon, restart
        The rolling policy's window and restart period (default 3 h and 5 min: a live station
        re-plans at least every few minutes; the offline engine's MPC restarts every 30 min).
    overstay
        How much longer a car still there after its stated departure is expected to stay (default 1 h).
    own_sessions
        The ended sessions of its own from which the station predicts what a session that states
        nothing (departure, energy) will need ([`SiteHistory`][evopt.demand.sessions.SiteHistory], refitted each day;
        default 100); before that, from [`bundled_prior`][evopt.demand.sessions.bundled_prior], fitted across the
        bundled ACN and Dundee logs. The prediction, its interval and what it rests on are logged with
        the session's start.
    tariff
        ``[start hour, end hour, price per kWh]`` rows: the price where no forecast has been sent.
    """

    station: Station
    zone: str
    resolution: str = "1min"
    horizon: str = "3h"
    restart: str = "5min"
    overstay: str = "1h"
    own_sessions: int = 100
    tariff: tuple = ((0.0, 24.0, 0.0),)

    @classmethod
    def from_dict(cls, d: dict) -> "LiveConfig":
        """From the JSON form ([`to_dict`][evopt.Vehicle.to_dict]): ``station`` as ``ports`` ([name, count, kw] rows
        or
        dicts), ``slots``/``slot_kw``, ``capacity_kw``, ``grid_import_kw``."""
        known = {"station", "zone", "resolution", "horizon", "restart", "overstay", "own_sessions", "tariff"}
        extra = sorted(set(d) - known)
        if extra:
            raise InputError(f"live station setup: unknown key(s) {extra}; known: {sorted(known)}")
        if "station" not in d or "zone" not in d:
            raise InputError("live station setup: 'station' and 'zone' are required")
        s = dict(d["station"])
        ports = s.pop("ports", None)
        if ports is not None:
            ports = tuple(PortGroup(**p) if isinstance(p, dict) else PortGroup(*p) for p in ports)
        allowed = {"slots", "slot_kw", "capacity_kw", "grid_import_kw", "name"}
        bad = sorted(set(s) - allowed)
        if bad:
            raise InputError(f"live station setup: station: unknown key(s) {bad}; known: {sorted(allowed | {'ports'})}")
        try:
            import zoneinfo

            zoneinfo.ZoneInfo(str(d["zone"]))
        except Exception:
            raise InputError(f"live station setup: zone = {d['zone']!r} is not an IANA time zone "
                             "(e.g. 'America/Los_Angeles')") from None
        station = Station(ports=ports, **s)
        cfg = cls(station=station, **{k: v for k, v in d.items() if k != "station"})
        from ..checks import check_tou

        cfg.tariff = check_tou([list(r) for r in cfg.tariff], "live station setup: tariff")
        if not (isinstance(cfg.own_sessions, int) and cfg.own_sessions >= 10):
            raise InputError(f"live station setup: own_sessions = {cfg.own_sessions!r} must be a whole number >= 10")
        for name in ("resolution", "horizon", "restart", "overstay"):
            if parse_timedelta(getattr(cfg, name), name) <= pd.Timedelta(0):
                raise InputError(f"live station setup: {name} = {getattr(cfg, name)!r} must be positive")
        return cfg

    def to_dict(self) -> dict:
        s = self.station
        st: dict[str, Any] = {"capacity_kw": s.capacity_kw}
        if s.ports is not None:
            st["ports"] = [{"name": p.name, "count": p.count, "kw": p.kw} for p in s.ports]
        else:
            st.update(slots=s.slots, slot_kw=s.slot_kw)
        if s.grid_import_kw is not None:
            st["grid_import_kw"] = s.grid_import_kw
        return {"station": st, "zone": self.zone, "resolution": self.resolution, "horizon": self.horizon,
                "restart": self.restart, "overstay": self.overstay, "own_sessions": self.own_sessions,
                "tariff": [list(r) for r in self.tariff]}


def to_periods(ev_kw: np.ndarray) -> list[list[list[float]]]:
    """A plan's power (sessions x steps [kW]) as each session's periods: ``[step, kW]`` at each
    change of power, from step 0 (what the store keeps: a day's plan of 200 cars is then a few kB,
    not 2 MB of JSON)."""
    x = np.round(np.asarray(ev_kw, float), 9)
    if not x.size:
        return [[] for _ in range(len(x))]
    change = np.ones_like(x, bool)
    change[:, 1:] = x[:, 1:] != x[:, :-1]
    r, c = np.nonzero(change)
    cuts = np.searchsorted(r, np.arange(1, len(x)))
    return [[[int(k), float(v)] for k, v in zip(cs, vs)]
            for cs, vs in zip(np.split(c, cuts), np.split(x[r, c], cuts))]


def plan_rows(plan: dict) -> np.ndarray:
    """A stored plan's power per session and step of its window [kW] (the inverse of
    [`to_periods`][evopt.service.live.to_periods])."""
    n = int(plan["w1"]) - int(plan["w0"])
    out = np.zeros((len(plan["sessions"]), n))
    for i, periods in enumerate(plan["periods"]):
        for j, (k, kw) in enumerate(periods):
            stop = periods[j + 1][0] if j + 1 < len(periods) else n
            out[i, int(k):int(stop)] = kw
    return out


def power_at(plan: dict, i: int, k: int) -> float:
    """The power of the plan's session ``i`` at step ``k`` of its window [kW] (0 outside it)."""
    if not 0 <= k < int(plan["w1"]) - int(plan["w0"]):
        return 0.0
    periods = plan["periods"][i]
    j = bisect.bisect_right([p[0] for p in periods], k) - 1
    return float(periods[j][1]) if j >= 0 else 0.0


class LiveStation:
    """A station run live (module docstring): events in, set-points and the plan out.

    ``store`` keeps the state (default in memory; [`SQLiteStore`][evopt.service.store.SQLiteStore] for a
    service that must survive a restart). A store that has events is replayed on construction.
    Thread-safe: each call holds the station's lock.
    """

    def __init__(self, store: Store | None = None) -> None:
        self.store = store if store is not None else MemoryStore()
        self._lock = threading.RLock()
        self._plan_lock = threading.RLock()
        self.config: LiveConfig | None = None
        self.sessions: dict[str, _Session] = {}
        self.now: pd.Timestamp | None = None
        self._prices = pd.DataFrame(columns=["price_per_kwh", "load_kw", "pv_kw"], dtype=float)
        self._pending: list[str] = []
        self.plan: dict | None = None
        self.replans = 0
        self.last_seq = 0
        #: called with each new plan (a dict, as stored), outside the station's lock: how the plans
        #: reach the chargers (evopt.service.ocpp)
        self.listeners: list = []
        #: the plan the calling thread made and has not yet given to the listeners
        self._made = threading.local()
        cfg = self.store.get_config()
        if cfg is not None:
            self.config = LiveConfig.from_dict(cfg)
            self._pol = self._policy()
        # the state is its events; what the last plan took in is planned, what came after it still
        # calls for a re-plan
        self.plan = self.store.latest_plan()
        planned = int(self.plan["seq"]) if self.plan is not None else 0
        for ev in self.store.events():
            self._apply(ev["kind"], ev["payload"])
            self.last_seq = ev["seq"]
            if ev["seq"] <= planned:
                self._pending = []
        if self.plan is not None:
            made = pd.Timestamp(self.plan["made_at"])
            self.now = made if self.now is None or made > self.now else self.now

    # ---- setup -----------------------------------------------------------------------------
    def configure(self, config: dict | LiveConfig) -> None:
        """Set (or change) the station's setup ([`LiveConfig`][evopt.service.live.LiveConfig] or its dict form)."""
        cfg = config if isinstance(config, LiveConfig) else LiveConfig.from_dict(config)
        if cfg.station.storage is not None:
            raise InputError("live station setup: stationary storage is not run live yet (plan it with schedule_day)")
        with self._lock:
            self.store.set_config(cfg.to_dict())
            self.config = cfg
            self._pol = self._policy()
            self._pending.append("setup")
        # the bundled prior takes a second or two to fit: fitted now, not at the first arrival that
        # states nothing (it is cached once fitted)
        from ..demand.sessions import bundled_prior

        def warm() -> None:
            try:
                bundled_prior()
            except Exception:  # noqa: BLE001 - reported where a prediction needs it
                pass

        threading.Thread(target=warm, name="evopt-prior", daemon=True).start()

    def _policy(self) -> MPC:
        return MPC(horizon=self.config.horizon, restart=self.config.restart, admit="arrival")

    def _need_config(self) -> LiveConfig:
        if self.config is None:
            raise InputError("the live station is not set up: send its setup first (PUT /station)")
        return self.config

    # ---- times -----------------------------------------------------------------------------
    def time(self, value: Any, what: str) -> pd.Timestamp:
        """``value`` as a time in the station's zone (naive: read in it)."""
        zone = self._need_config().zone
        try:
            t = pd.Timestamp(value)
        except (ValueError, TypeError):
            raise InputError(f"{what}: {value!r} is not a time (ISO 8601, e.g. 2021-07-22T08:05:00-07:00)") from None
        if t is pd.NaT:
            raise InputError(f"{what}: a time is required")
        return t.tz_localize(zone) if t.tz is None else t.tz_convert(zone)

    # ---- events ----------------------------------------------------------------------------
    def handle(self, kind: str, payload: dict, replan: bool = True) -> dict:
        """Check, log (durably) and apply one event; re-plan if it calls for it. Returns the event's
        sequence number, the re-plan's reason (or None) and the set-points now [kW per session]."""
        if kind not in EVENT_FIELDS:
            raise InputError(f"event kind {kind!r} is not one of {sorted(EVENT_FIELDS)}")
        try:
            return self._handle(kind, payload, replan)
        finally:
            self._fire()

    def _handle(self, kind: str, payload: dict, replan: bool) -> dict:
        out = self._take(kind, payload)
        if replan:
            out["replanned"] = self._maybe_replan()
        out["setpoints_kw"] = self.setpoints()
        return out

    def _take(self, kind: str, payload: dict) -> dict:
        """Check, log and apply an event under the state's lock."""
        with self._lock:
            clean = self._check(kind, dict(payload))
            if kind == "tick":  # the clock is not an event to keep: the plans record when they were made
                self._apply(kind, clean)
                return {"seq": self.last_seq, "duplicate": False, "replanned": None}
            if clean is None:  # a repeat of an event already taken (a retried request)
                return {"seq": self.last_seq, "duplicate": True, "replanned": None}
            seq = self.store.append(kind, clean.get("time") or "", clean)
            self.last_seq = seq
            self._apply(kind, clean)
            return {"seq": seq, "duplicate": False, "replanned": None}

    def handle_many(self, events: list[dict]) -> dict:
        """Several events (``{"kind": ..., **payload}`` each) taken in order, then one re-plan check:
        how a station system sends what happened since its last call. Returns as
        [`handle`][evopt.service.live.LiveStation.handle], with
        the sequence number of the last event logged."""
        if not isinstance(events, list):
            raise InputError("events: expected a list of {kind, ...} objects")
        try:
            return self._handle_many(events)
        finally:
            self._fire()

    def _handle_many(self, events: list[dict]) -> dict:
        # the batch goes in as a whole (no re-plan can read half of it)
        with self._lock:
            seq = None
            for i, e in enumerate(events):
                if not isinstance(e, dict) or "kind" not in e:
                    raise InputError(f"events[{i}]: expected an object with a 'kind'")
                body = {k: x for k, x in e.items() if k != "kind"}
                if e["kind"] not in EVENT_FIELDS:
                    raise InputError(f"events[{i}]: kind {e['kind']!r} is not one of {sorted(EVENT_FIELDS)}")
                try:
                    seq = self._take(e["kind"], body)["seq"]
                except InputError as exc:
                    raise InputError(f"events[{i}] ({e['kind']}): {exc}") from None
        why = self._maybe_replan()
        return {"seq": self.last_seq if seq is None else seq, "replanned": why, "setpoints_kw": self.setpoints()}

    def _check(self, kind: str, p: dict) -> dict | None:
        cfg = self._need_config()
        for f in EVENT_FIELDS[kind]:
            if p.get(f) is None:
                raise InputError(f"{kind}: '{f}' is required")
        if kind != "prices":
            given = p.get("time") or (p.get("arrival") if kind == "session_start" else None)
            if given is None and self.now is None:
                raise InputError(f"{kind}: 'time' is required (the first event sets the station's clock)")
            p["time"] = self.time(given if given is not None else self.now, f"{kind}: time").isoformat()
        sid = str(p["session_id"]) if "session_id" in p else None
        if sid is not None:
            p["session_id"] = sid
        s = self.sessions.get(sid) if sid is not None else None
        if kind == "session_start":
            return self._check_start(p, sid, s, cfg)
        if kind == "prices":
            p["points"] = self._check_points(p["points"])
            return p
        if kind == "tick":
            return p
        if s is None:
            raise InputError(f"{kind}: session {sid!r} has not started (start it first)")
        if s.departure is not None and kind != "session_stop" and not (
                kind == "meter" and pd.Timestamp(p["time"]) <= s.departure):
            # a reading from before the car left may come after its stop (a charger's queued values)
            raise InputError(f"{kind}: session {sid!r} ended at {s.departure}")
        if kind == "meter":
            x = float(p["delivered_kwh"])
            if not np.isfinite(x) or x < -1e-9:
                raise InputError(f"meter: session {sid!r}: delivered_kwh = {p['delivered_kwh']!r} must be >= 0")
            p["delivered_kwh"] = max(x, 0.0)
        elif kind == "charging_state":
            if p["state"] not in CHARGING_STATES:
                raise InputError(f"charging_state: session {sid!r}: state {p['state']!r} is not one of {CHARGING_STATES}")
        elif kind == "session_update":
            if p.get("departure") is not None:
                p["departure"] = self.time(p["departure"], f"session {sid!r}: departure").isoformat()
            self._check_energy(p, sid)
        elif kind == "session_stop":
            if s.departure is not None:
                return None
            if p.get("delivered_kwh") is not None:
                p["delivered_kwh"] = max(float(p["delivered_kwh"]), 0.0)
        return p

    def _check_start(self, p: dict, sid: str, s, cfg) -> dict | None:
        """A ``session_start``: its times, energy, port and power checked; a repeat of a start already
        taken is None (idempotent), a new start under a used id an error; what it does not state is
        predicted."""
        p["arrival"] = self.time(p.get("arrival") or p["time"], f"session {sid!r}: arrival").isoformat()
        for k in ("departure", "departure_early", "departure_late"):
            if p.get(k) is not None:
                p[k] = self.time(p[k], f"session {sid!r}: {k}").isoformat()
                if pd.Timestamp(p[k]) <= pd.Timestamp(p["arrival"]):
                    raise InputError(f"session {sid!r}: {k} {p[k]} is not after its arrival {p['arrival']}")
        self._check_energy(p, sid)
        if p.get("port") is not None and cfg.station.ports is not None:
            names = [g.name for g in cfg.station.ports]
            if p["port"] not in names:
                raise InputError(f"session {sid!r}: port {p['port']!r} is not one of the station's {names}")
        if p.get("max_kw") is not None and not (float(p["max_kw"]) > 0):
            raise InputError(f"session {sid!r}: max_kw = {p['max_kw']!r} must be positive")
        if s is not None:
            skip = ("time", "predicted")
            same = {k: v for k, v in p.items() if k not in skip} == {k: v for k, v in s.start.items() if k not in skip}
            if same:
                return None
            raise InputError(f"session {sid!r} has already started (at {s.arrival}); a new session needs a new id")
        p.pop("predicted", None)
        if p.get("departure") is None or p.get("energy_kwh") is None:
            p["predicted"] = self.predict(p)
        return p

    def _check_points(self, pts) -> list[dict]:
        """A price forecast's points: each a time and a finite price (load and PV optional)."""
        if not isinstance(pts, list) or not pts:
            raise InputError("prices: 'points' must be a non-empty list of {time, price_per_kwh[, load_kw, pv_kw]}")
        out = []
        for i, q in enumerate(pts):
            if not isinstance(q, dict) or "time" not in q or "price_per_kwh" not in q:
                raise InputError(f"prices: point {i} needs 'time' and 'price_per_kwh'")
            row = {"time": self.time(q["time"], f"prices: point {i}").isoformat()}
            for col in ("price_per_kwh", "load_kw", "pv_kw"):
                if col in q and q[col] is not None:
                    x = float(q[col])
                    if not np.isfinite(x):
                        raise InputError(f"prices: point {i}: {col} = {q[col]!r} is not a finite number")
                    row[col] = x
            out.append(row)
        return out

    # ---- what a session that states nothing will need -----------------------------------------
    def predict(self, start: dict) -> dict:
        """What a starting session (a checked ``session_start`` payload) will need where its driver did
        not say: departure and energy with their intervals, ``basis`` (what the prediction rests on).

        From the station's own ended sessions once it has ``own_sessions`` of them (refitted once a
        day), else from the bundled prior
        ([`evopt.demand.sessions.bundled_prior`][evopt.demand.sessions.bundled_prior])."""
        from ..demand.sessions import charger_kind, local_naive

        cfg = self._need_config()
        arrival = pd.Timestamp(start["arrival"])
        pred, source, own = self._predictor(arrival)
        kw = start.get("max_kw")
        if kw is None:
            kw = self._port_kw(start.get("port"))
        port = (start.get("port") or "") if own else charger_kind(float(kw))[()]
        row = pd.DataFrame({"arrival": local_naive(pd.Series([arrival])), "port": [port]})
        out = pred.predict(row).iloc[0]

        def at(t) -> str:
            return pd.Timestamp(t).tz_localize(cfg.zone, ambiguous=True, nonexistent="shift_forward").isoformat()

        return {"departure": at(out.departure), "departure_early": at(out.departure_early),
                "departure_late": at(out.departure_late), "energy_kwh": float(out.energy_kwh),
                "energy_low_kwh": float(out.energy_low_kwh), "energy_high_kwh": float(out.energy_high_kwh),
                "basis": f"{source}: {out.basis}"}

    def _port_kw(self, port: str | None) -> float:
        st = self._need_config().station
        if st.ports is None:
            return float(st.slot_kw)
        groups = {g.name: g for g in st.ports}
        g = groups.get(port) if port is not None else (st.ports[0] if len(st.ports) == 1 else None)
        return float(g.kw) if g is not None else float(max(g.kw for g in st.ports))

    def _predictor(self, arrival: pd.Timestamp):
        """(fitted predictor, what it was fitted on, whether it is the station's own) for a session
        arriving at ``arrival``: fitted on the sessions that ended before its local day."""
        from ..demand.sessions import SiteHistory, bundled_prior, local_naive

        day = arrival.tz_convert(self.config.zone).normalize()
        ended = [s for s in self.sessions.values() if s.departure is not None and s.departure <= day]
        if len(ended) < self.config.own_sessions:
            pred, what = bundled_prior()
            return pred, what, False
        cached = getattr(self, "_own_fit", None)
        if cached is None or cached[0] != (day, len(ended)):
            hist = pd.DataFrame({"arrival": local_naive(pd.Series([s.arrival for s in ended])),
                                 "departure": local_naive(pd.Series([s.departure for s in ended])),
                                 "energy_kwh": [s.delivered_kwh for s in ended],
                                 "port": [s.port or "" for s in ended]}).sort_values("arrival", kind="stable")
            first, last = hist.arrival.min().date(), hist.departure.max().date()
            cached = ((day, len(ended)), SiteHistory().fit(hist.reset_index(drop=True)),
                      f"this station's {len(ended)} ended sessions ({first} to {last})")
            self._own_fit = cached
        return cached[1], cached[2], True

    @staticmethod
    def _check_energy(p: dict, sid: str) -> None:
        for k in ("energy_kwh", "energy_low_kwh", "energy_high_kwh"):
            if p.get(k) is not None:
                try:
                    x = float(p[k])
                except (TypeError, ValueError):
                    x = np.nan
                if not np.isfinite(x) or x < 0:
                    raise InputError(f"session {sid!r}: {k} = {p[k]!r} must be a number >= 0")
                p[k] = x

    def _apply(self, kind: str, p: dict) -> None:
        """Apply a checked event to the state (also how the state is rebuilt from the log)."""
        t = pd.Timestamp(p["time"]) if p.get("time") else None
        if t is not None and kind in EVENT_FIELDS and (self.now is None or t > self.now):
            self.now = t
        if kind == "session_start":
            s = _Session(session_id=p["session_id"], arrival=pd.Timestamp(p["arrival"]), port=p.get("port"),
                         max_kw=p.get("max_kw"), vehicle_id=p.get("vehicle_id"),
                         stated_departure=pd.Timestamp(p["departure"]) if p.get("departure") else None,
                         stated_energy_kwh=p.get("energy_kwh"), charger=p.get("charger"), evse=p.get("evse"))
            s.start = dict(p)
            s.interval = {k: p[k] for k in INTERVAL_FIELDS if p.get(k) is not None}
            s.predicted = dict(p.get("predicted") or {})
            self.sessions[s.session_id] = s
            self._pending.append("arrival")
        elif kind == "session_update":
            s = self.sessions[p["session_id"]]
            if p.get("departure") is not None:
                s.stated_departure = pd.Timestamp(p["departure"])
            if p.get("energy_kwh") is not None:
                s.stated_energy_kwh = float(p["energy_kwh"])
            s.interval.update({k: p[k] for k in INTERVAL_FIELDS if p.get(k) is not None})
            self._pending.append("stated need")
        elif kind == "meter":
            s = self.sessions[p["session_id"]]
            s.readings.append((t.timestamp(), float(p["delivered_kwh"])))
            s.readings.sort()
        elif kind == "charging_state":
            s = self.sessions[p["session_id"]]
            if p["state"] in EV_DONE_STATES:
                s.full = True
                if self._offered(s.session_id) > 1e-9:
                    self._pending.append("full car offered power")
            elif p["state"] == "Charging":
                s.full = False
        elif kind == "session_stop":
            s = self.sessions[p["session_id"]]
            if p.get("delivered_kwh") is not None:
                s.readings.append((t.timestamp(), float(p["delivered_kwh"])))
                s.readings.sort()
            s.departure = t
        elif kind == "prices":
            rows = pd.DataFrame(p["points"])
            idx = pd.DatetimeIndex(pd.to_datetime(rows.pop("time"), utc=True))
            rows.index = idx
            prices = self._prices.copy()
            if len(prices):
                prices = prices[~prices.index.isin(idx)]
            self._prices = pd.concat([prices, rows.reindex(columns=prices.columns)]).sort_index()
            self._pending.append("forecast")

    # ---- the plan --------------------------------------------------------------------------
    def _day_bounds(self, t: pd.Timestamp) -> tuple[pd.Timestamp, pd.Timestamp]:
        """The local day holding ``t``: its midnight and the next (23 or 25 h away on a DST change)."""
        start = t.tz_convert(self.config.zone).normalize()
        return start, (start.tz_localize(None) + pd.Timedelta(days=1)).tz_localize(self.config.zone)

    def _step_of(self, t: pd.Timestamp, up: bool = False) -> int:
        res = parse_timedelta(self.config.resolution, "resolution")
        x = (t - pd.Timestamp(self.plan["day_start"])) / res
        return int(np.ceil(x - 1e-9)) if up else int(np.floor(x + 1e-9))

    def _offered(self, sid: str) -> float:
        """The plan's power for a session at the current step [kW] (0 if the plan does not have it)."""
        if self.plan is None or sid not in self.plan["sessions"] or self.now is None:
            return 0.0
        k = self._step_of(self.now) - self.plan["w0"]
        return power_at(self.plan, self.plan["sessions"].index(sid), k)

    def _series(self, start: pd.Timestamp, end: pd.Timestamp, res: pd.Timedelta) -> pd.DataFrame:
        """Prices (load, PV) on the day's grid: the latest forecast where it has one, held for a
        step of the forecast's own, else the setup's tariff."""
        from ..station.real_days import tou_series

        base = tou_series(start, end, tariff=self.config.tariff, resolution=res)
        base["load_kw"] = 0.0
        base["pv_kw"] = 0.0
        f = self._prices
        if len(f):
            f = f.tz_convert(self.config.zone) if f.index.tz is not None else f
            pos = f.index.searchsorted(base.index, side="right") - 1
            gap = (np.diff(f.index.asi8).min() if len(f) > 1 else res.value)
            ok = (pos >= 0) & (base.index.asi8 - f.index.asi8[np.maximum(pos, 0)] < max(gap, res.value))
            for col in ("price_per_kwh", "load_kw", "pv_kw"):
                vals = f[col].to_numpy(float)[np.maximum(pos, 0)]
                keep = ok & np.isfinite(vals)
                base.loc[keep, col] = vals[keep]
        return base

    def _table(self, start: pd.Timestamp, end: pd.Timestamp) -> tuple[pd.DataFrame, list[_Session]]:
        """The day's vehicles as known now: the truth so far (left or not, full or not), the stated
        (or default) departure and energy as what is known."""
        cfg = self.config
        present = [s for s in self.sessions.values()
                   if s.arrival < end and (s.departure is None or s.departure > start)]
        present.sort(key=lambda s: (s.arrival, s.session_id))
        rows = []
        t0 = start.timestamp()
        for s in present:
            before = float(s.delivered_at(np.array([t0]))[0]) if s.arrival < start else 0.0
            got = s.delivered_kwh - before
            guess = s.predicted
            known_dep = s.stated_departure if s.stated_departure is not None else pd.Timestamp(guess["departure"])
            known_e = s.stated_energy_kwh if s.stated_energy_kwh is not None else float(guess["energy_kwh"])
            interval = dict(s.interval)
            # a predicted value brings its interval, unless the station system sent one
            if s.stated_departure is None:
                for k in ("departure_early", "departure_late"):
                    interval.setdefault(k, guess[k])
            if s.stated_energy_kwh is None:
                for k in ("energy_low_kwh", "energy_high_kwh"):
                    interval.setdefault(k, guess[k])
            rows.append({"vehicle_id": s.session_id, "arrival": max(s.arrival, start),
                         "departure": min(s.departure, end) if s.departure is not None else end,
                         # the truth of a car not known to be full: more than any battery holds
                         "energy_kwh": got if s.full else cfg.station.max_vehicle_kwh,
                         "known_departure": max(known_dep, max(s.arrival, start) + pd.Timedelta(seconds=1)),
                         "known_energy_kwh": max(known_e - before, 0.0),
                         "max_kw": s.max_kw if s.max_kw is not None else np.nan,
                         **({"port": s.port} if cfg.station.ports is not None else {})})
            for k in ("departure_early", "departure_late"):
                rows[-1]["known_" + k] = pd.Timestamp(interval[k]) if k in interval else pd.NaT
            for k in ("energy_low_kwh", "energy_high_kwh"):
                rows[-1]["known_" + k] = max(interval[k] - before, 0.0) if k in interval else np.nan
        cols = ["vehicle_id", "arrival", "departure", "energy_kwh", "known_departure", "known_energy_kwh", "max_kw",
                "known_departure_early", "known_departure_late", "known_energy_low_kwh", "known_energy_high_kwh"]
        table = pd.DataFrame(rows, columns=cols + (["port"] if cfg.station.ports is not None else []))
        if cfg.station.ports is not None and len(table) and table["port"].isna().any():
            k = int(np.flatnonzero(table["port"].isna().to_numpy())[0])
            if len(cfg.station.ports) > 1:
                raise InputError(f"session {table.vehicle_id.iat[k]!r}: no port given and the station has "
                                 f"{len(cfg.station.ports)} port groups")
            table["port"] = table["port"].fillna(cfg.station.ports[0].name)
        if table["max_kw"].isna().all():
            table = table.drop(columns="max_kw")
        return table, present

    def maybe_replan(self) -> str | None:
        """Re-plan if an event or the clock calls for it (module docstring); the reason, or None."""
        try:
            return self._maybe_replan()
        finally:
            self._fire()

    def _maybe_replan(self) -> str | None:
        with self._plan_lock:
            with self._lock:
                why = self._due()
            if why is not None:
                self._replan(why)
            return why

    def _fire(self) -> None:
        plan = getattr(self._made, "plan", None)
        self._made.plan = None
        if plan is not None:
            for listener in list(self.listeners):
                listener(plan)

    def _due(self) -> str | None:
        if self.config is None or self.now is None:
            return None
        # the latest event that calls for a re-plan names it
        if self.plan is None:
            return self._pending[-1] if self._pending else ("start" if self.sessions else None)
        if self._pending:
            return self._pending[-1]
        start, _ = self._day_bounds(self.now)
        if start != pd.Timestamp(self.plan["day_start"]):
            return "new day"
        s = self._step_of(self.now)
        for i, sid in enumerate(self.plan["sessions"]):
            x = self.sessions.get(sid)
            # a car gone (from the step after it left) before the end the plan assumed
            if x is not None and x.departure is not None and \
                    self._step_of(x.departure, up=True) <= s and s > self.plan["w0"] and \
                    self._step_of(x.departure, up=True) < self.plan["belief_end"][i]:
                return "left early"
        if s >= self.plan["next_restart"]:
            return "restart"
        if s <= self.plan["w0"]:
            return None
        for i, sid in enumerate(self.plan["sessions"]):
            x = self.sessions.get(sid)
            if x is None:
                continue
            if x.departure is not None and self._step_of(x.departure, up=True) <= s:
                continue  # gone (its last, partial step it had as planned)
            offered = power_at(self.plan, i, s - self.plan["w0"])
            if x.full:
                if offered > 1e-9:
                    return "full car offered power"
                continue
            if s >= self.plan["belief_end"][i] > self.plan["w0"]:
                return "outstays"
            planned, at_plan = self.plan["belief_energy"][i], self.plan["delivered_at_plan"][i]
            # the clock is the latest event's time: no reading is after it
            got = x.delivered_kwh - self.plan["before"][i]
            if got >= planned - FULL_TOL_KWH and at_plan < planned - FULL_TOL_KWH:
                return "reached the plan's energy"
        return None

    def replan(self, reason: str = "asked") -> dict:
        """Plan from now: the rolling policy's window over the day as known (module docstring)."""
        try:
            return self._replan(reason)
        finally:
            self._fire()

    def _replan(self, reason: str) -> dict:
        # one re-plan at a time; the state is locked while the LP's inputs are read and while the plan
        # is committed, not while it is solved (events keep coming in meanwhile)
        with self._plan_lock:
            with self._lock:
                job = self._snapshot()
            win = solve_window(*job["args"], solver_options={"presolve": "off"}, use_flow=job["flow"]) if job["args"] else None
            with self._lock:
                return self._commit(job, win, reason)

    def _snapshot(self) -> dict:
        """The LP's inputs as the state is now (under the state's lock): the day as known from now."""
        cfg = self._need_config()
        if self.now is None:
            raise InputError("the live station has no time yet: send an event with a time, or a tick")
        start, end = self._day_bounds(self.now)
        res = parse_timedelta(cfg.resolution, "resolution")
        series = self._series(start, end, res)
        table, present = self._table(start, end)
        T = len(series)
        w0 = min(int(np.floor((self.now - start) / res + 1e-9)), T - 1)
        w1 = min(w0 + int(round(parse_timedelta(cfg.horizon, "horizon") / res)), T)
        R = int(round(parse_timedelta(cfg.restart, "restart") / res))
        job = {"args": None, "start": start, "res": res, "w0": w0, "w1": w1, "next_restart": (w0 // R + 1) * R,
               "now": self.now, "seq": self.last_seq, "pending": len(self._pending)}
        if not len(table):
            return job
        day = prepare_day(cfg.station, table, series, resolution=res, start=start, end=end, past_end="cut",
                          before_start="carry")
        v = day.vehicles
        by_id = {s.session_id: s for s in present}
        ids = v["vehicle_id"].astype(str).tolist()
        times = start.timestamp() + np.arange(T + 1) * res.total_seconds()
        cum = np.zeros((len(v), T + 1))
        offs = np.zeros(len(v))
        for i, sid in enumerate(ids):
            s = by_id[sid]
            e = s.delivered_at(times)
            offs[i] = e[0] if s.arrival < start else 0.0  # a car carried in from the day before
            cum[i] = e - offs[i]
        # energy per step from the meter, linear between its readings
        ev_hist = np.diff(cum, axis=1) / day.dt_h
        day.vehicles = v = v.assign(v2g=False, need_kwh=v["energy_kwh"].to_numpy(float), delivered_kwh=0.0)
        state = State(ev=ev_hist, scheduled=np.zeros(len(v), bool),
                      considered_from=v["first_step"].to_numpy(int).copy(), active=(v["status"] != "rejected").to_numpy())
        delivered = state.delivered_kwh(day.dt_h)
        view = Beliefs.of(day, cfg.overstay).at(w0, delivered)
        # a window without grid limits or an export price is a minimum-cost flow (the storage its own
        # small LP): the LP's optimum, faster
        use_flow = flow.available() and flow.applicable(view, cfg.station, v2g=False, extra=[]) is None
        job.update(args=(view, state, self._pol, w0, w1), ids=ids, view=view, delivered=delivered, offs=offs,
                   flow=use_flow)
        return job

    def _commit(self, job: dict, win, reason: str) -> dict:
        """Store and adopt the plan solved from ``job`` (under the state's lock)."""
        w0, w1 = job["w0"], job["w1"]
        plan = {"made_at": job["now"].isoformat(), "reason": reason, "seq": job["seq"],
                "day_start": job["start"].isoformat(), "step_s": job["res"].total_seconds(), "w0": w0, "w1": w1,
                "next_restart": int(job["next_restart"]), "sessions": [], "periods": [], "belief_end": [],
                "belief_energy": [], "delivered_at_plan": [], "before": []}
        if win is not None:
            rows = np.asarray(win.rows, int)
            b = job["view"].vehicles
            plan.update(sessions=[job["ids"][r] for r in rows],
                        periods=to_periods(np.asarray(win.ev, float)[:, : w1 - w0]),
                        belief_end=b["end_step"].to_numpy(int)[rows].tolist(),
                        belief_energy=b["energy_kwh"].to_numpy(float)[rows].tolist(),
                        delivered_at_plan=job["delivered"][rows].tolist(), before=job["offs"][rows].tolist())
        self.replans += 1
        plan["replans"] = self.replans
        self.store.save_plan(plan)
        self.plan = plan
        self._made.plan = plan
        # what came in while the LP was solved still calls for a re-plan
        self._pending = self._pending[job["pending"]:]
        return plan

    # ---- what the station reports ----------------------------------------------------------
    def setpoints(self) -> dict[str, float]:
        """Each plugged-in session's power for the current step [kW] (0 for one the plan leaves out);
        a car that left in this step keeps its set-point for the step (what it drew before leaving)."""
        with self._lock:
            if self.plan is None or self.now is None:
                return {sid: 0.0 for sid, s in self.sessions.items() if s.departure is None}
            k = self._step_of(self.now)
            p = self.plan
            index = {sid: i for i, sid in enumerate(p["sessions"])}
            here = k - p["w0"]
            return {sid: power_at(p, index[sid], here) if sid in index else 0.0
                    for sid, s in self.sessions.items()
                    if s.departure is None or self._step_of(s.departure, up=True) > k}

    @staticmethod
    def profiles(plan: dict) -> dict[str, tuple[str, list[tuple[int, float]]]]:
        """Each session's plan as a charging schedule: its start time and ``(offset [s], power [kW])``
        periods, one per change of power (what an OCPP SetChargingProfile carries)."""
        step = float(plan["step_s"])
        start = pd.Timestamp(plan["day_start"]) + pd.Timedelta(seconds=step * plan["w0"])
        out = {}
        for sid, periods in zip(plan["sessions"], plan["periods"]):
            merged: list[tuple[int, float]] = []
            for k, kw in periods:
                kw = round(max(kw, 0.0), 6)
                if not merged or merged[-1][1] != kw:
                    merged.append((int(round(k * step)), kw))
            out[sid] = (start.isoformat(), merged)
        return out

    def plan_table(self) -> pd.DataFrame:
        """The committed plan, one row per (step start, session): ``time``, ``session_id``, ``power_kw``."""
        with self._lock:
            p = self.plan
            if p is None or not p["sessions"]:
                return pd.DataFrame(columns=["time", "session_id", "power_kw"])
            step = pd.Timedelta(seconds=p["step_s"])
            times = pd.Timestamp(p["day_start"]) + step * np.arange(p["w0"], p["w1"])
            ev = plan_rows(p)
            return pd.DataFrame({"time": np.tile(times, len(p["sessions"])),
                                 "session_id": np.repeat(p["sessions"], len(times)), "power_kw": ev.ravel()})

    def sessions_table(self) -> pd.DataFrame:
        """Every session: arrival, stated needs, what was predicted where nothing was stated (and its
        basis), delivered so far [kWh], whether full, departure, set-point [kW]."""
        with self._lock:
            rows = [{"session_id": s.session_id, "vehicle_id": s.vehicle_id, "port": s.port, "arrival": s.arrival,
                     "stated_departure": s.stated_departure, "stated_energy_kwh": s.stated_energy_kwh,
                     "predicted_departure": pd.Timestamp(s.predicted["departure"]) if s.predicted else None,
                     "predicted_energy_kwh": s.predicted.get("energy_kwh"), "basis": s.predicted.get("basis"),
                     "delivered_kwh": s.delivered_kwh, "full": s.full, "departure": s.departure,
                     "setpoint_kw": self._offered(s.session_id) if s.departure is None else 0.0}
                    for s in self.sessions.values()]
            return pd.DataFrame(rows, columns=["session_id", "vehicle_id", "port", "arrival", "stated_departure",
                                               "stated_energy_kwh", "predicted_departure", "predicted_energy_kwh",
                                               "basis", "delivered_kwh", "full", "departure", "setpoint_kw"])

    def delivered_kwh(self) -> float:
        """The energy delivered over all sessions so far [kWh]."""
        with self._lock:
            return float(sum(s.delivered_kwh for s in self.sessions.values()))
