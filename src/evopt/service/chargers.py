"""Simulated OCPP 2.0.1 charging stations: the charger side of the ``ocpp`` package, for rehearsals and tests.

[`SimulatedStation`][evopt.service.chargers.SimulatedStation] connects to a CSMS
([`evopt.service.ocpp`][evopt.service.ocpp]) with its id and password,
boots, reports transactions and meter values, and keeps the charging profiles it is sent: its
EVSEs draw what their profile allows. It can be told to reject profiles, or to drop its connection
and come back.

[`OCPPSender`][evopt.service.chargers.OCPPSender] turns the event batches of
[`DayReplay`][evopt.service.replay.DayReplay] into what
real chargers send (``TransactionEvent`` Started/Updated/Ended with the energy register,
``NotifyEVChargingNeeds`` with the driver's departure and energy), ticks the service's clock over
REST, and reads each car's set-point from its charger's profile: a day replayed end to end through
the websocket and the HTTP API.
"""

from __future__ import annotations

import asyncio
import base64
import itertools
import threading

import httpx
import pandas as pd
import websockets
from ocpp.routing import on
from ocpp.v201 import ChargePoint as _OcppChargePoint
from ocpp.v201 import call, call_result

from .ocpp import SUBPROTOCOL


class SimulatedStation(_OcppChargePoint):
    """One simulated charging station (module docstring): ``profiles[transaction_id]`` holds its
    latest accepted schedule; ``reject`` profiles are rejected first."""

    def __init__(self, cid: str, connection) -> None:
        super().__init__(cid, connection, response_timeout=30)
        self.profiles: dict[str, tuple[pd.Timestamp, list[tuple[int, float]], int]] = {}
        self.reject = 0
        self.received = 0
        self._seq = itertools.count()

    # a simulated charger trusts the CSMS's profiles (the tests validate them against the OCPP
    # schema once): in one process with the CSMS, validating each would measure the chargers' work
    @on("SetChargingProfile", skip_schema_validation=True)
    async def on_profile(self, evse_id, charging_profile, **_):
        self.received += 1
        if self.reject > 0:
            self.reject -= 1
            return call_result.SetChargingProfile(status="Rejected")
        sched = charging_profile["charging_schedule"][0]
        periods = [(int(p["start_period"]), float(p["limit"])) for p in sched["charging_schedule_period"]]
        self.profiles[charging_profile["transaction_id"]] = (pd.Timestamp(sched["start_schedule"]), periods,
                                                              int(sched.get("duration") or 0))
        return call_result.SetChargingProfile(status="Accepted")

    def limit_kw(self, tx: str, t: pd.Timestamp) -> float:
        """The power the profile of ``tx`` allows at ``t`` [kW] (0 without one, or past its end)."""
        if tx not in self.profiles:
            return 0.0
        start, periods, duration = self.profiles[tx]
        off = (t - start).total_seconds()
        if off < 0 or (duration and off >= duration):
            return 0.0
        limit = 0.0
        for s, w in periods:
            if s <= off + 1e-6:
                limit = w
        return limit / 1000.0

    async def boot(self) -> None:
        await self.call(call.BootNotification(charging_station={"model": "evopt-sim", "vendor_name": "evopt"},
                                              reason="PowerUp"))

    def _meter(self, t: str, kwh: float) -> list[dict]:
        return [{"timestamp": t, "sampled_value": [{"value": round(kwh * 1000.0, 3),
                                                    "measurand": "Energy.Active.Import.Register",
                                                    "unit_of_measure": {"unit": "Wh"}}]}]

    async def transaction(self, event_type: str, tx: str, evse: int, t: str, kwh: float,
                          trigger: str = "MeterValuePeriodic", state: str | None = None) -> None:
        info = {"transaction_id": tx}
        if state:
            info["charging_state"] = state
        await self.call(call.TransactionEvent(event_type=event_type, timestamp=t, trigger_reason=trigger,
                                              seq_no=next(self._seq), transaction_info=info,
                                              meter_value=self._meter(t, kwh), evse={"id": evse}))

    async def needs(self, evse: int, departure: str | None, energy_kwh: float | None) -> None:
        needs: dict = {"requested_energy_transfer": "AC_single_phase"}
        if departure:
            needs["departure_time"] = departure
        if energy_kwh is not None:
            needs["ac_charging_parameters"] = {"energy_amount": int(round(energy_kwh * 1000.0)), "ev_min_current": 6,
                                               "ev_max_current": 32, "ev_max_voltage": 240}
        await self.call(call.NotifyEVChargingNeeds(evse_id=evse, charging_needs=needs))


async def _all(coros) -> None:
    await asyncio.gather(*coros)


async def connect(url: str, cid: str, password: str) -> tuple[SimulatedStation, asyncio.Task]:
    """Connect and boot a simulated station; its message loop runs as the returned task."""
    auth = base64.b64encode(f"{cid}:{password}".encode()).decode()
    ws = await websockets.connect(f"{url}/ocpp/{cid}", subprotocols=[SUBPROTOCOL],
                                  additional_headers={"Authorization": f"Basic {auth}"})
    cp = SimulatedStation(cid, ws)
    task = asyncio.ensure_future(cp.start())
    await cp.boot()
    return cp, task


