"""The live station (issue 21): re-plan latency, event-to-profile latency, replayed real days, kills.

- re-plan: 200 vehicles plugged in (their arrival hour, stay and energy drawn from the bundled ACN
  sessions), a one-minute grid, the default rolling window (3 h) and a window to the end of the
  day; 20 re-plans from different times; p50 and p95 against the target (p95 <= 250 ms);
- event to profiles: the same 200 sessions on 20 simulated OCPP chargers (10 EVSEs each, in a
  process of their own, as chargers are other machines) of a CSMS on the wall clock; a new car plugs
  in and the time until its charger holds the new plan's profile, and until every profile the plan
  changed was sent and answered, over 20 arrivals; p95 against the target (<= 500 ms);
- replayed real days: ACN weekdays replayed through the live station (in process) against
  :func:`evopt.schedule_day` with the same information (stated departure and energy); the energy and
  cost ratios (target: within 0.5 %);
- kills: ``evopt serve`` on an SQLite file, a client sending events, 20 SIGKILLs at random (seeded)
  moments each followed by a restart; every acknowledged event must be in the log (target: 0 lost);
- own sessions or the prior: what a station predicts of sessions that state nothing, from its first N
  ended sessions (SiteHistory) or from the bundled prior refitted without the station's own log
  (ACN; the three busiest Dundee sites), on the 200 sessions after them, from 10 points of each log:
  the energy and departure errors, so that ``LiveConfig.own_sessions`` is where its own history wins.

Run: python benchmarks/bench_live.py [--quick] [--only replan|ocpp|days|kills|prior]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import httpx  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from evopt.demand.sessions import get_predictor  # noqa: E402
from evopt.service.live import LiveConfig, LiveStation  # noqa: E402
from evopt.service.replay import replay_day  # noqa: E402
from evopt.station.model import PortGroup, Station  # noqa: E402
from evopt.station.policies import MPC  # noqa: E402
from evopt.station.real_days import PGE_EV_SUMMER, bundled_sessions  # noqa: E402
from evopt.station.schedule import schedule_day  # noqa: E402
from evopt.station.unfolding import with_known  # noqa: E402
from evopt.station.value import eligible_days, session_day_inputs  # noqa: E402

ZONE = "America/Los_Angeles"
DAY = pd.Timestamp("2021-07-22", tz=ZONE)


def fleet_200(seed: int = 0, n: int = 200):
    """200 sessions like the ACN's (stay, energy), all plugged in by 10:00."""
    log = bundled_sessions("acn")
    v = log.vehicles
    rng = np.random.default_rng(seed)
    pick = v.iloc[rng.choice(len(v), n, replace=False)]
    stay = (pick.departure - pick.arrival).dt.total_seconds().to_numpy()
    now = DAY + pd.Timedelta("10h")
    arrival = [now - pd.Timedelta(seconds=float(x)) for x in rng.uniform(0, 2 * 3600, n)]
    departure = [a + pd.Timedelta(seconds=float(max(s, 3600))) for a, s in zip(arrival, stay)]
    return now, [{"kind": "session_start", "session_id": f"s{i:03d}", "time": now.isoformat(),
                  "arrival": a.isoformat(), "departure": min(d, DAY + pd.Timedelta("23h50min")).isoformat(),
                  "energy_kwh": float(e), "port": "l2"}
                 for i, (a, d, e) in enumerate(zip(arrival, departure, pick.energy_kwh.to_numpy()))]


def station_200() -> Station:
    return Station(ports=(PortGroup("l2", 220, 6.6),), capacity_kw=400.0)


def bench_replan(quick: bool) -> None:
    print("Re-plan, 200 plugged vehicles, 1-min grid (target p95 <= 250 ms)")
    print(f"{'window':>12} {'steps':>6} {'p50 ms':>8} {'p95 ms':>8} {'p95 / target':>13}")
    for horizon in ("3h", "14h"):
        live = LiveStation()
        live.configure(LiveConfig(station=station_200(), zone=ZONE, resolution="1min", horizon=horizon,
                                  tariff=PGE_EV_SUMMER))
        now, starts = fleet_200()
        live.handle_many(starts)
        times = []
        for k in range(5 if quick else 20):
            t = now + pd.Timedelta(minutes=3 * k)
            live.handle("tick", {"time": t.isoformat()}, replan=False)
            t0 = time.perf_counter()
            live.replan("benchmark")
            times.append(time.perf_counter() - t0)
        p50, p95 = 1000 * np.median(times), 1000 * np.percentile(times, 95)
        label = "default 3 h" if horizon == "3h" else "to day's end"
        print(f"{label:>12} {live.plan['w1'] - live.plan['w0']:>6} {p50:>8.0f} {p95:>8.0f} {p95 / 250:>13.2f}")


