"""Shared by the benchmark scripts (run as ``python benchmarks/bench_*.py``, so this folder is on sys.path)."""

from __future__ import annotations

import time

import numpy as np


def median_time(fn, repeats: int = 5) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls [s]."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def record(path, result: dict) -> None:
    """Write a benchmark's figures as JSON with the machine and the date, for a docs page to show
    (the page prints what the benchmark measured: no figure is typed by hand)."""
    import datetime
    import json
    import os
    import platform
    from pathlib import Path

    out = {**result, "measured": datetime.date.today().isoformat(), "machine": platform.machine(),
           "cpus": os.cpu_count(), "python": platform.python_version()}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(out, indent=1) + "\n")
    print(f"recorded in {path}")
