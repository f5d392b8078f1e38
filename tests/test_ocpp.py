"""OCPP 2.0.1 smart charging (issue 21): a real ``evopt ocpp`` (websocket CSMS and REST API) on
127.0.0.1, driven by simulated charging stations (the ``ocpp`` package's charger side) that draw
what their profiles allow.

References: the offline engine :func:`evopt.schedule_day` on the same real ACN day with the same
information (the stated departure and energy, as ISO 15118 gives them over NotifyEVChargingNeeds),
which the replay must equal within the issue's 0.5 % through a dropped connection and a SIGKILL of
the service; the OCPP schemas (a malformed message gets a CallError, not a crash).
"""

import asyncio
import base64
import json
import time

import httpx
import pytest
import websockets

from evopt.service.chargers import OCPPSender, connect
from evopt.service.live import LiveConfig
from evopt.service.ocpp import SUBPROTOCOL
from evopt.service.replay import DayReplay
from live_helpers import Service, free_port, offline_engine, stated_day

ZONE = "America/Los_Angeles"
TOKEN = "ocpp-test-token"
H = {"Authorization": f"Bearer {TOKEN}"}
CHARGERS = {"dc-1": {"password": "pw-dc-1", "port": "dc", "max_kw": 50.0, "evses": 3},
            "l2-1": {"password": "pw-l2-1", "port": "l2", "max_kw": 6.6, "evses": 6},
            "l2-2": {"password": "pw-l2-2", "port": "l2", "max_kw": 6.6, "evses": 6}}


class CSMSProcess(Service):
    """``evopt ocpp`` (the websocket CSMS and the REST API) on a state file that outlives it."""

    def __init__(self, tmp_path):
        chargers = tmp_path / "chargers.json"
        chargers.write_text(json.dumps({"chargers": CHARGERS}))
        self.ws_port, self.http_port = free_port(), free_port()
        self.ws = f"ws://127.0.0.1:{self.ws_port}"
        self.http = f"http://127.0.0.1:{self.http_port}"
        super().__init__(["ocpp", "--chargers", str(chargers), "--port", str(self.ws_port), "--http-port",
                          str(self.http_port), "--state", str(tmp_path / "state.sqlite"), "--clock", "events",
                          "--token", TOKEN], self.http + "/health")


@pytest.fixture(scope="module")
def acn_day():
    # what a car says over ISO 15118: its departure and energy, no interval
    station, known, series = stated_day(intervals=False)
    return station, known, series, offline_engine(station, known, series)


def test_a_real_day_over_ocpp_through_a_dropped_link_and_a_sigkill_is_the_offline_engines(tmp_path, acn_day):
    station, known, series, ref = acn_day
    srv = CSMSProcess(tmp_path).start()
    sender = None
    try:
        setup = LiveConfig(station=station, zone=ZONE, resolution="5min", restart="30min").to_dict()
        assert httpx.put(srv.http + "/station", json=setup, headers=H).status_code == 200
        sender = OCPPSender(srv.ws, srv.http, CHARGERS, token=TOKEN)
        rp = DayReplay(sender, station, known, series, resolution="5min")
        rp.run(110)
        # a network fault: the charger comes back, boots, and is sent its profiles again
        profiles = dict(sender.stations["l2-1"].profiles)
        sender.drop("l2-1")
        sender.stations["l2-1"].profiles.clear()
        sender.reconnect("l2-1")
        deadline = time.time() + 10
        while time.time() < deadline and set(sender.stations["l2-1"].profiles) != set(profiles):
            time.sleep(0.05)
        assert set(sender.stations["l2-1"].profiles) == set(profiles)
        rp.run(60)
        # the service is killed and restarted on its file; the chargers reconnect
        srv.kill()
        srv.start()
        for cid in CHARGERS:
            sender.reconnect(cid)
        out = rp.run()
        log = httpx.get(srv.http + "/events", params={"limit": 100_000}, headers=H).json()["events"]
    finally:
        if sender is not None:
            sender.close()
        srv.stop()
    ref_kwh, ref_cost = float(ref.vehicles.delivered_kwh.sum()), float(ref.costs["ev"])
    assert out.delivered_kwh == pytest.approx(ref_kwh, rel=5e-3)
    assert out.cost == pytest.approx(ref_cost, rel=5e-3)
    kinds = [e["kind"] for e in log]
    assert kinds.count("session_start") == len(known) and kinds.count("charger_disconnected") >= 1


def test_chargers_are_known_by_id_and_password(tmp_path):
    srv = CSMSProcess(tmp_path).start()

    async def attempts():
        codes = []
        for cid, pw in (("l2-1", "wrong"), ("nobody", "pw"), ("l2-1", None)):
            headers = {"Authorization": "Basic " + base64.b64encode(f"{cid}:{pw}".encode()).decode()} if pw else {}
            try:
                async with websockets.connect(f"{srv.ws}/ocpp/{cid}", subprotocols=[SUBPROTOCOL],
                                              additional_headers=headers):
                    codes.append(101)
            except websockets.InvalidStatus as exc:
                codes.append(exc.response.status_code)
        cp, task = await connect(srv.ws, "l2-1", "pw-l2-1")
        task.cancel()
        await cp._connection.close()
        return codes

    try:
        assert asyncio.run(attempts()) == [401, 404, 401]
    finally:
        srv.stop()


