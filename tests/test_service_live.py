"""The live station over HTTP (issue 21): a real uvicorn on 127.0.0.1 with its state in SQLite.

References: the same day replayed in process (the service must give the same energy and cost), a
run that is never interrupted (a service killed with SIGKILL and restarted must continue it with
nothing lost), and the count of what the clients sent (every acknowledged event is in the log).
"""

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import httpx
import pandas as pd
import pytest

from evopt.service.live import LiveConfig, LiveStation
from evopt.service.replay import DayReplay, replay_day
from live_helpers import Service, free_port, stated_day

ZONE = "America/Los_Angeles"
TOKEN = "s3cret-token-for-tests"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


class Server(Service):
    """``evopt serve`` on a state file that outlives it."""

    def __init__(self, state, token=TOKEN):
        self.state, self.port = state, free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        args = ["serve", "--port", str(self.port), "--state", str(state), "--clock", "events"]
        super().__init__(args + (["--token", token] if token else []), self.url + "/health")


@pytest.fixture(scope="module")
def acn_day():
    return stated_day()


def setup_body(station) -> dict:
    return LiveConfig(station=station, zone=ZONE, resolution="5min", restart="30min").to_dict()


def http_sender(url: str, client: httpx.Client):
    def send(batch):
        r = client.post(url + "/events", json={"events": batch}, headers=AUTH, timeout=60)
        assert r.status_code == 200, r.text
        return r.json()
    return send


def test_tokens_are_required_and_checked(tmp_path):
    srv = Server(tmp_path / "s.sqlite").start()
    try:
        assert httpx.get(srv.url + "/health").status_code == 200  # open: a load balancer's probe
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"X-API-Key": "wrong"}):
            r = httpx.get(srv.url + "/setpoints", headers=headers)
            assert r.status_code == 401 and "token" in r.json()["detail"]
        assert httpx.get(srv.url + "/events", headers={"X-API-Key": TOKEN}).status_code == 200
    finally:
        srv.stop()


def test_a_public_address_without_a_token_is_refused(tmp_path):
    r = subprocess.run([sys.executable, "-m", "evopt.cli", "serve", "--host", "0.0.0.0", "--port", str(free_port()),
                        "--state", str(tmp_path / "s.sqlite")], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "EVOPT_TOKEN": ""})
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "needs an API token" in lines[0] and "Traceback" not in r.stderr


def test_the_rest_calls_of_a_station_system(tmp_path, acn_day):
    station, _, _ = acn_day
    srv = Server(tmp_path / "s.sqlite").start()
    try:
        with httpx.Client(headers=AUTH, timeout=30) as c:
            assert c.put(srv.url + "/station", json={"station": {"slots": 2, "slot_kw": 7.0, "capacity_kw": 50},
                                                     "zone": ZONE, "resolution": "5min",
                                                     "tariff": [[0, 24, 0.2]]}).status_code == 200
            # naive times are read in the station's zone
            r = c.post(srv.url + "/sessions", json={"session_id": "tx-1", "time": "2021-07-22T08:00:00",
                                                    "departure": "2021-07-22T12:00:00", "energy_kwh": 7.0,
                                                    "max_kw": 7.0})
            assert r.status_code == 200, r.text
            assert r.json()["replanned"] == "arrival" and r.json()["setpoints_kw"]["tx-1"] == pytest.approx(7.0)
            plan = c.get(srv.url + "/plan").json()
            assert plan["reason"] == "arrival" and plan["step_s"] == 300
            rows = pd.DataFrame(plan["rows"])
            # closed form: 7 kWh at 7 kW under a flat price is the first hour at full power
            assert rows.power_kw.sum() * 5 / 60 == pytest.approx(7.0, abs=1e-6)
            assert pd.Timestamp(rows.time.iloc[0]) == pd.Timestamp("2021-07-22T08:00:00", tz=ZONE)
            assert c.post(srv.url + "/sessions/tx-1/meter", json={"time": "2021-07-22T08:30:00",
                                                                  "delivered_kwh": 3.5}).status_code == 200
            r = c.post(srv.url + "/sessions/tx-1/stop", json={"time": "2021-07-22T08:40:00", "delivered_kwh": 4.0})
            assert r.json()["replanned"] == "left early" and r.json()["setpoints_kw"] == {}
            s = c.get(srv.url + "/sessions").json()["sessions"]
            assert s[0]["delivered_kwh"] == 4.0 and s[0]["departure"].startswith("2021-07-22T08:40:00")
            log = c.get(srv.url + "/events").json()["events"]
            assert [e["kind"] for e in log] == ["session_start", "meter", "session_stop"]
            r = c.post(srv.url + "/sessions/ghost/meter", json={"delivered_kwh": 1.0})
            assert r.status_code == 422 and "session 'ghost' has not started" in r.json()["detail"]
            api = c.get(srv.url + "/openapi.json").json()
            assert api["paths"]["/sessions"]["post"]["summary"] == "A car plugged in"
            assert "examples" in api["components"]["schemas"]["SessionStartIn"]
    finally:
        srv.stop()


