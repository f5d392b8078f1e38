"""Instance and reference of station_lp_random_direct (numpy + scipy only, no evopt import).

Writes vehicles.csv and series.csv (5-minute grid, arrivals and departures on it) and solves the
whole-day LP with scipy.optimize.linprog (HiGHS through scipy), formulated independently:
one variable per (vehicle, step) while plugged in, V2G floors as explicit cumulative-sum rows,
storage energy eliminated (initial + cumulative power), station capacity as rows.
Semantics (evopt's documented ones): step k covers [t_k, t_k + 5 min); a vehicle is plugged in for
the steps wholly inside [arrival, departure]; delivered energy = demand (all demands feasible here).
"""
from pathlib import Path

import numpy as np
from scipy.optimize import linprog

from _station_csv import write_day

HERE = Path(__file__).resolve().parents[1] / "station_lp_random_direct"
rng = np.random.default_rng(7)
T, dt = 36, 5 / 60  # 3 hours of 5-minute steps
price = np.round(rng.uniform(-0.05, 0.25, T), 4)
load = np.round(rng.uniform(20, 60, T), 2)
pv = np.round(np.clip(40 * np.sin(np.linspace(0.2, 2.9, T)) + rng.normal(0, 3, T), 0, None), 2)
n = 15
first = rng.integers(0, 24, n)
stay = rng.integers(6, 13, n)
end = np.minimum(first + stay, T)
demand = np.round(rng.uniform(0.5, 1.0, n) * 7.0 * (end - first) * dt * 0.6, 3)
floor = np.where(rng.random(n) < 0.5, 1.0, 0.0)  # v2g_kwh
slot_kw, cap = 7.0, 60.0
S_E, S_P, S_MIN, S_MAX, S_0 = 60.0, 20.0, 6.0, 54.0, 30.0

t0 = np.datetime64("2025-01-31T09:00")
stamp = lambda k: str(t0 + np.timedelta64(int(5 * k), "m")).replace("T", " ")
write_day(HERE, stamp, price, first, end, demand, floor, load, pv)

cells = [(i, k) for i in range(n) for k in range(first[i], end[i])]
m = len(cells)
nx = m + T  # EV cells, then storage power
c = np.r_[dt * np.array([price[k] for _, k in cells]), dt * price]
bounds = [(-slot_kw, slot_kw)] * m + [(-S_P, S_P)] * T
A_eq = np.zeros((n, nx))
for j, (i, k) in enumerate(cells):
    A_eq[i, j] = dt
A_ub, b_ub = [], []
for i in range(n):  # V2G: -floor <= cumulative energy <= demand
    js = [j for j, (ii, _) in enumerate(cells) if ii == i]
    for q in range(len(js)):
        r = np.zeros(nx)
        r[js[:q + 1]] = dt
        A_ub += [-r, r]
        b_ub += [floor[i], demand[i]]
for k in range(T):  # station capacity on EV power
    r = np.zeros(nx)
    r[[j for j, (_, kk) in enumerate(cells) if kk == k]] = 1.0
    A_ub += [r, -r]
    b_ub += [cap, cap]
for k in range(T):  # storage energy S_0 + dt * sum p within [min, max]; final >= S_0
    r = np.zeros(nx)
    r[m:m + k + 1] = dt
    A_ub += [r, -r]
    b_ub += [S_MAX - S_0, S_0 - (S_0 if k == T - 1 else S_MIN)]
res = linprog(c, A_ub=np.array(A_ub), b_ub=b_ub, A_eq=A_eq, b_eq=demand, bounds=bounds, method="highs")
assert res.status == 0, res.message
print("optimal cost", res.fun + dt * price @ (load - pv))
