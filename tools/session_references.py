"""References for the issue-20 zoo instances, obtained without evopt's readers or predictors.

The driver's stated inputs against what happened, straight from the bundled ACN-Data JSON with the
json module: for every session arriving on a day after the log's first 14 local days (the
predictors' warm-up), the mean |kWhRequested - kWhDelivered| and |requestedDeparture -
disconnectTime| over the sessions with inputs (the latest revision). Printed for
problems/session_predictors_acn/reference.toml.

Run: python tools/session_references.py
"""

from __future__ import annotations

import gzip
import json
from datetime import datetime, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

FMT = "%a, %d %b %Y %H:%M:%S GMT"
PATH = Path(__file__).resolve().parents[1] / "src/evopt/data/charging/acn_site0002_2021-05_2021-07_sessions.json.gz"


def gmt(text: str) -> datetime:
    return datetime.strptime(text, FMT).replace(tzinfo=ZoneInfo("UTC"))


def main() -> None:
    raw = json.loads(gzip.decompress(PATH.read_bytes()))
    zone = ZoneInfo(raw[0]["timezone"])
    rows = []
    for r in raw:
        arr, dep = gmt(r["connectionTime"]), gmt(r["disconnectTime"])
        # the reader refuses one session (34 kWh in 2.6 min); leave it out here too
        if r["kWhDelivered"] / ((dep - arr).total_seconds() / 3600) > 350:
            continue
        rows.append((arr.astimezone(zone).date(), r))
    first = min(d for d, _ in rows)
    start = first + timedelta(days=0)
    days = sorted({d for d, _ in rows})
    kept = [r for d, r in rows if d >= days[14] and d >= start]
    e, t = [], []
    for r in kept:
        ui = r.get("userInputs")
        if not ui:
            continue
        last = max(ui, key=lambda u: gmt(u["modifiedAt"]))
        e.append(abs(last["kWhRequested"] - r["kWhDelivered"]))
        t.append(abs((gmt(last["requestedDeparture"]) - gmt(r["disconnectTime"])).total_seconds()) / 3600)
    print(f"sessions after the warm-up: {len(kept)}; with driver inputs: {len(e)}")
    print(f"stated energy MAE {sum(e) / len(e):.6f} kWh, stated departure MAE {sum(t) / len(t):.6f} h")


if __name__ == "__main__":
    main()
