"""Make the bundled 1 Hz copies of the TUM BMW i3 logs (run from the repository root).

    python tools/reduce_tum_trips.py PATH/TO/bmw_i3_tum/trips

Each 10 Hz log is read with evopt.io.read_trip_log (battery power = -U I, discharge positive)
and reduced to 1 s by block means, which keep the battery energy and the distance exact; only
the columns evopt uses are kept. The output is src/evopt/data/trips/bmw_i3_tum/TripXNN.csv.gz.
"""

import sys
from pathlib import Path

from evopt.io import read_trip_log

src = Path(sys.argv[1])
out = Path(__file__).resolve().parents[1] / "src" / "evopt" / "data" / "trips" / "bmw_i3_tum"
out.mkdir(parents=True, exist_ok=True)
for path in sorted(src.glob("Trip*.csv.gz")):
    log = read_trip_log(path, dt_s=1.0)
    table = log.table.round({"time_s": 3, "speed_mps": 4, "battery_power_w": 1, "altitude_m": 2, "ambient_c": 2,
                             "hvac_power_w": 1, "motor_torque_nm": 2})
    table.to_csv(out / f"{log.name}.csv.gz", index=False, compression={"method": "gzip", "mtime": 0})
    print(log.name, len(table), f"{log.energy_kwh:.4f} kWh", f"{log.distance_km:.3f} km", "; ".join(log.notes))
