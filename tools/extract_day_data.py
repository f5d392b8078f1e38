"""Extract the thesis-day inputs the package ships (src/evopt/data/day/) from shared/data.

Run from the repository root: python tools/extract_day_data.py [path/to/shared/data]
Every output keeps the source's numbers; only the rows of one day and a unit change are applied.
"""
import sys
from pathlib import Path

import pandas as pd

src = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/data")
out = Path("src/evopt/data/day")
out.mkdir(parents=True, exist_ok=True)
DAY = "2025-01-31"

# AEMO 5-minute dispatch price, NSW1: SETTLEMENTDATE is the interval's end (AEST); $/MWh -> $/kWh
p = pd.read_csv(src / "prices/aemo_nem_dispatch_5min_2025-01_NSW1_SA1.csv", parse_dates=["SETTLEMENTDATE"])
p = p[p.REGIONID == "NSW1"]
p["start"] = p.SETTLEMENTDATE - pd.Timedelta("5min")
p = p[p.start.dt.strftime("%Y-%m-%d") == DAY]
pd.DataFrame({"time": p.start.dt.strftime("%Y-%m-%d %H:%M"), "price_per_kwh": p.RRP / 1000.0}).to_csv(
    out / "aemo_nsw1_2025-01-31_price_5min.csv", index=False)

# AEMO rooftop PV, NSW1, MEASUREMENT rows: INTERVAL_DATETIME is the interval's end; MW -> share of the day's peak
v = pd.read_csv(src / "pv/aemo_rooftop_pv_actual_30min_2025-01_NSW1_SA1.csv", parse_dates=["INTERVAL_DATETIME"])
v = v[(v.REGIONID == "NSW1") & (v.TYPE == "MEASUREMENT")]
v["start"] = v.INTERVAL_DATETIME - pd.Timedelta("30min")
v = v[v.start.dt.strftime("%Y-%m-%d") == DAY]
pd.DataFrame({"time": v.start.dt.strftime("%Y-%m-%d %H:%M"), "pv_share": v.POWER / v.POWER.max(),
              "pv_region_mw": v.POWER}).to_csv(out / "aemo_nsw1_2025-01-31_rooftop_pv_30min.csv", index=False)

# BDEW G4 (shops) summer workday, 15-minute, W per 1000 kWh/a; 'time' is the interval's end
g = pd.read_csv(src / "load/bdew_vdew_standard_load_profiles_G4_G0_H0_15min.csv")
g = g[g.profile == "G4"][["time", "summer_workday"]]
g.to_csv(out / "bdew_g4_summer_workday_15min.csv", index=False)

# ElaadNL public charging: arrival density per 15 minutes and the energy exceedance curve
e = src / "charging/elaadnl_distributions"
pd.read_csv(e / "distribution-of-arrival.csv")[["Arrival time", "public"]].to_csv(out / "elaadnl_public_arrival.csv", index=False)
pd.read_csv(e / "distribution-of-energy-demand.csv")[["Percentage of charging events", "public"]].to_csv(
    out / "elaadnl_public_energy.csv", index=False)
print("written to", out)
