"""The HTTP service (issue 13), against a real uvicorn server started on 127.0.0.1 by the tests.

References: the same day scheduled through the Python API (the service must return its numbers),
the closed form of an unconstrained window (each vehicle at full power until served), and
pydantic's and evopt's own checks naming the field at fault.
"""

import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import json

import httpx
import pandas as pd
import pytest

import evopt

T0 = pd.Timestamp("2025-01-31 09:00", tz="UTC")


@pytest.fixture(scope="module")
def server():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "evopt.cli", "serve", "--port", str(port), "--state", ":memory:"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    for _ in range(200):
        try:
            if httpx.get(url + "/health", timeout=0.5).status_code == 200:
                break
        except httpx.HTTPError:
            time.sleep(0.1)
    else:
        proc.kill()
        pytest.fail("the service did not start")
    yield url
    proc.terminate()
    proc.wait(10)


def day_body():
    vehicles = [{"vehicle_id": f"v{i}", "arrival": (T0 + pd.Timedelta(minutes=10 * i)).isoformat(),
                 "departure": (T0 + pd.Timedelta(minutes=10 * i + 90)).isoformat(), "energy_kwh": 5.0 + i}
                for i in range(6)]
    prices = [{"time": (T0 + pd.Timedelta(minutes=15 * k)).isoformat(), "price_per_kwh": 0.1 + 0.05 * (k % 4)}
              for k in range(16)]
    return {"station": {"slots": 6, "slot_kw": 7.0, "capacity_kw": 20.0}, "vehicles": vehicles, "prices": prices,
            "start": T0.isoformat(), "end": (T0 + pd.Timedelta("4h")).isoformat(), "resolution": "5min",
            "policy": {"name": "offline"}}


def test_health_and_openapi(server):
    r = httpx.get(server + "/health")
    assert r.json() == {"status": "ok", "version": evopt.__version__}
    page = httpx.get(server + "/docs")
    assert page.status_code == 200 and "swagger" in page.text.lower()
    # the Swagger UI is served by the service itself (no CDN: operators' networks are often closed)
    assert "/_swagger/swagger-ui-bundle.js" in page.text
    assert httpx.get(server + "/_swagger/swagger-ui-bundle.js").status_code == 200
    assert "/schedule" in httpx.get(server + "/openapi.json").json()["paths"]


def test_schedule_equals_the_python_api(server):
    body = day_body()
    r = httpx.post(server + "/schedule", json=body, timeout=60)
    assert r.status_code == 200, r.text
    got = r.json()
    vehicles = pd.DataFrame(body["vehicles"])
    series = pd.DataFrame(body["prices"]).assign(load_kw=0.0, pv_kw=0.0)
    series = series.set_index(pd.DatetimeIndex(pd.to_datetime(series.pop("time"))))
    ref = evopt.schedule_day(evopt.Station(slots=6, slot_kw=7.0, capacity_kw=20.0), vehicles, series,
                             policy="offline", resolution="5min", start=T0, end=T0 + pd.Timedelta("4h"))
    assert got["summary"]["cost"] == pytest.approx(ref.cost, rel=1e-9)
    assert [v["delivered_kwh"] for v in got["vehicles"]] == pytest.approx(list(ref.vehicles.delivered_kwh), abs=1e-9)


def test_window_gives_setpoints(server):
    now = T0 + pd.Timedelta("30min")
    body = {"station": {"slots": 2, "slot_kw": 7.0}, "now": now.isoformat(), "horizon": "2h",
            "vehicles": [{"vehicle_id": "a", "arrival": T0.isoformat(), "departure": (T0 + pd.Timedelta("5h")).isoformat(),
                          "energy_kwh": 3.5}],
            "prices": [{"time": (now + pd.Timedelta(minutes=5 * k)).isoformat(), "price_per_kwh": 0.3 if k < 6 else 0.1}
                       for k in range(24)]}
    r = httpx.post(server + "/window", json=body, timeout=60)
    assert r.status_code == 200, r.text
    out = r.json()
    # 3.5 kWh, plugged until after the horizon: nothing now at 0.3 $/kWh, all at 0.1 after 30 min
    assert out["setpoints_kw"]["a"] == pytest.approx(0.0, abs=1e-9)
    assert sum(p["power_kw"] for p in out["plan"]) * 5 / 60 == pytest.approx(3.5, abs=1e-6)


