"""OCPP 2.0.1 smart charging: evopt as the central system (CSMS) that runs the chargers.

[`CSMS`][evopt.service.ocpp.CSMS] is a websocket endpoint (``ws://host:port/ocpp/<charging station id>``, subprotocol
``ocpp2.0.1``, the ``ocpp`` package over ``websockets``). It takes the chargers' messages into the
live station ([`LiveStation`][evopt.service.live.LiveStation]):

- ``BootNotification`` (accepted; the profiles of the charger's transactions are sent again: a
  charger that reconnects is brought back to the plan), ``Heartbeat``, ``StatusNotification``,
  ``Authorize`` (accepted);
- ``TransactionEvent``: ``Started`` starts a session (its id is the transaction's, its power limit
  and port group the charger's), ``Updated`` carries meter values and the charging state
  (``SuspendedEV``: the car stopped drawing, its battery is full), ``Ended`` stops it;
- ``MeterValues`` (the energy register, ``Energy.Active.Import.Register`` in Wh or kWh);
- ``NotifyEVChargingNeeds`` (ISO 15118: the car's departure time and energy) as the session's
  stated needs.

After each re-plan it sends every charger with a transaction a ``SetChargingProfile``: a
``TxProfile`` for the transaction, an absolute schedule in W from the plan's first step, one period
per change of power. A profile goes out only where it changes what the EVSE holds: where the new
plan differs from the accepted profile between now and that profile's end, or where that profile
runs out within ``resend_s`` (default 1.5 h, half the default window: a charger always holds the
plan well ahead, should the CSMS go quiet). A rejected profile is logged (``profile_rejected`` in
the station's log) and sent again with the next plan; a charger that reconnects (a new
``BootNotification``) gets all its profiles again.

Security profile 1: each charging station is known by its id and a password (HTTP Basic
authentication in the websocket handshake); an unknown id or a wrong password gets a 401 before
any OCPP message.

``clock="events"`` (a replay, a simulation): the station's time is the messages' timestamps and a
re-plan waits for a tick (``POST /tick``); ``clock="wall"`` (default): re-plans follow each event
after ``debounce_s`` and at least every ``tick_s`` seconds of the server's clock.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import hmac
import logging
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

try:
    import websockets
    from ocpp.routing import after, on
    from ocpp.v201 import ChargePoint as _OcppChargePoint
    from ocpp.v201 import call, call_result
except ImportError as exc:  # pragma: no cover - reported by evopt ocpp in one line
    raise ImportError("OCPP needs the ocpp and websockets packages: pip install 'evopt-charge[service]'") from exc

from ..errors import InputError
from .live import LiveStation

log = logging.getLogger("evopt.ocpp")
SUBPROTOCOL = "ocpp2.0.1"


@dataclass
class Charger:
    """A charging station the CSMS knows: its password, port group and limit per EVSE [kW]."""

    id: str
    password: str
    port: str | None = None
    max_kw: float | None = None
    evses: int = 1


@dataclass(frozen=True)
class Held:
    """A charging schedule as the charger holds it: from ``start_s`` to ``end_s`` [s since the
    epoch], the limit ``kw`` [kW] from each of ``at_s`` (the periods' starts) on."""

    start_s: float
    end_s: float
    at_s: np.ndarray
    kw: np.ndarray

    @classmethod
    def of(cls, start: str, periods, duration_s: int) -> "Held":
        t0 = pd.Timestamp(start).timestamp()
        off = np.array([p[0] for p in periods], float)
        # the limits as sent: W with one decimal
        kw = np.round(np.array([p[1] for p in periods], float) * 1000.0, 1) / 1000.0
        return cls(t0, t0 + duration_s, t0 + off, kw)

    def at(self, t: np.ndarray) -> np.ndarray:
        i = np.searchsorted(self.at_s, t, side="right") - 1
        return np.where(i >= 0, self.kw[np.maximum(i, 0)], 0.0)

    def same(self, other: "Held", now_s: float) -> bool:
        """Whether ``other`` sets the same limits as this from ``now_s`` to this one's end."""
        if other.start_s > now_s or other.end_s < self.end_s:
            return False
        cuts = np.concatenate(([now_s], self.at_s, other.at_s))
        cuts = cuts[(cuts >= now_s) & (cuts < self.end_s)]
        return bool(np.all(np.abs(self.at(cuts) - other.at(cuts)) < 5e-5))


def chargers_from(spec: Mapping[str, Mapping]) -> dict[str, Charger]:
    """Chargers from ``{id: {password, port, max_kw, evses}}`` (a TOML table or JSON object)."""
    out = {}
    for cid, c in spec.items():
        if not isinstance(c, Mapping) or not c.get("password"):
            raise InputError(f"chargers: {cid!r} needs a password (OCPP security profile 1)")
        bad = sorted(set(c) - {"password", "port", "max_kw", "evses"})
        if bad:
            raise InputError(f"chargers: {cid!r}: unknown key(s) {bad}")
        out[str(cid)] = Charger(id=str(cid), password=str(c["password"]), port=c.get("port"),
                                max_kw=None if c.get("max_kw") is None else float(c["max_kw"]),
                                evses=int(c.get("evses", 1)))
    return out


def read_chargers(path: str) -> dict[str, Charger]:
    """Chargers from a TOML or JSON file: ``[chargers.<id>]`` tables (or a top-level mapping)."""
    import json
    import tomllib
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise InputError(f"chargers file {path}: not found")
    try:
        text = p.read_text(encoding="utf-8")
        spec = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"chargers file {path}: {' '.join(str(exc).split())}") from None
    spec = spec.get("chargers", spec)
    if not isinstance(spec, Mapping) or not spec:
        raise InputError(f"chargers file {path}: no chargers (expected [chargers.<id>] tables)")
    try:
        return chargers_from(spec)
    except InputError as exc:
        raise InputError(f"chargers file {path}: {exc}") from None


