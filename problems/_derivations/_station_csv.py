"""The station-day instances' CSVs, written the same way by each derivation script (numpy only)."""
from pathlib import Path

import numpy as np


def write_day(folder: Path, stamp, price, first, end, demand, v2g_kwh, load=None, pv=None) -> None:
    """series.csv (a row a step: ``stamp(k)``, price, load, PV) and vehicles.csv (``ev{i}``, plugged in
    from step first[i] to end[i], its demand and V2G allowance) in ``folder``."""
    folder.mkdir(exist_ok=True)
    zero = np.zeros(len(price))
    load, pv = (zero if load is None else load), (zero if pv is None else pv)
    with open(folder / "series.csv", "w") as fh:
        fh.write("time,price_per_kwh,load_kw,pv_kw\n")
        for k in range(len(price)):
            fh.write(f"{stamp(k)},{float(price[k])!r},{float(load[k])!r},{float(pv[k])!r}\n")
    with open(folder / "vehicles.csv", "w") as fh:
        fh.write("vehicle_id,arrival,departure,energy_kwh,v2g_kwh\n")
        for i in range(len(first)):
            fh.write(f"ev{i},{stamp(first[i])},{stamp(end[i])},{float(demand[i])!r},{float(v2g_kwh[i])!r}\n")