class OCPPSender:
    """Send [`DayReplay`][evopt.service.replay.DayReplay]'s batches as chargers and a station system
    would (module docstring). ``chargers`` is the CSMS's (``{id: {password, port, evses}}``); a
    session starts on the first free EVSE of a charger of its port group. ``http`` is the REST
    service's base URL and ``token`` its API token."""

    def __init__(self, ws_url: str, http: str, chargers, *, token: str | None = None) -> None:
        from .ocpp import Charger, chargers_from

        spec = {k: (v if isinstance(v, Charger) else chargers_from({k: v})[k]) for k, v in chargers.items()}
        self.ws_url, self.http = ws_url, http
        self.passwords = {k: c.password for k, c in spec.items()}
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.client = httpx.Client(timeout=120, headers=self.headers)
        self.stations: dict[str, SimulatedStation] = {}
        self._tasks: dict[str, asyncio.Task] = {}
        self.where: dict[str, tuple[str, int, str | None]] = {}
        #: session id -> the transaction id the charger uses (OCPP's are at most 36 characters)
        self.tx: dict[str, str] = {}
        self.free = [(k, e, c.port) for k, c in spec.items() for e in range(1, c.evses + 1)]
        self._meters: dict[str, float] = {}
        self._ending: dict[str, str] = {}
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self._thread.start()
        for cid in self.passwords:
            self.reconnect(cid)

    def run(self, coro, timeout: float = 120):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def reconnect(self, cid: str) -> None:
        """(Re)connect charger ``cid`` and boot it (its profiles come back from the CSMS)."""
        cp, task = self.run(connect(self.ws_url, cid, self.passwords[cid]))
        old = self.stations.get(cid)
        if old is not None:
            cp.profiles.update(old.profiles)
        self.stations[cid], self._tasks[cid] = cp, task

    def drop(self, cid: str) -> None:
        """Close charger ``cid``'s connection (as a network fault would)."""
        self.run(self.stations[cid]._connection.close())
        self._tasks[cid].cancel()

    def close(self) -> None:
        for cid in list(self.stations):
            try:
                self.drop(cid)
            except Exception:  # already closed
                pass
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(10)
        self.client.close()

    def __call__(self, batch: list[dict]) -> dict:
        out = None
        jobs = []
        for e in batch:
            kind = e["kind"]
            if kind == "prices":
                r = self.client.post(self.http + "/prices", json={"points": e["points"]})
                r.raise_for_status()
            elif kind == "tick":
                if jobs:
                    self.run(_all(jobs))
                    jobs = []
                r = self.client.post(self.http + "/tick", json={"time": e["time"]})
                r.raise_for_status()
                t = pd.Timestamp(e["time"])
                out = {"setpoints_kw": {sid: self.stations[c].limit_kw(self.tx[sid], t)
                                        for sid, (c, _, _) in self.where.items()}}
            elif kind == "session_start":
                fits = [j for j, f in enumerate(self.free) if e.get("port") in (None, f[2])]
                if not fits:
                    raise RuntimeError(f"no free EVSE for session {e['session_id']} (port {e.get('port')})")
                cid, evse, port = self.free.pop(fits[0])
                self.where[e["session_id"]] = (cid, evse, port)
                self.tx[e["session_id"]] = f"tx-{len(self.tx) + 1}"
                cp = self.stations[cid]
                # the cable goes in at the arrival (the step's events come at its start)
                self.run(cp.transaction("Started", self.tx[e["session_id"]], evse, e.get("arrival", e["time"]), 0.0,
                                        trigger="CablePluggedIn"))
                if e.get("departure") or e.get("energy_kwh") is not None:
                    self.run(cp.needs(evse, e.get("departure"), e.get("energy_kwh")))
            else:
                cid, evse, port = self.where[e["session_id"]]
                cp = self.stations[cid]
                tx = self.tx[e["session_id"]]
                if kind == "meter" and e["session_id"] in self._ending:
                    # the car left during the last step: its final reading ends the transaction
                    self.run(cp.transaction("Ended", tx, evse, self._ending.pop(e["session_id"]), e["delivered_kwh"],
                                            trigger="EVDeparted"))
                    del self.where[e["session_id"]]
                    self.free.append((cid, evse, port))
                    cp.profiles.pop(tx, None)
                elif kind == "meter":
                    # the chargers report side by side (one charger's messages in order)
                    jobs.append(cp.transaction("Updated", tx, evse, e["time"], e["delivered_kwh"]))
                elif kind == "charging_state":
                    if jobs:
                        self.run(_all(jobs))
                    jobs = []
                    self.run(cp.transaction("Updated", tx, evse, e["time"],
                                            self._meters.get(e["session_id"], 0.0), trigger="ChargingStateChanged",
                                            state=e["state"]))
                elif kind == "session_stop":
                    if e.get("delivered_kwh") is not None:
                        self.run(cp.transaction("Ended", tx, evse, e["time"], e["delivered_kwh"], trigger="EVDeparted"))
                        del self.where[e["session_id"]]
                        self.free.append((cid, evse, port))
                        cp.profiles.pop(tx, None)
                    else:
                        # the car draws its share of this step first: Ended goes with its final reading
                        self._ending[e["session_id"]] = e["time"]
            if kind == "meter":
                self._meters[e["session_id"]] = e["delivered_kwh"]
        if jobs:
            self.run(_all(jobs))
        return out if out is not None else {"setpoints_kw": {}}
