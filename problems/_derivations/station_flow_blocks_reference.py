"""Instance and reference of station_flow_v2g_hourly_prices_direct (numpy + scipy only, no evopt import).

A V2G day whose prices hold for an hour (12 five-minute steps): evopt's V2G flow gives a vehicle's
battery one node per stretch of one price and splits it where the energy leaves its band inside the
stretch, so this day (tight station, small V2G allowances, vehicles arriving and leaving inside the
hours) is one it must split. The reference is the whole-day LP written out here with
scipy.optimize.linprog (HiGHS through scipy): one variable per (vehicle, step) while plugged in, the
V2G floors and the headroom as explicit cumulative-sum rows at every step, a shortfall per vehicle,
the station's capacity as rows both ways, and the lexicographic order (the least total shortfall,
then the least cost with the shortfall held to it, evopt's documented slack: 1e-7 kWh + 1e-9
relative). evopt's tie-break (1e-5 $/kWh discharged) is not in the reference; it moves evopt's cost
by far less than the check's 1e-6.
Semantics (evopt's documented ones): step k covers [t_k, t_k + 5 min); a vehicle is plugged in for
the steps wholly inside [arrival, departure].
Run: python problems/_derivations/station_flow_blocks_reference.py (prints the reference figures).
"""
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from _station_csv import write_day

HERE = Path(__file__).resolve().parents[1] / "station_flow_v2g_hourly_prices_direct"
rng = np.random.default_rng(2023)
T, dt = 96, 5 / 60  # 8 hours of 5-minute steps
price = np.repeat(np.round(rng.uniform(0.02, 0.40, T // 12), 4), 12)  # one price an hour
n = 50
first = rng.integers(0, 84, n)
end = np.minimum(first + rng.integers(3, 40, n), T)
demand = np.round(rng.uniform(0.3, 1.0, n) * 7.0 * (end - first) * dt * 0.9, 3)
v2g_kwh = np.round(np.where(rng.random(n) < 0.7, rng.uniform(0.0, 1.5, n), 0.0), 3)
slot_kw, cap = 7.0, 35.0

t0 = np.datetime64("2025-02-03T10:00")
stamp = lambda k: str(t0 + np.timedelta64(int(5 * k), "m")).replace("T", " ")  # noqa: E731
if __name__ == "__main__":
    write_day(HERE, stamp, price, first, end, demand, v2g_kwh)

cells = [(i, k) for i in range(n) for k in range(first[i], end[i])]
m = len(cells)
P, SH = 0, m  # columns: EV cells, shortfalls
nx = m + n
cost = np.zeros(nx)
cost[P:P + m] = dt * price[[k for _, k in cells]]
lower = np.full(m, -slot_kw)  # a V2G day: every vehicle may discharge, down to v2g_kwh below its arrival
bounds = [(float(lo), slot_kw) for lo in lower] + [(0.0, float(d)) for d in demand]
A_eq = sp.lil_matrix((n, nx))
for j, (i, k) in enumerate(cells):
    A_eq[i, P + j] = dt
for i in range(n):
    A_eq[i, SH + i] = 1.0
rows, b_ub = [], []
for i in range(n):  # -v2g_kwh <= cumulative energy <= demand, at every step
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
    print("optimal cost [$]", res.fun)
    print("delivered [kWh]", float(demand.sum() - res.x[SH:SH + n].sum()))