def _register_kwh(meter_value: list | None) -> tuple[str, float] | None:
    """The last energy register reading in ``meterValue`` entries: (timestamp, kWh)."""
    best = None
    for mv in meter_value or []:
        for sv in mv.get("sampled_value", []):
            if sv.get("measurand", "Energy.Active.Import.Register") != "Energy.Active.Import.Register":
                continue
            unit = (sv.get("unit_of_measure") or {}).get("unit", "Wh")
            mult = 10.0 ** (sv.get("unit_of_measure") or {}).get("multiplier", 0)
            kwh = float(sv["value"]) * mult / (1000.0 if unit == "Wh" else 1.0)
            best = (mv["timestamp"], kwh)
    return best


class _Station(_OcppChargePoint):
    """The CSMS's side of one charging station's connection."""

    def __init__(self, cid: str, connection, csms: "CSMS") -> None:
        super().__init__(cid, connection, response_timeout=15)
        self.csms = csms

    @on("BootNotification")
    async def on_boot(self, charging_station, reason, **_):
        return call_result.BootNotification(current_time=self.csms.clock_iso(), interval=300, status="Accepted")

    @after("BootNotification")
    async def after_boot(self, **_):
        # a charger that (re)boots may have lost its profiles: all of them go out again
        for key in [k for k in self.csms.held if k[0] == self.id]:
            del self.csms.held[key]
        await self.csms.push(only=self.id)

    @on("Heartbeat")
    async def on_heartbeat(self, **_):
        return call_result.Heartbeat(current_time=self.csms.clock_iso())

    @on("StatusNotification")
    async def on_status(self, timestamp, connector_status, evse_id, connector_id, **_):
        self.csms.status[(self.id, int(evse_id), int(connector_id))] = connector_status
        return call_result.StatusNotification()

    @on("Authorize")
    async def on_authorize(self, id_token, **_):
        return call_result.Authorize(id_token_info={"status": "Accepted"})

    @on("TransactionEvent")
    async def on_transaction(self, event_type, timestamp, trigger_reason, seq_no, transaction_info,
                             meter_value=None, evse=None, **_):
        await self.csms.transaction(self.id, event_type, timestamp, transaction_info, meter_value, evse)
        return call_result.TransactionEvent()

    @after("TransactionEvent")
    async def after_transaction(self, **_):
        self.csms.kick()

    @on("MeterValues")
    async def on_meter_values(self, evse_id, meter_value, **_):
        await self.csms.meter_values(self.id, int(evse_id), meter_value)
        return call_result.MeterValues()

    @after("MeterValues")
    async def after_meter_values(self, **_):
        self.csms.kick()

    @on("NotifyEVChargingNeeds")
    async def on_needs(self, evse_id, charging_needs, **_):
        await self.csms.needs(self.id, int(evse_id), charging_needs)
        return call_result.NotifyEVChargingNeeds(status="Accepted")

    @after("NotifyEVChargingNeeds")
    async def after_needs(self, **_):
        self.csms.kick()


