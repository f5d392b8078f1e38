"""Reference of queue_thesis_day: the plain re-implementation of the queue rule (tests/reference_queue.py,
no evopt import) run on the instance's vehicles.csv (the thesis day's 1000 vehicles, as exported
once from evopt.thesis_day(seed=2024); they are the instance's input, not its reference).
"""
import csv
import math
import sys
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
from reference_queue import reference_queue  # noqa: E402

rows = list(csv.DictReader(open(ROOT / "problems/queue_thesis_day/vehicles.csv")))
t0 = min(datetime.fromisoformat(r["arrival"]) for r in rows).replace(second=0, microsecond=0)
minutes = lambda s: (datetime.fromisoformat(s) - t0).total_seconds() / 60  # noqa: E731
veh = [{"id": r["vehicle_id"], "first": math.ceil(minutes(r["arrival"]) - 1e-9),
        "last": math.floor(minutes(r["departure"]) + 1e-9), "energy_kwh": float(r["energy_kwh"]), "max_kw": 7.0}
       for r in rows]
steps = max(v["last"] for v in veh)
out, history = reference_queue(veh, 700.0, 1 / 60, steps, order="energy", aging=0.1)
served = sum(1 for x in out.values() if x["energy_kwh"] - x["delivered"] < 1e-9)
waits = [x["waited"] for x in out.values()]
print("served", served, "delivered", sum(x["delivered"] for x in out.values()), "max_queue", max(h[0] for h in history),
      "mean_wait", sum(waits) / len(waits), "max_wait", max(waits))