def test_a_real_day_through_the_service_killed_mid_day_loses_nothing(tmp_path, acn_day):
    station, known, series = acn_day
    ref = replay_day(LiveStation_for(station).handle_many, station, known, series, resolution="5min")
    srv = Server(tmp_path / "s.sqlite").start()
    try:
        with httpx.Client(timeout=60) as c:
            assert c.put(srv.url + "/station", json=setup_body(station), headers=AUTH).status_code == 200
            rp = DayReplay(http_sender(srv.url, c), station, known, series, resolution="5min")
            rp.run(140)
            before_plan = c.get(srv.url + "/plan", headers=AUTH).json()
            acked = rp.events
        srv.kill()
        srv.start()
        with httpx.Client(timeout=60) as c:
            assert c.get(srv.url + "/plan", headers=AUTH).json() == before_plan
            logged = c.get(srv.url + "/events", params={"limit": 100_000}, headers=AUTH).json()["events"]
            rp.send = http_sender(srv.url, c)
            out = rp.run()
    finally:
        srv.stop()
    # every event acknowledged before the kill is in the log (ticks are not events: they are not kept)
    ticks = 140
    assert len(logged) == acked - ticks
    assert out.delivered_kwh == pytest.approx(ref.delivered_kwh, abs=1e-9)
    assert out.cost == pytest.approx(ref.cost, abs=1e-9)


def LiveStation_for(station):
    live = LiveStation()
    live.configure(LiveConfig(station=station, zone=ZONE, resolution="5min", restart="30min"))
    return live


def test_fifty_concurrent_clients_are_all_taken(tmp_path):
    srv = Server(tmp_path / "s.sqlite").start()
    try:
        httpx.put(srv.url + "/station", headers=AUTH, json={
            "station": {"slots": 60, "slot_kw": 7.0, "capacity_kw": 200}, "zone": ZONE, "resolution": "5min"})

        def client(i):
            with httpx.Client(headers=AUTH, timeout=120) as c:
                sid = f"car-{i:02d}"
                codes = [c.post(srv.url + "/sessions", json={"session_id": sid, "time": "2021-07-22T08:00:00",
                                                              "departure": "2021-07-22T17:00:00",
                                                              "energy_kwh": 10.0 + i % 7}).status_code]
                for k in range(1, 4):
                    codes.append(c.post(srv.url + f"/sessions/{sid}/meter",
                                        json={"time": f"2021-07-22T08:{5 * k:02d}:00",
                                              "delivered_kwh": 0.5 * k}).status_code)
                return codes

        with ThreadPoolExecutor(50) as pool:
            codes = [x for cs in pool.map(client, range(50)) for x in cs]
        assert codes == [200] * 200
        log = httpx.get(srv.url + "/events", headers=AUTH, params={"limit": 1000}).json()["events"]
        assert len(log) == 200 and len({e["seq"] for e in log}) == 200
        s = httpx.get(srv.url + "/sessions", headers=AUTH).json()["sessions"]
        assert len(s) == 50 and sum(x["delivered_kwh"] for x in s) == pytest.approx(50 * 1.5)
    finally:
        srv.stop()


def test_oversized_and_malformed_requests_get_one_line(tmp_path):
    srv = Server(tmp_path / "s.sqlite").start()
    try:
        big = b'{"events": [' + b",".join([b'{"kind": "tick"}'] * 200_000) + b"]}"
        r = httpx.post(srv.url + "/events", content=big, headers={**AUTH, "content-type": "application/json"})
        assert r.status_code == 413 and "over the limit" in r.json()["detail"]
        r = httpx.post(srv.url + "/events", content=b"{not json", headers={**AUTH, "content-type": "application/json"})
        assert r.status_code == 422 and "Traceback" not in r.text and "/work" not in r.text
        r = httpx.post(srv.url + "/tick", json={}, headers=AUTH)
        assert r.status_code == 422 and r.json()["detail"].startswith("the live station is not set up")
    finally:
        srv.stop()


def test_the_openapi_examples_are_accepted(tmp_path):
    """Every example the OpenAPI document shows is a request the service takes (200), in order:
    the live station's setup, a session; the stateless day."""
    srv = Server(tmp_path / "s.sqlite").start()
    try:
        with httpx.Client(headers=AUTH, timeout=60) as c:
            schemas = c.get(srv.url + "/openapi.json").json()["components"]["schemas"]
            for name, method, path in (("StationSetupIn", "PUT", "/station"), ("SessionStartIn", "POST", "/sessions"),
                                       ("ScheduleIn", "POST", "/schedule")):
                (example,) = schemas[name]["examples"]
                r = c.request(method, srv.url + path, json=example)
                assert r.status_code == 200, (name, r.text)
            paths = c.get(srv.url + "/openapi.json").json()["paths"]
            assert all(op.get("summary") for p in paths.values() for op in p.values()), "an endpoint without a summary"
    finally:
        srv.stop()
