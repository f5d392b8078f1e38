"""Derive the default motor and inverter loss shares from the BMW i3 logs (SHARED_DEFAULTS["loss_*_share"]).

    python tools/derive_motor_losses.py PATH/TO/bmw_i3_tum/trips     (the 10 Hz originals)

At the battery terminals, P_batt - P_hvac = T w + P_loss + P_base, with the logged motor torque T
[N m], the motor speed w = v / r_d x i_g [rad/s] (i3: r_d 0.350 m, i_g 9.665) and the logged HVAC
power. A non-negative least-squares fit of P_batt - P_hvac - T w on (1, T^2, w, w^2) gives the
losses; TripA06 is left out (its heating signal reads 5.3 kW at 30 degC). The shares scale the
coefficients to the motor's rating (125 kW, 250 N m, 1150 rad/s at 150 km/h): copper = k1 T_max^2
/ P_max, iron = k3 w_max^2 / P_max, standby = (k0 - the 380 W base load at standstill) / P_max.
"""

import sys
from pathlib import Path

import numpy as np
from scipy.optimize import nnls

from evopt.io import read_trip_log

R_D, I_G = 0.350, 9.665
P_MAX, T_MAX, W_MAX = 125e3, 250.0, (150 / 3.6) / R_D * I_G
BASE_W = 380.0

rows, ys = [], []
for path in sorted(Path(sys.argv[1]).glob("Trip*.csv.gz")):
    if path.name.startswith("TripA06"):
        continue
    t = read_trip_log(path, dt_s=None).table
    torque, w = t.motor_torque_nm.to_numpy(), t.speed_mps.to_numpy() / R_D * I_G
    y = t.battery_power_w.to_numpy() - t.hvac_power_w.to_numpy() - torque * w
    ok = np.isfinite(y)
    rows.append(np.column_stack([np.ones(ok.sum()), torque[ok] ** 2, w[ok], w[ok] ** 2]))
    ys.append(y[ok])
X, y = np.vstack(rows), np.concatenate(ys)
scale = np.sqrt((X ** 2).mean(axis=0))
k, _ = nnls(X / scale, y)
k0, k1, k2, k3 = k / scale
print(f"{len(y)} samples: P_loss + P_base = {k0:.1f} W + {k1:.4f} T^2 + {k2:.4f} w + {k3:.6f} w^2")
print(f"loss_copper_share = {k1 * T_MAX ** 2 / P_MAX:.4f}")
print(f"loss_iron_share = {(k2 * W_MAX + k3 * W_MAX ** 2) / P_MAX:.4f}")
print(f"loss_standby_share = {(k0 - BASE_W) / P_MAX:.5f}")