class CSMS:
    """The OCPP 2.0.1 central system of a live station (module docstring)."""

    def __init__(self, live: LiveStation, chargers: Mapping[str, Charger] | Mapping[str, Mapping], *,
                 clock: str = "wall", debounce_s: float = 0.2, tick_s: float = 60.0,
                 resend_s: float = 5400.0) -> None:
        if clock not in ("wall", "events"):
            raise InputError(f"clock = {clock!r} must be 'wall' or 'events'")
        self.live = live
        self.chargers = {k: (v if isinstance(v, Charger) else chargers_from({k: v})[k]) for k, v in chargers.items()}
        self.clock, self.debounce_s, self.tick_s = clock, float(debounce_s), float(tick_s)
        self.resend_s = float(resend_s)
        #: the connected charging stations, by id
        self.links: dict[str, _Station] = {}
        self.status: dict = {}
        #: per charger and EVSE, the transaction on it
        self.on_evse: dict[tuple[str, int], str] = {}
        #: per charger and EVSE, the profile it accepted: (transaction, Held)
        self.held: dict[tuple[str, int], tuple[str, Held]] = {}
        self.sent = 0
        self.unchanged = 0
        self.rejected = 0
        self.push_seconds: list[float] = []
        #: per push: when its last profile was answered (``time.perf_counter``), how many it sent
        self.pushed: list[tuple[float, int]] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._kick_handle = None
        self._replanning = False
        self._again = False
        self._local = threading.local()
        self._profile_id = int(time.time()) % 1_000_000
        for s in live.sessions.values():  # a restarted CSMS: the transactions still open
            if s.departure is None and s.charger is not None and s.evse is not None:
                self.on_evse[(s.charger, int(s.evse))] = s.session_id
        live.listeners.append(self._on_plan)

    # ---- the connection ------------------------------------------------------------------
    def clock_iso(self) -> str:
        return pd.Timestamp.now(tz="UTC").isoformat()

    def _check(self, connection, request):
        path = request.path.split("?")[0].rstrip("/")
        cid = path.rsplit("/", 1)[-1] if path.startswith("/ocpp/") else None
        charger = self.chargers.get(cid) if cid else None
        if charger is None:
            return connection.respond(404, "unknown charging station\n")
        header = request.headers.get("Authorization", "")
        user = password = None
        if header.startswith("Basic "):
            try:
                user, _, password = base64.b64decode(header[6:], validate=True).decode().partition(":")
            except (binascii.Error, UnicodeDecodeError):
                pass
        if user != cid or not hmac.compare_digest((password or "").encode(), charger.password.encode()):
            response = connection.respond(401, "charging station id and password required\n")
            response.headers["WWW-Authenticate"] = 'Basic realm="evopt"'
            return response
        return None

    async def _handler(self, connection) -> None:
        cid = connection.request.path.split("?")[0].rstrip("/").rsplit("/", 1)[-1]
        if connection.subprotocol != SUBPROTOCOL:
            await connection.close(1002, f"subprotocol {SUBPROTOCOL} required")
            return
        cp = _Station(cid, connection, self)
        self.links[cid] = cp
        self.live.store.append("charger_connected", self.clock_iso(), {"charger": cid})
        try:
            await cp.start()
        except websockets.ConnectionClosed:
            pass
        finally:
            if self.links.get(cid) is cp:
                del self.links[cid]
            self.live.store.append("charger_disconnected", self.clock_iso(), {"charger": cid})

    async def serve(self, host: str = "127.0.0.1", port: int = 9000):
        """Start listening (returns the websockets server; ``await server.serve_forever()``)."""
        self._loop = asyncio.get_running_loop()
        server = await websockets.serve(self._handler, host, port, subprotocols=[SUBPROTOCOL],
                                        process_request=self._check, max_size=2**20)
        if self.clock == "wall":
            asyncio.ensure_future(self._ticker())
        return server

    async def _ticker(self) -> None:
        while True:
            await asyncio.sleep(self.tick_s)
            if self.live.config is not None:
                try:
                    await asyncio.to_thread(self.live.handle, "tick", {"time": self.clock_iso()})
                except InputError as exc:
                    log.warning("tick: %s", exc)

    # ---- messages in -----------------------------------------------------------------------
    async def _take(self, kind: str, payload: dict) -> None:
        try:
            await asyncio.to_thread(self.live.handle, kind, payload, False)
        except InputError as exc:
            # a charger's report the station cannot take is logged, not fatal for the connection
            log.warning("%s: %s", kind, exc)

    async def transaction(self, cid: str, event_type: str, timestamp: str, info: dict, meter_value, evse) -> None:
        tx = str(info["transaction_id"])
        reading = _register_kwh(meter_value)
        if event_type == "Started":
            evse_id = int((evse or {}).get("id", 1))
            c = self.chargers[cid]
            body = {"session_id": tx, "time": timestamp, "charger": cid, "evse": evse_id,
                    "meter_start_kwh": reading[1] if reading else 0.0}
            if c.port is not None:
                body["port"] = c.port
            if c.max_kw is not None:
                body["max_kw"] = c.max_kw
            self.on_evse[(cid, evse_id)] = tx
            await self._take("session_start", body)
            return
        s = self.live.sessions.get(tx)
        if s is None:
            log.warning("transaction %s of %s: not started here", tx, cid)
            return
        start = float(s.start.get("meter_start_kwh", 0.0))
        if event_type == "Ended":
            for key, v in list(self.on_evse.items()):
                if v == tx:
                    del self.on_evse[key]
                    self.held.pop(key, None)
            await self._take("session_stop", {"session_id": tx, "time": timestamp,
                                              **({"delivered_kwh": reading[1] - start} if reading else {})})
            return
        if reading:
            await self._take("meter", {"session_id": tx, "time": reading[0], "delivered_kwh": reading[1] - start})
        state = info.get("charging_state")
        if state:
            await self._take("charging_state", {"session_id": tx, "time": timestamp, "state": state})

    async def meter_values(self, cid: str, evse_id: int, meter_value) -> None:
        tx = self.on_evse.get((cid, evse_id))
        reading = _register_kwh(meter_value)
        if tx is None or reading is None:
            return
        start = float(self.live.sessions[tx].start.get("meter_start_kwh", 0.0))
        await self._take("meter", {"session_id": tx, "time": reading[0], "delivered_kwh": reading[1] - start})

    async def needs(self, cid: str, evse_id: int, needs: dict) -> None:
        tx = self.on_evse.get((cid, evse_id))
        if tx is None:
            return
        body: dict = {"session_id": tx}
        if needs.get("departure_time"):
            body["departure"] = needs["departure_time"]
        params = needs.get("ac_charging_parameters") or needs.get("dc_charging_parameters") or {}
        if params.get("energy_amount") is not None:
            body["energy_kwh"] = float(params["energy_amount"]) / 1000.0
        await self._take("session_update", body)

    # ---- re-plans and profiles out ---------------------------------------------------------
    def kick(self) -> None:
        """An event came in: re-plan after ``debounce_s`` of quiet (wall clock only); one re-plan at a
        time, another after it if events came in meanwhile."""
        if self.clock != "wall":
            return
        if self._kick_handle is not None:
            self._kick_handle.cancel()
        self._kick_handle = asyncio.get_running_loop().call_later(self.debounce_s, self._start_replan)

    def _start_replan(self) -> None:
        self._kick_handle = None
        if self._replanning:
            self._again = True
            return
        self._replanning = True
        asyncio.ensure_future(self._replan_loop())

    async def _replan_loop(self) -> None:
        try:
            while True:
                self._again = False
                plan = await asyncio.to_thread(self._replan_here)
                if plan is not None:
                    await self.push(plan=plan)
                if not self._again:
                    break
        finally:
            self._replanning = False

    def _replan_here(self) -> dict | None:
        """Re-plan in a worker thread; the caller sends the profiles (the listener must not wait)."""
        self._local.quiet = True
        try:
            before = self.live.plan
            self.live.maybe_replan()
            return self.live.plan if self.live.plan is not before else None
        finally:
            self._local.quiet = False

    def _on_plan(self, plan: dict) -> None:
        """A listener of the live station: send the new plan's profiles (from any thread). A re-plan
        the CSMS made itself sends them on return; another (a tick over HTTP) waits until they are
        sent, so its answer means the chargers have their profiles."""
        if self._loop is None or getattr(self._local, "quiet", False):
            return
        fut = asyncio.run_coroutine_threadsafe(self.push(plan=plan), self._loop)
        try:
            in_loop = asyncio.get_running_loop() is self._loop
        except RuntimeError:
            in_loop = False
        if not in_loop:
            fut.result(timeout=60)

    async def push(self, plan: dict | None = None, only: str | None = None) -> None:
        """Send each connected charger the profiles of its transactions (of ``plan``, default the
        live station's current plan)."""
        plan = plan if plan is not None else self.live.plan
        if plan is None:
            return
        t0 = time.perf_counter()
        profiles = LiveStation.profiles(plan)
        now = pd.Timestamp(plan["made_at"]).timestamp()
        duration = int(round((plan["w1"] - plan["w0"]) * float(plan["step_s"])))
        jobs = []
        for (cid, evse_id), tx in list(self.on_evse.items()):
            if only is not None and cid != only:
                continue
            cp = self.links.get(cid)
            if cp is None:
                continue
            start, periods = profiles.get(tx, (plan["made_at"], [(0, 0.0)]))
            new = Held.of(start, periods, duration)
            old = self.held.get((cid, evse_id))
            if old is not None and old[0] == tx and old[1].end_s - now > self.resend_s and old[1].same(new, now):
                self.unchanged += 1
                continue
            # a car without a profile yet first: each connection carries one call at a time (OCPP-J)
            jobs.append((old is not None and old[0] == tx, len(jobs), cp, evse_id, tx, start, periods, new))
        if jobs:
            jobs.sort(key=lambda j: j[:2])
            await asyncio.gather(*(self._send_profile(cp, evse_id, tx, start, periods, plan, new)
                                   for _, _, cp, evse_id, tx, start, periods, new in jobs))
            done = time.perf_counter()
            self.push_seconds.append(done - t0)
            self.pushed.append((done, len(jobs)))

    async def _send_profile(self, cp: _Station, evse_id: int, tx: str, start: str, periods, plan: dict,
                            new: "Held") -> None:
        self._profile_id += 1
        self.held.pop((cp.id, evse_id), None)
        profile = tx_profile(self._profile_id, tx, start, periods, int(new.end_s - new.start_s))
        try:
            # built here to the schema (a test validates one against it): validating each of hundreds a
            # re-plan costs more than the re-plan (measured in benchmarks/bench_live.py)
            res = await cp.call(call.SetChargingProfile(evse_id=evse_id, charging_profile=profile),
                                skip_schema_validation=True)
        except (asyncio.TimeoutError, websockets.ConnectionClosed) as exc:
            log.warning("SetChargingProfile to %s EVSE %s: %s", cp.id, evse_id, type(exc).__name__)
            return
        self.sent += 1
        if res is not None and res.status == "Accepted":
            self.held[(cp.id, evse_id)] = (tx, new)
        else:
            self.rejected += 1
            await asyncio.to_thread(self.live.store.append, "profile_rejected", self.clock_iso(),
                                    {"charger": cp.id, "evse": evse_id, "session_id": tx,
                                     "status": None if res is None else res.status})


