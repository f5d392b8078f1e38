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


def test_a_held_profile_is_the_same_only_where_its_limits_are():
    # closed forms: two step functions compared from now to the held profile's end
    from evopt.service.ocpp import Held

    t0 = "2021-07-22T08:00:00-07:00"
    held = Held.of(t0, [(0, 6.6), (3600, 0.0)], 3 * 3600)
    now = held.start_s + 600
    # the same limits, cut into other periods and sent from a later start, running longer
    later = "2021-07-22T08:10:00-07:00"
    assert held.same(Held.of(later, [(0, 6.6), (1800, 6.6), (3000, 0.0)], 4 * 3600), now)
    # a limit that differs for one minute two hours ahead: not the same
    assert not held.same(Held.of(later, [(0, 6.6), (3000, 0.0), (6600, 1.0), (6660, 0.0)], 4 * 3600), now)
    # 0.1 W apart is what the schema carries: the same; 1 W apart is not
    assert held.same(Held.of(later, [(0, 6.6 + 4e-5), (3000, 0.0)], 4 * 3600), now)
    assert not held.same(Held.of(later, [(0, 6.601), (3000, 0.0)], 4 * 3600), now)
    # a profile that starts after now leaves the charger without a limit until it starts
    assert not held.same(Held.of("2021-07-22T08:20:00-07:00", [(0, 6.6), (2400, 0.0)], 4 * 3600), now)
    # one that ends before the held one: the charger would lose its limits early
    assert not held.same(Held.of(later, [(0, 6.6), (3000, 0.0)], 3600), now)


def test_chargers_hold_the_plan_and_a_replan_sends_only_what_changed():
    # in process, on the station's event clock: after each re-plan every charger's limits equal the
    # committed plan's power at every minute of the next 1.5 h, though an unchanged plan sends nothing
    import numpy as np
    import pandas as pd

    from evopt.service.live import LiveStation
    from evopt.service.ocpp import CSMSThread

    live = LiveStation()
    live.configure({"station": {"ports": [{"name": "l2", "count": 6, "kw": 7.2}], "capacity_kw": 14.4},
                    "zone": ZONE, "resolution": "5min", "tariff": [[0, 10, 0.2], [10, 24, 0.4]]})
    chargers = {"g-1": {"password": "p1", "port": "l2", "max_kw": 7.2, "evses": 3},
                "g-2": {"password": "p2", "port": "l2", "max_kw": 7.2, "evses": 3}}
    csms = CSMSThread(live, chargers, clock="events").start()
    day = pd.Timestamp("2021-07-22T08:00:00-07:00")

    def plan_kw(sid, t):
        p = live.plan
        if sid not in p["sessions"]:
            return 0.0
        k = int((t - pd.Timestamp(p["day_start"])) / pd.Timedelta(seconds=p["step_s"])) - p["w0"]
        from evopt.service.live import power_at
        return power_at(p, p["sessions"].index(sid), k)

    async def run():
        g1, l1 = await connect(f"ws://127.0.0.1:{csms.port}", "g-1", "p1")
        g2, l2 = await connect(f"ws://127.0.0.1:{csms.port}", "g-2", "p2")
        on = {"a": (g1, 1), "b": (g1, 2), "c": (g2, 1), "d": (g2, 2)}
        for sid, dep, kwh in (("a", "11:00", 14.0), ("b", "12:00", 20.0), ("c", "10:30", 10.0)):
            cp, evse = on[sid]
            await cp.transaction("Started", sid, evse, day.isoformat(), 0.0, trigger="CablePluggedIn")
            await cp.needs(evse, f"2021-07-22T{dep}:00-07:00", kwh)
        checks = []

        async def replan(t):
            before = csms.csms.sent
            await asyncio.to_thread(live.handle, "tick", {"time": t.isoformat()}, False)
            await asyncio.to_thread(live.replan, "asked")
            minutes = t + pd.to_timedelta(np.arange(0, 90), "min")
            worst = max(abs(on[sid][0].limit_kw(sid, m) - plan_kw(sid, m))
                        for sid in live.plan["sessions"] for m in minutes)
            checks.append((csms.csms.sent - before, worst))

        await replan(day)
        await replan(day)  # nothing new: the same plan
        cp, evse = on["d"]
        await cp.transaction("Started", "d", evse, (day + pd.Timedelta("10min")).isoformat(), 0.0,
                             trigger="CablePluggedIn")
        await cp.needs(evse, "2021-07-22T10:00:00-07:00", 12.0)
        await replan(day + pd.Timedelta("10min"))
        for task in (l1, l2):
            task.cancel()
        await g1._connection.close()
        await g2._connection.close()
        return checks

    try:
        checks = asyncio.run(run())
    finally:
        csms.stop()
    (first, w1), (same, w2), (new, w3) = checks
    assert first == 3 and same == 0 and 1 <= new <= 4, checks
    assert max(w1, w2, w3) < 1e-4, checks
