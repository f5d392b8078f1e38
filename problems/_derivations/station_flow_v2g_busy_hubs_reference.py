"""Instance and reference of station_flow_v2g_busy_hubs_direct (numpy + scipy only, no evopt import).

A six-hour V2G day on a one-minute grid with five-minute prices and 400 vehicles, about a hundred
plugged in at once, on a station whose capacity binds (0.15 x 400 x 7 kW). evopt's network simplex
holds each node's potential as its nearest hub's plus an offset, the hubs being the station's step
nodes (here each of hundreds of arcs), the grid and the shortfall; on a day this busy most pivots move
vehicles below a station node, so the day runs through that bookkeeping at every pivot.

The reference is the day's LP written out here with an energy state per plugged-in step (not evopt's
flow, not its cumulative-sum rows): e[j] = e[j-1] + p[j] dt along each vehicle's stay, the V2G floor
and the headroom as bounds on e (evopt's documented semantics: on a V2G day every vehicle may
discharge, down to its v2g_kwh, default 0, below its arrival energy; up to its demand above it), e at departure plus the shortfall equal to the demand, the station's
capacity as rows both ways; solved by scipy.optimize.linprog (HiGHS through scipy) in evopt's
documented lexicographic order (the least total shortfall, then the least cost with the shortfall
held to it, slack 1e-7 kWh + 1e-9 relative). evopt's tie-break (1e-5 $/kWh discharged) is not in the
reference; it moves evopt's cost by far less than the check's 1e-6.
Semantics (evopt's documented ones): step k covers [t_k, t_k + 1 min); a vehicle is plugged in for
the steps wholly inside [arrival, departure].
Run: python problems/_derivations/station_flow_v2g_busy_hubs_reference.py (writes the instance's
CSVs and prints the reference figures).
"""
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from _station_csv import write_day

HERE = Path(__file__).resolve().parents[1] / "station_flow_v2g_busy_hubs_direct"
rng = np.random.default_rng(2312)
T, dt = 360, 1 / 60  # six hours of one-minute steps
price = np.repeat(np.round(rng.uniform(0.02, 0.40, T // 5), 4), 5)  # a price every five minutes
n = 400
first = rng.integers(0, T - 30, n)
end = np.minimum(first + rng.integers(30, 180, n), T)
slot_kw = 7.0
demand = np.round(rng.uniform(0.3, 1.0, n) * slot_kw * (end - first) * dt * 0.9, 3)
v2g_kwh = np.round(np.where(rng.random(n) < 0.7, rng.uniform(0.0, 3.0, n), 0.0), 3)
cap = 0.15 * n * slot_kw

t0 = np.datetime64("2025-03-04T12:00")
stamp = lambda k: str(t0 + np.timedelta64(int(k), "m")).replace("T", " ")  # noqa: E731
if __name__ == "__main__":
    write_day(HERE, stamp, price, first, end, demand, v2g_kwh)

# columns: power p per cell, energy e per cell (after it), shortfall per vehicle
stay = end - first
veh = np.repeat(np.arange(n), stay)
step = np.concatenate([np.arange(a, b) for a, b in zip(first, end)])
m = len(veh)
P, E, SH = 0, m, 2 * m
nx = 2 * m + n
is_first = np.r_[True, veh[1:] != veh[:-1]]
is_last = np.r_[veh[1:] != veh[:-1], True]
cost = np.zeros(nx)
cost[P:P + m] = dt * price[step]
lower_p = np.full(m, -slot_kw)  # a V2G day: every vehicle may discharge, down to v2g_kwh below its arrival
bounds = np.column_stack([np.r_[lower_p, -v2g_kwh[veh], np.zeros(n)], np.r_[np.full(m, slot_kw), demand[veh], demand]])
# e[j] - e[j-1] - dt p[j] = 0 (e[-1] = 0 at a vehicle's first cell); e[last] + short = demand
j = np.arange(m)
prev = np.flatnonzero(~is_first)
rows = np.r_[j, j, prev, m + np.arange(n), m + np.arange(n)]
cols = np.r_[E + j, P + j, E + prev - 1, E + np.flatnonzero(is_last), SH + np.arange(n)]
vals = np.r_[np.ones(m), np.full(m, -dt), -np.ones(len(prev)), np.ones(n), np.ones(n)]
A_eq = sp.csr_matrix((vals, (rows, cols)), shape=(m + n, nx))
b_eq = np.r_[np.zeros(m), demand]
# the station's capacity, both ways: -cap <= sum of a step's power <= cap
A_cap = sp.csr_matrix((np.ones(m), (step, P + j)), shape=(T, nx))
A_ub = sp.vstack([A_cap, -A_cap]).tocsr()
b_ub = np.full(2 * T, cap)
short = np.zeros(nx)
short[SH:] = 1.0
first_phase = linprog(short, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
assert first_phase.status == 0, first_phase.message
least = first_phase.fun
res = linprog(cost, A_ub=sp.vstack([A_ub, sp.csr_matrix(short)]), b_ub=np.r_[b_ub, least + 1e-7 + 1e-9 * least],
              A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
assert res.status == 0, res.message
if __name__ == "__main__":
    print("least shortfall [kWh]", least)
    print("optimal cost [$]", res.fun)
    print("delivered [kWh]", float(demand.sum() - res.x[SH:].sum()))