def bench_ocpp(quick: bool) -> None:
    from evopt.service.ocpp import CSMSThread

    print("\nEvent to profiles, 200 sessions on 20 OCPP chargers (target p95 <= 500 ms)")
    chargers = {f"cp-{j:02d}": {"password": f"pw-{j}", "port": "l2", "max_kw": 6.6, "evses": 11} for j in range(20)}
    live = LiveStation()
    live.configure(LiveConfig(station=station_200(), zone=ZONE, resolution="1min", tariff=PGE_EV_SUMMER))
    # the fleet's day moved to now (its 10:00 is now), and the tariff with it: the same window
    # whatever the time of day the benchmark runs at
    shift = pd.Timestamp.now(tz=ZONE).floor("min") - (DAY + pd.Timedelta("10h"))
    from evopt.station.real_days import tou_series

    tou = tou_series(DAY - pd.Timedelta("1D"), DAY + pd.Timedelta("2D"), tariff=PGE_EV_SUMMER, resolution="15min")
    live.handle("prices", {"time": pd.Timestamp.now(tz=ZONE).isoformat(),
                           "points": [{"time": (t + shift).isoformat(), "price_per_kwh": float(x)}
                                      for t, x in zip(tou.index, tou.price_per_kwh)]}, replan=False)
    srv = CSMSThread(live, chargers, clock="wall").start()
    srv.csms.debounce_s = 0.0
    # the chargers are other machines: a process of their own (in this one they would share the
    # CSMS's interpreter lock, and their work would count as the CSMS's)
    child = subprocess.run([sys.executable, __file__, "--chargers", str(srv.port), "--shift", str(shift.total_seconds()),
                            *(["--quick"] if quick else [])],
                           capture_output=True, text=True, timeout=600)
    if child.returncode != 0:
        raise RuntimeError(f"the simulated chargers failed: {child.stderr.strip().splitlines()[-1:]}")
    t0, lat = np.array(json.loads(child.stdout.strip().splitlines()[-1])).T
    done = np.array([d for d, _ in srv.csms.pushed])
    # the push that carried the new car's profile: the first to end after its charger had it
    # (time.perf_counter is the system's monotonic clock, one for both processes)
    every = np.array([done[done >= a + b - 1e-4].min() - a for a, b in zip(t0, lat)])
    pushes = srv.csms.push_seconds[-len(lat):]
    sent, unchanged = srv.csms.sent, srv.csms.unchanged
    srv.stop()
    print(f"{'arrivals':>9} {'':>22} {'p50 ms':>8} {'p95 ms':>8} {'p95 / target':>13}")
    for what, x in (("its charger's profile", lat), ("every profile answered", every)):
        print(f"{len(lat):>9} {what:>22} {1000 * np.median(x):>8.0f} {1000 * np.percentile(x, 95):>8.0f} "
              f"{1000 * np.percentile(x, 95) / 500:>13.2f}")
    print(f"sending a plan's profiles p50 {1000 * np.median(pushes):.0f} ms; profiles sent {sent}, "
          f"left as the chargers held them (unchanged) {unchanged}")


