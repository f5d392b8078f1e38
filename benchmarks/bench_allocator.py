"""glibc's allocator settings on V2G station-days (issue 23's city): why evopt's Dask workers fix the
mmap threshold beside the trim threshold.

The same station-days are scheduled serially in a fresh process under each setting, the settings in
turn, ``--repeats`` times (the machine's speed drifts, so each setting's figure is the median):

- glibc's defaults (the user's own process, workers=0);
- ``MALLOC_TRIM_THRESHOLD_`` = 128 MiB alone (what evopt's workers had before): setting it stops
  glibc's adjustment of the mmap threshold, which stays at 128 KiB;
- both, the mmap threshold at 32 MiB (what evopt's workers get now, ``fleet._cluster.QUIET_WORKERS``).

Printed: the median wall time of each, its ratio to the defaults', and the minor page faults (the
kernel zeroing fresh pages for each array mapped afresh).

Run: python benchmarks/bench_allocator.py [--days 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

SETTINGS = {
    "glibc defaults": {},
    "trim threshold 128 MiB only": {"MALLOC_TRIM_THRESHOLD_": str(128 * 2**20)},
    "trim 128 MiB + mmap 32 MiB": {"MALLOC_TRIM_THRESHOLD_": str(128 * 2**20),
                                   "MALLOC_MMAP_THRESHOLD_": str(32 * 2**20)},
}

CHILD = """
import json, resource, sys, time
import numpy as np
from evopt import fleet
from evopt.station import netsimplex
netsimplex.warm()
days = int(sys.argv[1])
sizes = np.random.default_rng(0).integers(300, 1001, days)
items = [fleet.synthetic_station_day(f"site-{k:04d}", int(n), seed=k) for k, n in enumerate(sizes)]
for it in items:
    it.options["v2g"] = True
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
start = time.perf_counter()
fleet.schedule_days(items, progress=False, workers=0)
print(json.dumps({"seconds": time.perf_counter() - start,
                  "faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=int, default=20, help="V2G station-days of 300-1000 vehicles (default 20)")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each setting, in turn (default 3)")
    args = parser.parse_args()
    runs = {name: [] for name in SETTINGS}
    for _ in range(args.repeats):
        for name, env in SETTINGS.items():
            clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
            out = subprocess.run([sys.executable, "-c", CHILD, str(args.days)], env={**clean, **env,
                                 "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, check=True)
            runs[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
    base = float(np.median([r["seconds"] for r in runs["glibc defaults"]]))
    print(f"{args.days} V2G station-days, serially in a fresh process, median of {args.repeats} (settings in turn)")
    print(f"{'setting':30s} {'median s':>9s} {'x defaults':>11s} {'minor faults':>13s}  runs s")
    for name, got in runs.items():
        sec = float(np.median([r["seconds"] for r in got]))
        faults = int(np.median([r["faults"] for r in got]))
        print(f"{name:30s} {sec:9.2f} {sec / base:11.2f} {faults:13d}  "
              + ", ".join(f"{r['seconds']:.2f}" for r in got))


if __name__ == "__main__":
    main()
