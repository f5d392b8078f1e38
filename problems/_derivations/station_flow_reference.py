"""Instance and reference of station_flow_v2g_lossy_storage_direct (numpy + scipy only, no evopt import).

A day that evopt solves by its flows (the V2G network simplex for the vehicles, a small LP for the
storage and the curtailable PV); the reference is the whole-day LP written out here with
scipy.optimize.linprog (HiGHS through scipy): one variable per (vehicle, step) while plugged in, V2G
floors and headroom as explicit cumulative-sum rows, a shortfall per vehicle, the storage's charge
and discharge with their losses and its energy eliminated, PV used within what it makes, the
station's capacity as rows. The capacity binds: the optimum is lexicographic (the least total
shortfall, then the least cost with the shortfall held to it, the slack evopt documents:
1e-7 kWh + 1e-9 relative). evopt's tie-breaks (1e-5 $/kWh discharged or cycled) are not in the
reference; they move evopt's cost by far less than the check's 1e-6.
Semantics (evopt's documented ones): step k covers [t_k, t_k + 5 min); a vehicle is plugged in for
the steps wholly inside [arrival, departure]; the storage ends with at least its initial energy.
Run: python problems/_derivations/station_flow_reference.py (prints the reference figures).
"""
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from _station_csv import write_day

HERE = Path(__file__).resolve().parents[1] / "station_flow_v2g_lossy_storage_direct"
rng = np.random.default_rng(23)
T, dt = 72, 5 / 60  # 6 hours of 5-minute steps
price = np.round(rng.uniform(-0.04, 0.35, T), 4)
load = np.round(rng.uniform(10, 40, T), 2)
pv = np.round(np.clip(45 * np.sin(np.linspace(0.1, 3.0, T)) + rng.normal(0, 4, T), 0, None), 2)
n = 40
first = rng.integers(0, 60, n)
end = np.minimum(first + rng.integers(4, 30, n), T)
demand = np.round(rng.uniform(0.3, 1.0, n) * 7.0 * (end - first) * dt * 0.8, 3)
v2g_kwh = np.round(np.where(rng.random(n) < 0.6, rng.uniform(0.5, 6.0, n), 0.0), 3)
slot_kw, cap = 7.0, 22.0
S_E, S_P, S_MIN, S_MAX, S_0, ETA = 80.0, 30.0, 8.0, 72.0, 40.0, 0.92

t0 = np.datetime64("2025-01-31T09:00")
stamp = lambda k: str(t0 + np.timedelta64(int(5 * k), "m")).replace("T", " ")  # noqa: E731
if __name__ == "__main__":
    write_day(HERE, stamp, price, first, end, demand, v2g_kwh, load, pv)

cells = [(i, k) for i in range(n) for k in range(first[i], end[i])]
m = len(cells)
# columns: EV cells, shortfalls, storage charge, storage discharge, PV used
P, SH, C, D, U = 0, m, m + n, m + n + T, m + n + 2 * T
nx = U + T
cost = np.zeros(nx)
cost[P:P + m] = dt * price[[k for _, k in cells]]
cost[C:C + T], cost[D:D + T], cost[U:U + T] = dt * price, -dt * price, -dt * price
bounds = ([(-slot_kw, slot_kw)] * m + [(0.0, float(d)) for d in demand] + [(0.0, S_P)] * (2 * T)
          + [(0.0, float(x)) for x in pv])
A_eq = sp.lil_matrix((n, nx))
for j, (i, k) in enumerate(cells):
    A_eq[i, P + j] = dt
for i in range(n):
    A_eq[i, SH + i] = 1.0
rows, b_ub = [], []
for i in range(n):  # -v2g_kwh <= cumulative energy <= demand
    js = [j for j, (ii, _) in enumerate(cells) if ii == i]
    for q in range(len(js)):
        r = np.zeros(nx)
        r[[P + j for j in js[:q + 1]]] = dt
        rows += [-r, r]
        b_ub += [v2g_kwh[i], demand[i]]
for k in range(T):  # |EV power| within the station's capacity
    r = np.zeros(nx)
    r[[P + j for j, (_, kk) in enumerate(cells) if kk == k]] = 1.0
    rows += [r, -r]
    b_ub += [cap, cap]
for k in range(T):  # storage energy S_0 + dt * sum (eta c - d / eta) within [min, max]; final >= S_0
    r = np.zeros(nx)
    r[C:C + k + 1] = dt * ETA
    r[D:D + k + 1] = -dt / ETA
    rows += [r, -r]
    b_ub += [S_MAX - S_0, S_0 - (S_0 if k == T - 1 else S_MIN)]
A_ub = sp.csr_matrix(np.array(rows))
short = np.zeros(nx)
short[SH:SH + n] = 1.0
first_phase = linprog(short, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq.tocsr(), b_eq=demand, bounds=bounds, method="highs")
assert first_phase.status == 0, first_phase.message
least = first_phase.fun
res = linprog(cost, A_ub=sp.vstack([A_ub, sp.csr_matrix(short)]), b_ub=list(b_ub) + [least + 1e-7 + 1e-9 * least],
              A_eq=A_eq.tocsr(), b_eq=demand, bounds=bounds, method="highs")
assert res.status == 0, res.message
if __name__ == "__main__":
    print("least shortfall [kWh]", least)
    print("optimal cost [$]", res.fun + dt * price @ load)
    print("delivered [kWh]", float(demand.sum() - res.x[SH:SH + n].sum()))