def run_chargers(port: int, shift_s: float, quick: bool) -> None:
    """The simulated chargers of :func:`bench_ocpp` (its child process): the 200 sessions, then new
    arrivals, each timed until its charger holds its profile; prints the latencies [s] as JSON."""
    from evopt.service.chargers import connect

    chargers = {f"cp-{j:02d}": f"pw-{j}" for j in range(20)}
    _, starts = fleet_200()
    shift = pd.Timedelta(seconds=shift_s)

    async def run():
        stations, tasks = {}, []
        for cid, password in chargers.items():
            stations[cid], task = await connect(f"ws://127.0.0.1:{port}", cid, password)
            tasks.append(task)
        ids = list(stations)
        # the 200 sessions, as the station system would have them (stated needs), then the arrivals timed
        for i, e in enumerate(starts):
            cp = stations[ids[i % 20]]
            await cp.transaction("Started", e["session_id"], i // 20 + 1,
                                 (pd.Timestamp(e["arrival"]) + shift).isoformat(), 0.0, trigger="CablePluggedIn")
            await cp.needs(i // 20 + 1, (pd.Timestamp(e["departure"]) + shift).isoformat(), e["energy_kwh"])
        await asyncio.sleep(2.0)
        lat = []
        for k in range(5 if quick else 20):
            cp = stations[ids[k % 20]]
            tx = f"new-{k}"
            t0 = time.perf_counter()
            await cp.transaction("Started", tx, 11, pd.Timestamp.now(tz=ZONE).isoformat(), 0.0,
                                 trigger="CablePluggedIn")
            while tx not in cp.profiles:
                await asyncio.sleep(0.002)
            lat.append((t0, time.perf_counter() - t0))
            await cp.transaction("Ended", tx, 11, pd.Timestamp.now(tz=ZONE).isoformat(), 0.0, trigger="EVDeparted")
            await asyncio.sleep(0.3)
        for task in tasks:
            task.cancel()
        for cp in stations.values():
            await cp._connection.close()
        return lat

    print(json.dumps(asyncio.run(run())))


def bench_days(quick: bool) -> None:
    print("\nReplayed real days (ACN weekdays, stated information): live station / schedule_day (target within 0.5 %)")
    log = bundled_sessions("acn")
    days = eligible_days(log)
    days = days[:: max(1, len(days) // (3 if quick else 12))][: 3 if quick else 12]
    pred = get_predictor("stated")
    print(f"{'day':>12} {'vehicles':>8} {'energy kWh':>11} {'energy ratio':>13} {'cost ratio':>11} {'replans':>8} "
          f"{'windows of schedule_day':>24}")
    worst = 0.0
    for d in days:
        station, vehicles, series = session_day_inputs(log, d, hours=24)
        hist = log.vehicles[log.vehicles.departure <= d]
        known = with_known(vehicles, pred.fit(hist).predict(vehicles))
        ref = schedule_day(station, known, series, policy=MPC(admit="arrival"), resolution="5min", past_end="cut")
        live = LiveStation()
        live.configure(LiveConfig(station=station, zone=ZONE, resolution="5min", restart="30min"))
        out = replay_day(live.handle_many, station, known, series, resolution="5min")
        e, c = out.delivered_kwh / ref.vehicles.delivered_kwh.sum(), out.cost / ref.costs["ev"]
        worst = max(worst, abs(e - 1), abs(c - 1))
        print(f"{str(d.date()):>12} {len(known):>8} {out.delivered_kwh:>11.2f} {e:>13.5f} {c:>11.5f} "
              f"{live.replans:>8} {ref.solves.window_start.nunique():>24}")
    print(f"largest |ratio - 1| over {len(days)} days: {100 * worst:.3f} % (target 0.5 %)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bench_kills(quick: bool, cycles: int = 20, seed: int = 0) -> None:
    cycles = 5 if quick else cycles
    print(f"\nKills: evopt serve on SQLite, {cycles} SIGKILLs at random moments (target 0 acknowledged events lost)")
    rng = np.random.default_rng(seed)
    folder = Path(tempfile.mkdtemp())
    state = folder / "state.sqlite"
    port = free_port()
    url = f"http://127.0.0.1:{port}"

    def start():
        p = subprocess.Popen([sys.executable, "-m", "evopt.cli", "serve", "--port", str(port), "--state", str(state),
                              "--clock", "events"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for _ in range(400):
            try:
                if httpx.get(url + "/health", timeout=0.5).status_code == 200:
                    return p
            except httpx.HTTPError:
                time.sleep(0.02)
        raise RuntimeError("the service did not start")

    proc = start()
    httpx.put(url + "/station", json={"station": {"slots": 400, "slot_kw": 7.0, "capacity_kw": 500}, "zone": ZONE,
                                      "resolution": "5min"})
    acked: list[int] = []
    stop = threading.Event()

    def client():
        k, n = 0, 0
        with httpx.Client(timeout=5) as c:
            while not stop.is_set():
                t = (DAY + pd.Timedelta("6h") + pd.Timedelta(seconds=10 * k)).isoformat()
                body = ({"session_id": f"c{n}", "time": t, "departure": (DAY + pd.Timedelta("20h")).isoformat(),
                         "energy_kwh": 5.0} if k % 5 == 0 else None)
                try:
                    if body is not None:
                        r = c.post(url + "/sessions", json=body)
                        if r.status_code == 200:
                            n += 1
                    else:
                        r = c.post(url + f"/sessions/c{max(n - 1, 0)}/meter", json={"time": t, "delivered_kwh": 0.01 * k})
                    if r.status_code == 200:
                        acked.append(r.json()["seq"])
                        k += 1
                except httpx.HTTPError:
                    time.sleep(0.02)  # the service is down: try again

    th = threading.Thread(target=client, daemon=True)
    th.start()
    restarts = []
    for _ in range(cycles):
        time.sleep(float(rng.uniform(0.3, 1.5)))
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        t0 = time.perf_counter()
        proc = start()
        restarts.append(time.perf_counter() - t0)
    time.sleep(0.5)
    stop.set()
    th.join(10)
    log = httpx.get(url + "/events", params={"limit": 100_000}).json()["events"]
    proc.terminate()
    seqs = {e["seq"] for e in log}
    lost = [s for s in acked if s not in seqs]
    print(f"{'kills':>6} {'acknowledged':>13} {'in the log':>11} {'lost':>5} {'restart s (median)':>19}")
    print(f"{cycles:>6} {len(acked):>13} {len(seqs):>11} {len(lost):>5} {np.median(restarts):>19.2f}")


def bench_prior(quick: bool) -> None:
    from evopt.demand.sessions import SiteHistory, charger_kind, fit_prior, local_naive

    print("\nOwn sessions or the prior: MAE on the next 200 sessions, mean over 10 points of each log "
          "(energy kWh / departure h)")
    acn, dundee = bundled_sessions("acn").vehicles, bundled_sessions("dundee").vehicles
    sites = list(dundee.site.value_counts().index[: 1 if quick else 3])
    cases = {"ACN (JPL)": acn, **{s.split(",")[0]: dundee[dundee.site == s] for s in sites}}
    half = np.array(sorted(dundee.site.unique()))

    def frame(t, own):
        kind = t.port.astype(str).to_numpy() if own else charger_kind(t.max_kw.to_numpy())
        return pd.DataFrame({"arrival": local_naive(t.arrival).to_numpy(), "departure": local_naive(t.departure).to_numpy(),
                             "energy_kwh": t.energy_kwh.to_numpy(float), "port": kind})

    def errors(pred, t, own):
        out = pred.predict(frame(t, own)[["arrival", "port"]])
        dep = local_naive(t.departure).to_numpy()
        return (np.mean(np.abs(t.energy_kwh.to_numpy() - out.energy_kwh.to_numpy())),
                np.mean(np.abs((dep - out.departure.to_numpy()) / np.timedelta64(1, "h"))))

    sizes = (25, 50, 100, 200, 400)
    print(f"{'site':>22} {'prior':>13} " + " ".join(f"{'own ' + str(n):>13}" for n in sizes))
    for name, t in cases.items():
        if name.startswith("ACN"):  # a prior of Dundee's sites alone, in two halves
            prior = fit_prior({"A": dundee[dundee.site.isin(half[::2])], "B": dundee[dundee.site.isin(half[1::2])]})[0]
        else:
            full = [s for s in sites if s.startswith(name)][0]
            prior = fit_prior({"ACN": acn, "Dundee, other sites": dundee[dundee.site != full]})[0]
        t = t.sort_values("arrival").reset_index(drop=True)
        cells, prior_err = [], []
        for n in sizes:
            own_err = []
            for k in range(10):
                # the same 200 test sessions for every n and the prior: the n ended just before them
                b = max(sizes) + int(k * (len(t) - max(sizes) - 200) / 9)
                test = t.iloc[b:b + 200]
                hist = t.iloc[b - n:b]
                hist = hist[hist.departure <= test.arrival.min()]
                own_err.append(errors(SiteHistory().fit(frame(hist, True)), test, True))
                if n == sizes[0]:
                    prior_err.append(errors(prior, test, False))
            e = np.mean(own_err, axis=0)
            cells.append(f"{e[0]:>6.2f} /{e[1]:>5.2f}")
        p = np.mean(prior_err, axis=0)
        print(f"{name:>22} {p[0]:>6.2f} /{p[1]:>5.2f} " + " ".join(f"{c:>13}" for c in cells))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", choices=("replan", "ocpp", "days", "kills", "prior"))
    ap.add_argument("--chargers", type=int, help=argparse.SUPPRESS)  # bench_ocpp's child: the CSMS's port
    ap.add_argument("--shift", type=float, help=argparse.SUPPRESS)  # and how far the fleet's day moved [s]
    a = ap.parse_args()
    if a.chargers:
        return run_chargers(a.chargers, a.shift, a.quick)
    for name, fn in (("replan", bench_replan), ("ocpp", bench_ocpp), ("days", bench_days), ("kills", bench_kills),
                     ("prior", bench_prior)):
        if a.only in (None, name):
            fn(a.quick)


if __name__ == "__main__":
    main()
