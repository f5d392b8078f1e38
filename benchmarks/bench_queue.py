"""Queue speed (issue 6): the thesis day (1000 vehicles, 1-minute steps) under 1 s, and linear scaling
to 100,000 vehicles over a week. Prints the time per vehicle-step of both and their ratio.

Run: python benchmarks/bench_queue.py
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import evopt  # noqa: E402
from _timing import median_time  # noqa: E402


def week(n: int, seed: int = 0) -> pd.DataFrame:
    """n vehicles over 7 days, the thesis day's arrival pattern each day, 3-hour stays."""
    day = evopt.thesis_day(seed=seed).vehicles
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(day), n)
    shift = pd.to_timedelta(rng.integers(0, 7, n), "D")
    v = day.iloc[pick].reset_index(drop=True)
    return v.assign(vehicle_id=[f"w{i:06d}" for i in range(n)], arrival=v.arrival + shift, departure=v.departure + shift)


def main() -> int:
    sc = evopt.thesis_day()
    station = evopt.Station(slots=600, slot_kw=7.0, capacity_kw=700.0)
    t_day = median_time(lambda: evopt.run_queue(station, sc.vehicles), 5)
    steps_day = 780
    big = week(100_000)
    # 100,000 vehicles over 7 days are 14.3 thesis days' worth at once: scale P_CS and slots alike
    scale = 100_000 / 7 / 1000
    big_station = evopt.Station(slots=int(600 * scale), slot_kw=7.0, capacity_kw=700.0 * scale)
    start = time.perf_counter()
    res = evopt.run_queue(big_station, big)
    t_week = time.perf_counter() - start
    steps_week = len(res.steps)
    per_day, per_week = t_day / 1000, t_week / 100_000
    print(f"thesis day, 1000 vehicles x {steps_day} steps: {t_day * 1e3:.0f} ms (target 1000 ms -> ratio {t_day:.2f})")
    print(f"100,000 vehicles over a week ({steps_week} steps, P_CS and slots x{scale:.1f}): {t_week:.2f} s; "
          f"max queue {res.summary['max_queue']}, served {res.summary['served_share']:.1%}")
    print(f"time per vehicle: day {per_day * 1e6:.0f} us, week {per_week * 1e6:.0f} us -> ratio "
          f"{per_week / per_day:.2f} (1 = linear in the number of vehicles)")
    return 0 if t_day < 1.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