def test_malformed_ocpp_messages_get_a_call_error_and_the_link_stays_up(tmp_path):
    srv = CSMSProcess(tmp_path).start()

    async def talk():
        auth = base64.b64encode(b"l2-2:pw-l2-2").decode()
        async with websockets.connect(f"{srv.ws}/ocpp/l2-2", subprotocols=[SUBPROTOCOL],
                                      additional_headers={"Authorization": f"Basic {auth}"}) as ws:
            await ws.send("this is not OCPP")
            await ws.send(json.dumps([2, "m1", "BootNotification", {"reason": "PowerUp"}]))  # no chargingStation
            err = json.loads(await asyncio.wait_for(ws.recv(), 10))
            await ws.send(json.dumps([2, "m2", "Heartbeat", {}]))
            ok = json.loads(await asyncio.wait_for(ws.recv(), 10))
            return err, ok

    try:
        err, ok = asyncio.run(talk())
    finally:
        srv.stop()
    assert err[0] == 4 and err[1] == "m1" and err[2] in ("FormationViolation", "OccurrenceConstraintViolation",
                                                         "ProtocolError", "TypeConstraintViolation")
    assert ok[0] == 3 and ok[1] == "m2" and "currentTime" in ok[2]


def test_a_rejected_profile_is_logged_and_sent_again(tmp_path):
    srv = CSMSProcess(tmp_path).start()
    sender = None
    try:
        httpx.put(srv.http + "/station", headers=H, json={
            "station": {"ports": [{"name": "l2", "count": 12, "kw": 6.6}], "capacity_kw": 20.0}, "zone": ZONE,
            "resolution": "5min"})
        sender = OCPPSender(srv.ws, srv.http, CHARGERS, token=TOKEN)
        cp = sender.stations["l2-1"]
        cp.reject = 1
        t = "2021-07-22T08:00:00-07:00"
        sender([{"kind": "session_start", "session_id": "a", "time": t, "departure": "2021-07-22T12:00:00-07:00",
                 "energy_kwh": 10.0, "port": "l2"}, {"kind": "tick", "time": t}])
        assert cp.received == 1 and "tx-1" not in cp.profiles
        log = httpx.get(srv.http + "/events", headers=H).json()["events"]
        assert [e["payload"]["status"] for e in log if e["kind"] == "profile_rejected"] == ["Rejected"]
        out = sender([{"kind": "tick", "time": "2021-07-22T08:30:00-07:00"}])  # the next plan (a restart)
        assert cp.received == 2 and "tx-1" in cp.profiles
        assert out["setpoints_kw"]["a"] == pytest.approx(6.6, abs=1e-3)
    finally:
        if sender is not None:
            sender.close()
        srv.stop()


def test_the_profiles_sent_are_valid_ocpp():
    """The CSMS sends its profiles without validating each (measured: it costs more than the
    re-plan); so one built from a real plan is validated here against the OCPP 2.0.1 schema."""
    from ocpp.charge_point import remove_nones, serialize_as_dict, snake_to_camel_case
    from ocpp.messages import Call, validate_payload
    from ocpp.v201 import call

    from evopt.service.live import LiveStation
    from evopt.service.ocpp import tx_profile

    live = LiveStation()
    live.configure({"station": {"slots": 2, "slot_kw": 7.0, "capacity_kw": 10.0}, "zone": ZONE, "resolution": "5min",
                    "tariff": [[0, 17, 0.2], [17, 24, 0.5]]})
    live.handle("session_start", {"session_id": "tx-9", "time": "2021-07-22T15:00:00", "departure": "2021-07-22T20:00:00",
                                  "energy_kwh": 12.0, "max_kw": 7.0})
    start, periods = live.profiles(live.plan)["tx-9"]
    assert len(periods) >= 2  # the plan changes power: several periods
    profile = tx_profile(7, "tx-9", start, periods, 3 * 3600)
    payload = remove_nones(snake_to_camel_case(serialize_as_dict(call.SetChargingProfile(evse_id=1,
                                                                                      charging_profile=profile))))
    asyncio.run(validate_payload(Call(unique_id="1", action="SetChargingProfile", payload=payload), "2.0.1"))
    # the schedule's energy is the plan's
    ends = [p[0] for p in periods[1:]] + [3 * 3600]
    wh = sum(w * 1000 * (e - s) / 3600 for (s, w), e in zip(periods, ends))
    plan = live.plan_table()
    assert wh / 1000 == pytest.approx(plan.power_kw.sum() * 5 / 60, abs=1e-3)