def tx_profile(profile_id: int, tx: str, start: str, periods, duration_s: int) -> dict:
    """A ``TxProfile`` for transaction ``tx``: an absolute schedule from ``start`` (ISO 8601) of
    ``(offset [s], power [kW])`` periods, as W with one decimal (the schema's limit), ``duration_s`` long."""
    return {"id": profile_id, "stack_level": 0, "charging_profile_purpose": "TxProfile",
            "charging_profile_kind": "Absolute", "transaction_id": tx,
            "charging_schedule": [{"id": profile_id, "start_schedule": start, "duration": int(duration_s),
                                   "charging_rate_unit": "W",
                                   "charging_schedule_period": [{"start_period": int(off), "limit": round(kw * 1000.0, 1)}
                                                                for off, kw in periods]}]}


def run_csms(live: LiveStation, chargers: Mapping, *, host: str = "127.0.0.1", port: int = 9000,
             http_port: int | None = 8000, token: str | None = None, clock: str = "wall") -> None:
    """Run the CSMS and, on ``http_port``, the REST service on the same live station (blocking)."""
    import uvicorn

    from .app import MAX_BODY_BYTES, body_limit, create_app

    async def main() -> None:
        csms = CSMS(live, chargers, clock=clock)
        server = await csms.serve(host, port)
        tasks = [asyncio.ensure_future(server.serve_forever())]
        if http_port is not None:
            app = create_app(live.store, token=token, live=live)
            config = uvicorn.Config(body_limit(app, MAX_BODY_BYTES), host=host, port=http_port, log_level="warning")
            tasks.append(asyncio.ensure_future(uvicorn.Server(config).serve()))
        await asyncio.gather(*tasks)

    asyncio.run(main())


class CSMSThread:
    """A [`CSMS`][evopt.service.ocpp.CSMS] (and optionally the REST app) in a background thread with its own event
    loop:
    for tests, notebooks and benchmarks. ``port`` 0 picks a free port (``.port`` after start)."""

    def __init__(self, live: LiveStation, chargers: Mapping, *, host: str = "127.0.0.1", port: int = 0,
                 clock: str = "events") -> None:
        self.csms = CSMS(live, chargers, clock=clock)
        self.host, self.port = host, port
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self.loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self.loop)

        async def start():
            self.server = await self.csms.serve(self.host, self.port)
            self.port = self.server.sockets[0].getsockname()[1]
            self._ready.set()

        self.loop.run_until_complete(start())
        self.loop.run_forever()

    def start(self) -> "CSMSThread":
        self._thread.start()
        if not self._ready.wait(30):
            raise RuntimeError("the CSMS did not start")
        return self

    def stop(self) -> None:
        async def close():
            self.server.close()
            await self.server.wait_closed()
            # the clock and any re-plan in flight end with the server
            for task in asyncio.all_tasks():
                if task is not asyncio.current_task():
                    task.cancel()

        asyncio.run_coroutine_threadsafe(close(), self.loop).result(30)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(30)
