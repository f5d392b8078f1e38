"""Drivetrain speed: batch simulation of WLTC class 3b against a plain per-step Python loop.

Target (issue 2): at most 2 ms per WLTC 3b run (1800 steps) in batch mode on one core.
Run: python benchmarks/bench_drivetrain.py [--runs N]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


import evopt  # noqa: E402
from _timing import median_time  # noqa: E402
from evopt.vehicles._reference import simulate_loop  # noqa: E402

TARGET_MS = 2.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=500, help="runs per batch (cars cycled)")
    args = parser.parse_args()
    cars = [evopt.load_vehicle(n) for n in evopt.list_vehicles()]
    trip = evopt.load_cycle("wltc_3b")
    pairs = [(cars[i % len(cars)], trip) for i in range(args.runs)]
    arrays = [trip[c].to_numpy() for c in ("time_s", "speed_mps", "grade", "wind_mps")]

    batch_s = median_time(lambda: evopt.simulate_many(pairs))
    per_run_ms = batch_s / args.runs * 1e3
    loop_runs = max(5, args.runs // 50)
    loop_s = median_time(lambda: [simulate_loop(cars[i % len(cars)], *arrays) for i in range(loop_runs)], 3)
    loop_ms = loop_s / loop_runs * 1e3
    single_ms = median_time(lambda: evopt.simulate(cars[0], trip), 50) * 1e3

    # a trace-miss trip: the Python stepping runs only over the missed stretch
    hard = evopt.as_trip(evopt.load_cycle("wltc_3b").assign(speed_mps=lambda f: f.speed_mps * 1.6), max_accel_mps2=30)
    # simulate() refuses a trace 1.4x the i3's top speed as a likely unit error; the batch path
    # (no validation) still times the trace-miss stepping on it
    from evopt.vehicles.drivetrain import simulate_arrays

    hard_arrays = [hard[c].to_numpy(float) for c in ("time_s", "speed_mps", "grade", "wind_mps")]
    miss = simulate_arrays(cars[0], *hard_arrays)
    miss_ms = median_time(lambda: simulate_arrays(cars[0], *hard_arrays), 20) * 1e3

    print(f"WLTC 3b ({len(trip) - 1} steps), {len(cars)} cars, batch of {args.runs} runs")
    print(f"  simulate_many          : {per_run_ms:8.3f} ms/run  ({1e3 / per_run_ms:8.0f} runs/s)")
    print(f"  simulate (one call)    : {single_ms:8.3f} ms/run  (validation of the trip included)")
    print(f"  per-step Python loop   : {loop_ms:8.3f} ms/run  ({1e3 / loop_ms:8.0f} runs/s)")
    print(f"  speed-up over the loop : {loop_ms / per_run_ms:8.1f} x")
    print(f"  WLTC x 1.6 ({miss.trace_miss_count} trace-miss steps): {miss_ms:.3f} ms/run")
    ok = per_run_ms <= TARGET_MS
    print(f"target <= {TARGET_MS} ms/run in batch: {'met' if ok else 'MISSED'} ({per_run_ms / TARGET_MS:.2f} of target)")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
