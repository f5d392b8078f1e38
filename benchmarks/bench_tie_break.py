"""Physically sane plans (issue 20): the throughput tie-break among equal-cost optima.

For each case the same day is scheduled with the tie-break (evopt.station.builders.THROUGHPUT_COST,
1e-5 per kWh through a battery) and without it (0), and the script prints: the EV + storage cost of
each (and their difference, which the tie-break must leave within 1e-6 relative), the storage's
throughput and sign flips, the energy vehicles charge while others discharge in the same step
(V2G), and the solver time of each and their ratio.

Cases: a synthetic day at a flat price with a lossless 200 kWh / 50 kW storage (30 cars, V2G off
and on, offline and MPC), and the thesis day (1000 vehicles, 500 kWh / 100 kW storage, 20 kWh of V2G
each) offline at its own price and at a flat one.

Run: python benchmarks/bench_tie_break.py [--no-thesis]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import evopt.station.builders as builders  # noqa: E402
from evopt.station import Station, Storage, schedule_day  # noqa: E402
from evopt.station.scenarios import thesis_day  # noqa: E402


def figures(res) -> dict:
    dt = (res.power.index[1] - res.power.index[0]) / pd.Timedelta(hours=1)
    ess = res.power.ess_kw.to_numpy()
    ev = res.ev_power.to_numpy()
    both = np.minimum(np.clip(ev, 0, None).sum(axis=1), -np.clip(ev, None, 0).sum(axis=1))
    return {"cost": float(res.costs["ev"] + res.costs["ess"]), "delivered": float(res.vehicles.delivered_kwh.sum()),
            "throughput_kwh": float(np.abs(ess).sum() * dt), "flips": int(((ess[1:] * ess[:-1]) < -1e-6).sum()),
            "ev_both_kwh": float(both.sum() * dt), "seconds": float(res.solves.seconds.fillna(0).sum())}


def compare(label: str, run, rolling: bool = False) -> bool:
    """One case with and without the tie-break. An offline day is one LP: the tie-break must pick
    among its equal-cost optima (same cost, same energy). A rolling day's later windows start from
    where the earlier ones left, so its path may change: it must not deliver less."""
    out = {}
    for eps in (0.0, builders.THROUGHPUT_COST):
        saved = builders.THROUGHPUT_COST
        builders.THROUGHPUT_COST = eps
        try:
            t = time.perf_counter()
            out[eps] = figures(run())
            out[eps]["wall"] = time.perf_counter() - t
        finally:
            builders.THROUGHPUT_COST = saved
    a, b = out[0.0], out[builders.THROUGHPUT_COST]
    rel = abs(b["cost"] - a["cost"]) / max(abs(a["cost"]), 1e-9)
    if rolling:
        ok = b["delivered"] >= a["delivered"] - 1e-6
    else:
        ok = rel <= 1e-6 and abs(b["delivered"] - a["delivered"]) <= 1e-6 * max(a["delivered"], 1)
    print(f"{label}: cost {a['cost']:.6f} -> {b['cost']:.6f} (rel {rel:.1e}), delivered {a['delivered']:.3f} -> "
          f"{b['delivered']:.3f} kWh; storage throughput {a['throughput_kwh']:.1f} -> {b['throughput_kwh']:.1f} kWh, "
          f"flips {a['flips']} -> {b['flips']}; EV charge beside discharge {a['ev_both_kwh']:.1f} -> "
          f"{b['ev_both_kwh']:.1f} kWh; solver {a['seconds']:.2f} -> {b['seconds']:.2f} s "
          f"(x{b['seconds'] / max(a['seconds'], 1e-9):.2f}) {'ok' if ok else ('LESS ENERGY' if rolling else 'COST CHANGED')}")
    return ok


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--no-thesis", action="store_true")
    args = ap.parse_args()
    t0 = pd.Timestamp("2024-03-04")
    idx = pd.date_range(t0, t0 + pd.Timedelta(hours=24), freq="15min", inclusive="left")
    flat = pd.DataFrame({"price_per_kwh": 0.3, "load_kw": 0.0, "pv_kw": 0.0}, index=idx)
    rng = np.random.default_rng(1)
    n = 30
    arr = t0 + pd.to_timedelta(rng.uniform(6, 14, n), unit="h")
    v = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(n)], "arrival": arr,
                      "departure": arr + pd.to_timedelta(rng.uniform(2, 8, n), unit="h"),
                      "energy_kwh": rng.uniform(5, 30, n), "max_kw": 7.0, "v2g_kwh": 10.0})
    st = Station(slots=40, slot_kw=7.0, capacity_kw=60.0,
                 storage=Storage(energy_kwh=200, power_kw=50, initial_kwh=100, final_kwh=100))
    ok = True
    for pol in ("offline", "mpc"):
        for v2g in (False, True):
            ok &= compare(f"flat price, lossless storage, {pol}, V2G {'on' if v2g else 'off'}",
                          lambda pol=pol, v2g=v2g: schedule_day(st, v, flat, policy=pol, v2g=v2g, resolution="15min"),
                          rolling=pol != "offline")
    if not args.no_thesis:
        sc = thesis_day(v2g_kwh=20.0)
        ok &= compare("thesis day, V2G, offline", lambda: schedule_day(sc.station, sc.vehicles, sc.series, policy="offline",
                                                                       v2g=True, resolution="5min"))
        level = sc.series.assign(price_per_kwh=float(sc.series.price_per_kwh.mean()))
        ok &= compare("thesis day at a flat price, V2G, offline",
                      lambda: schedule_day(sc.station, sc.vehicles, level, policy="offline", v2g=True, resolution="5min"))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