def test_bad_input_is_a_422_naming_the_field(server):
    body = day_body()
    body["vehicles"][2]["energy_kwh"] = -1
    r = httpx.post(server + "/schedule", json=body)
    assert r.status_code == 422
    assert any(e["loc"][-3:] == ["vehicles", 2, "energy_kwh"] for e in r.json()["detail"])
    body = day_body()
    body["vehicles"][1]["departure"] = body["vehicles"][1]["arrival"]
    r = httpx.post(server + "/schedule", json=body)
    assert r.status_code == 422 and "vehicle 'v1'" in r.json()["detail"]
    body = day_body()
    body["station"]["storage"] = {"energy_kwh": 20.0, "power_kw": 10.0, "min_kwh": 50.0}
    r = httpx.post(server + "/schedule", json=body)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-2:] == ["station", "storage"]
    assert "energy bounds contradict" in r.json()["detail"][0]["msg"]
    r = httpx.post(server + "/schedule", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422
    r = httpx.post(server + "/simulate", json={"vehicle": "no-such-car"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "vehicle"
    assert "'no-such-car' is not a bundled vehicle" in r.json()["detail"][0]["msg"]
    assert "Traceback" not in r.text


def test_concurrent_requests_all_answer(server):
    bodies = [{"vehicle": "bmw-i3-120ah", "cycle": c} for c in ("wltc_3b", "udds", "hwfet", "nedc")] * 3
    with ThreadPoolExecutor(6) as pool:
        answers = list(pool.map(lambda b: httpx.post(server + "/simulate", json=b, timeout=60), bodies))
    assert all(a.status_code == 200 for a in answers)
    direct = evopt.simulate("bmw-i3-120ah", "udds").totals()["kwh_per_km"]
    assert answers[1].json()["kwh_per_km"] == pytest.approx(direct, rel=1e-12)


def test_predict_and_queue(server):
    r = httpx.post(server + "/predict", json={"range_km": [100.0], "vehicle": "bmw-i3-120ah", "kwh_per_km": 0.15})
    assert r.json()["vehicles"][0]["energy_kwh"] == pytest.approx(15.0)
    body = {"capacity_kw": 7.0, "start": T0.isoformat(), "end": (T0 + pd.Timedelta("2h")).isoformat(),
            "vehicles": [{"vehicle_id": "a", "arrival": T0.isoformat(), "departure": (T0 + pd.Timedelta("1h")).isoformat(),
                          "energy_kwh": 3.5, "max_kw": 7.0}]}
    r = httpx.post(server + "/queue", json=body)
    assert r.status_code == 200, r.text
    assert r.json()["vehicles"][0]["delivered_kwh"] == pytest.approx(3.5)


def test_the_tariffs_currency_in_the_response(server):
    body = {**day_body(), "currency": "gbp"}
    r = httpx.post(server + "/schedule", json=body, timeout=60)
    assert r.status_code == 200 and r.json()["summary"]["currency"] == "GBP"
    assert httpx.post(server + "/schedule", json=day_body(), timeout=60).json()["summary"]["currency"] is None
    r = httpx.post(server + "/schedule", json={**day_body(), "currency": "pounds"}, timeout=60)
    assert r.status_code == 422 and "ISO 4217" in r.json()["detail"]


def test_one_time_rule_for_the_schedule(server):
    """Naive times are read in ``zone`` everywhere (vehicles, prices, start, end); without a zone
    they are refused, naming the vehicle (issue 21: vehicles were read as UTC, start and end in zone)."""
    zone = "Australia/Sydney"
    aware = day_body()
    local = lambda s: pd.Timestamp(s).tz_convert(zone).tz_localize(None).isoformat()
    naive = {**aware, "zone": zone, "start": local(aware["start"]), "end": local(aware["end"]),
             "vehicles": [{**v, "arrival": local(v["arrival"]), "departure": local(v["departure"])}
                          for v in aware["vehicles"]],
             "prices": [{**p, "time": local(p["time"])} for p in aware["prices"]]}
    a = httpx.post(server + "/schedule", json=aware, timeout=60).json()
    b = httpx.post(server + "/schedule", json=naive, timeout=60)
    assert b.status_code == 200, b.text
    assert b.json()["summary"]["cost"] == pytest.approx(a["summary"]["cost"], rel=1e-12)
    # the per-step plan: each vehicle's energy is its rows' power x 5 min
    plan = pd.DataFrame(b.json()["plan"])
    got = plan.groupby("vehicle_id").power_kw.sum() * 5 / 60
    for v in b.json()["vehicles"]:
        assert got.get(v["vehicle_id"], 0.0) == pytest.approx(v["delivered_kwh"], abs=1e-9)
    bad = httpx.post(server + "/schedule", json={**naive, "zone": None, "start": aware["start"], "end": aware["end"],
                                                    "prices": aware["prices"]},
                     timeout=60)
    assert bad.status_code == 422 and "of vehicle 'v0'" in bad.json()["detail"] and "no UTC offset" in bad.json()["detail"]


def test_a_routine_window_has_no_notes_and_a_short_forecast_is_held(server):
    now = T0 + pd.Timedelta("30min")
    body = {"station": {"slots": 2, "slot_kw": 7.0, "capacity_kw": 14.0}, "now": now.isoformat(), "horizon": "2h",
            "resolution": "5min",
            "vehicles": [{"vehicle_id": "a", "arrival": T0.isoformat(), "departure": (T0 + pd.Timedelta("5h")).isoformat(),
                          "energy_kwh": 3.5}],
            # 30 minutes of forecast for a 2 h window
            "prices": [{"time": (now + pd.Timedelta(minutes=5 * k)).isoformat(), "price_per_kwh": 0.2}
                       for k in range(6)]}
    r = httpx.post(server + "/window", json=body, timeout=60)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["notes"] == []
    assert out["forecast_held_from"] == (now + pd.Timedelta("30min")).isoformat()
    # flat price, one car: 3.5 kWh at 7 kW is the first 30 minutes
    assert out["setpoints_kw"] == {"a": pytest.approx(7.0)}
    assert sum(p["power_kw"] for p in out["plan"]) * 5 / 60 == pytest.approx(3.5, abs=1e-9)


def test_the_service_reads_no_file_a_client_names(server):
    # a client names bundled vehicles and cycles only (GET /vehicles, /cycles): a path is refused
    # before anything is read, and nothing of the file comes back
    from evopt.vehicles.cycles import list_cycles
    from evopt.vehicles.vehicle import list_vehicles

    assert httpx.get(server + "/vehicles").json()["names"] == list_vehicles()
    assert httpx.get(server + "/cycles").json()["names"] == list_cycles()
    for path, body, field in (("/predict", {"range_km": [40], "station_trips": ["/etc/passwd"]}, "station_trips"),
                              ("/predict", {"range_km": [40], "vehicle": "/etc/passwd"}, "vehicle"),
                              ("/simulate", {"vehicle": "bmw-i3-120ah", "cycle": "../../../etc/passwd"}, "cycle")):
        r = httpx.post(server + path, json=body)
        assert r.status_code == 422 and field in r.json()["detail"][0]["loc"], r.text
        assert "root:" not in r.text and "input" not in r.json()["detail"][0]
    ok = httpx.post(server + "/predict", json={"range_km": [40], "station_trips": ["udds"]})
    assert ok.status_code == 200


@pytest.mark.parametrize("change, field", [
    (lambda b: b.update(prices=[]), "prices"),
    (lambda b: b.update(zone="Mars/Olympus"), "zone"),
    (lambda b: (b.pop("prices"), b.update(tou=[[0, 24, True]])), "tou"),
    (lambda b: (b.pop("prices"), b.update(tou=[[0, 25, 0.2]])), "tou"),
    (lambda b: (b.pop("prices"), b.update(tou=[[0, 12, 0.2], [10, 24, 0.3]])), "tou"),
])
def test_bad_values_get_a_422_that_names_the_field(server, change, field):
    body = day_body()
    change(body)
    r = httpx.post(server + "/schedule", json=body)
    assert r.status_code == 422 and field in r.json()["detail"][0]["loc"], r.text


def test_nan_in_a_body_gets_a_422_not_a_500(server):
    # JSON has no NaN; Python's reader takes it: refused where it is, not echoed back
    text = json.dumps(day_body()).replace('"energy_kwh": 5.0', '"energy_kwh": NaN')
    assert "NaN" in text
    r = httpx.post(server + "/schedule", content=text, headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-3:] == ["vehicles", 0, "energy_kwh"], r.text


def test_an_empty_vehicle_list_is_a_valid_day_on_every_endpoint(server):
    body = day_body()
    body["vehicles"] = []
    day = httpx.post(server + "/schedule", json=body).json()
    assert day["summary"]["vehicles"] == 0 and day["summary"]["cost"] == 0.0 and day["vehicles"] == []
    window = httpx.post(server + "/window", json={"station": body["station"], "now": body["start"], "vehicles": [],
                                                  "prices": body["prices"], "horizon": "1h"}).json()
    assert window["summary"]["vehicles"] == 0 and window["setpoints_kw"] == {}
    queue = httpx.post(server + "/queue", json={"capacity_kw": 20.0, "vehicles": [], "start": body["start"],
                                                "end": body["end"], "resolution": "5min"}).json()
    assert queue["summary"]["vehicles"] == 0 and queue["vehicles"] == []
    # and the queue reads times by the service's one rule: a naive start is refused, naming it
    naive = httpx.post(server + "/queue", json={"capacity_kw": 20.0, "vehicles": [], "start": "2025-01-31T09:00:00",
                                                "end": body["end"]})
    assert naive.status_code == 422 and naive.json()["detail"].startswith("start: 2025-01-31T09:00:00 has no UTC offset")
