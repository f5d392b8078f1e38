"""One large station (issue 14): the offline LP of a one-minute day (09:00-22:00) with a binding
capacity (0.15 x n x 7 kW), n = 500 ... 4000 vehicles, through evopt beside the same LP built
directly for highspy (dual simplex, the default; and interior point without crossover), with the
optima cross-checked to 1e-6. The target is 4000 vehicles in at most 10 s on one core.

Run: python benchmarks/bench_large_station.py [--sizes 500 1000 2000 4000]
"""

from __future__ import annotations

import argparse
from pathlib import Path
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from bench_station import direct_highspy  # noqa: E402
from evopt import schedule_day  # noqa: E402
from evopt.fleet import synthetic_station_day  # noqa: E402
from _timing import record  # noqa: E402
from evopt.station.model import prepare_day  # noqa: E402

TARGET_S = 10.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 2000, 4000], help="vehicles (default 500-4000)")
    parser.add_argument("--ipm", action="store_true", help="also time the direct model by HiGHS's IPM without crossover")
    parser.add_argument("--record", type=Path, default=None,
                        help="write the rows as JSON (docs/_measured/large_station.json is what docs/station.md shows)")
    args = parser.parse_args()
    rows = []
    print(f"{'vehicles':>8s} {'evopt s':>8s} {'direct simplex s':>17s} {'ratio':>6s} "
          f"{'direct IPM s':>13s}  optima agree")
    for n in args.sizes:
        sd = synthetic_station_day(f"large-{n}", n, seed=0)
        start = time.perf_counter()
        res = schedule_day(sd.station, sd.vehicles, sd.series, policy="offline", progress=False)
        ours = time.perf_counter() - start
        day = prepare_day(sd.station, sd.vehicles, sd.series)
        start = time.perf_counter()
        ref = direct_highspy(day, v2g=False)
        direct = time.perf_counter() - start
        ipm = float("nan")
        if args.ipm:
            start = time.perf_counter()
            ref_ipm = direct_highspy(day, v2g=False, options={"solver": "ipm", "run_crossover": "off"})
            ipm = time.perf_counter() - start
            assert abs(ref_ipm - ref) <= 1e-6 * abs(ref), (ref_ipm, ref)
        agree = abs(res.cost - ref) <= 1e-6 * max(1.0, abs(ref))
        print(f"{n:8d} {ours:8.2f} {direct:17.2f} {ours / direct:6.2f} {ipm:13.2f}  "
              f"{'yes' if agree else 'NO'} ({res.cost:.6f} vs {ref:.6f})")
        rows.append({"vehicles": n, "evopt_s": ours, "direct_s": direct, "ratio": ours / direct,
                     "relative_gap": abs(res.cost - ref) / max(1.0, abs(ref))})
        if n == 4000:
            print(f"target: 4000 vehicles in <= {TARGET_S:.0f} s: {'met' if ours <= TARGET_S else 'MISSED'} "
                  f"({ours:.1f} s, {ours / TARGET_S:.1f} x the target)")
    if args.record is not None:
        record(args.record, {"benchmark": "benchmarks/bench_large_station.py", "rows": rows})


if __name__ == "__main__":
    main()
