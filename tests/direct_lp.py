"""An independent formulation of the single-window station LP, for cross-checks.

Written directly as scipy.sparse matrices and solved by scipy.optimize.linprog (HiGHS dual
simplex through scipy, not cvxpy). It shares no code with evopt.station.builders: the V2G limits are
written as explicit cumulative-sum rows (a lower-triangular block per vehicle) rather than an
auxiliary cumulative variable, storage energy is eliminated (energy = initial + cumulative
power), and the lexicographic treatment of shortfalls is redone here.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog


def solve_direct(day, v2g: bool, details: bool = False):
    """Minimum cost of the whole day as one LP (evopt's policy="single"); returns (cost, shortfall total).

    The shortfall total is the lexicographic first phase's objective: kWh missing at departure plus
    1 % of the kWh missing at labelled vehicles' deadlines.
    """
    T, dt = day.steps, day.dt_h
    v = day.vehicles
    veh = v[v.status != "rejected"].reset_index(drop=True)
    cols = []  # (kind, vehicle or None, step)
    lb, ub = [], []
    def share(row, t):
        # the vehicle is plugged in for first_frac of its first step and last_frac of its last
        if "first_frac" not in veh:
            return 1.0
        if t == int(row.first_step):
            return float(row.first_frac)
        if t == int(row.end_step) - 1:
            return float(row.last_frac)
        return 1.0

    for i, row in veh.iterrows():
        for t in range(int(row.first_step), int(row.end_step)):
            cols.append(("p", i, t))
            lb.append(-row.max_kw * share(row, t) if v2g else 0.0)
            ub.append(row.max_kw * share(row, t))
    for i, row in veh.iterrows():
        cols.append(("s", i, None))
        lb.append(0.0)
        ub.append(row.energy_kwh)
    labelled = [i for i, row in veh.iterrows()
                if "deadline_step" in veh and bool(row.label) and row.deadline_step < row.end_step]
    # a deadline asks for what the stay can hold at most (a demand beyond it is short anyway)
    holdable = {i: min(float(veh.energy_kwh[i]), dt * sum(row.max_kw * share(row, t)
                                                          for t in range(int(row.first_step), int(row.end_step))))
                for i, row in veh.iterrows()}
    for i in labelled:
        cols.append(("l", i, None))  # energy missing at the deadline
        lb.append(0.0)
        ub.append(holdable[i])
    st = day.station.storage
    lossless = st is None or (st.charge_efficiency == 1 and st.discharge_efficiency == 1)
    if st is not None:
        for t in range(T):
            cols.append(("c", None, t))
            lb.append(0.0 if not lossless else -st.power_kw)
            ub.append(st.power_kw)
        if not lossless:
            for t in range(T):
                cols.append(("d", None, t))
                lb.append(0.0)
                ub.append(st.power_kw)
    if day.station.pv_curtailable:
        for t in range(T):
            cols.append(("u", None, t))
            lb.append(0.0)
            ub.append(day.pv_kw[t])
    if day.export_price is not None:
        for t in range(T):
            cols.append(("x", None, t))
            lb.append(0.0)
            ub.append(np.inf)
    n = len(cols)
    index = {c: k for k, c in enumerate(cols)}
    price = day.price

    # net power per step as rows of a matrix N (n x T) plus a constant
    N = sp.lil_matrix((T, n))
    const = day.load_kw.copy()
    for k, (kind, i, t) in enumerate(cols):
        if kind == "p":
            N[t, k] = 1.0
        elif kind == "c":
            N[t, k] = 1.0
        elif kind == "d":
            N[t, k] = -1.0
        elif kind == "u":
            N[t, k] = -1.0
    if not day.station.pv_curtailable:
        const = const - day.pv_kw
    N = N.tocsr()
    cost = dt * (N.T @ price)
    if day.export_price is not None:
        for t in range(T):
            cost[index[("x", None, t)]] += dt * (price[t] - day.export_price[t])

    A_ub, b_ub, A_eq, b_eq = [], [], [], []

    def row(entries, n=n):
        r = np.zeros(n)
        for k, val in entries:
            r[k] += val
        return r

    for i, rowv in veh.iterrows():
        cells = [index[("p", i, t)] for t in range(int(rowv.first_step), int(rowv.end_step))]
        A_eq.append(row([(k, dt) for k in cells] + [(index[("s", i, None)], 1.0)]))
        b_eq.append(rowv.energy_kwh)
        if i in labelled:
            early = [index[("p", i, t)] for t in range(int(rowv.first_step), int(rowv.deadline_step))]
            A_ub.append(row([(k, -dt) for k in early] + [(index[("l", i, None)], -1.0)]))
            b_ub.append(-holdable[i])
        if v2g:
            floor = -float(rowv.get("v2g_kwh", 0.0) or 0.0)
            head = max(float(rowv.get("headroom_kwh", np.nan)) if "headroom_kwh" in veh and np.isfinite(rowv.headroom_kwh) else rowv.energy_kwh, rowv.energy_kwh)
            for j in range(len(cells)):
                cum = [(k, dt) for k in cells[:j + 1]]
                A_ub.append(row([(k, -x) for k, x in cum]))  # -cum <= -floor
                b_ub.append(-floor)
                A_ub.append(row(cum))
                b_ub.append(head)
    # station capacity on EV power
    for t in range(T):
        entries = [(k, 1.0) for k, (kind, i, tt) in enumerate(cols) if kind == "p" and tt == t]
        if entries:
            A_ub.append(row(entries))
            b_ub.append(day.station.capacity_kw)
            A_ub.append(row([(k, -1.0) for k, _ in entries]))
            b_ub.append(day.station.capacity_kw)
    if st is not None:
        # energy_t = initial + dt * sum_{tau <= t} (eta_c c - d / eta_d) within [min, max]; final >= final_kwh
        for t in range(T):
            entries = []
            for tau in range(t + 1):
                if lossless:
                    entries.append((index[("c", None, tau)], dt))
                else:
                    entries.append((index[("c", None, tau)], dt * st.charge_efficiency))
                    entries.append((index[("d", None, tau)], -dt / st.discharge_efficiency))
            r = row(entries)
            A_ub.append(r)
            b_ub.append(st.max_kwh - st.initial_kwh)
            A_ub.append(-r)
            b_ub.append(st.initial_kwh - (st.final_kwh if t == T - 1 else st.min_kwh))
    if day.export_price is not None:
        for t in range(T):  # x_t >= -net_t  <=>  -N_t z - x_t <= const_t
            r = -N[t].toarray().ravel()
            r[index[("x", None, t)]] -= 1.0
            A_ub.append(r)
            b_ub.append(const[t])
    if day.station.grid_import_kw is not None:
        for t in range(T):
            A_ub.append(N[t].toarray().ravel())
            b_ub.append(day.station.grid_import_kw - const[t])
    if day.station.grid_export_kw is not None:
        for t in range(T):
            A_ub.append(-N[t].toarray().ravel())
            b_ub.append(day.station.grid_export_kw + const[t])

    A_ub = sp.csr_matrix(np.array(A_ub)) if A_ub else None
    A_eq = sp.csr_matrix(np.array(A_eq)) if A_eq else None
    bounds = list(zip(lb, [None if not np.isfinite(u) else u for u in ub]))
    # energy first, then deadlines at 1 % of its weight (evopt's documented objective), then cost
    short = np.array([1.0 if c[0] == "s" else (0.01 if c[0] == "l" else 0.0) for c in cols])
    first = linprog(short, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
    assert first.status == 0, first.message
    least = first.fun
    A2 = sp.vstack([A_ub, sp.csr_matrix(short)]) if A_ub is not None else sp.csr_matrix(short)
    # the same slack on the first phase as evopt's documented one (builders.LEX_TOL_KWH + 1e-9 least):
    # both then solve one and the same program
    b2 = list(b_ub) + [least + 1e-7 + 1e-9 * abs(least)]
    # lateness stays penalised in the cost phase (as in evopt: the slack must not buy lateness)
    big = 1e3 * (float(np.max(np.abs(price))) + 1.0)
    late = np.array([0.01 if c[0] == "l" else 0.0 for c in cols])
    res = linprog(cost + big * late, A_ub=A2, b_ub=b2, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
    assert res.status == 0, res.message
    total = float(cost @ res.x + dt * price @ const)
    if details:
        p = np.array([c[0] == "p" for c in cols])
        ev_cost = float(dt * sum(price[c[2]] * res.x[k] for k, c in enumerate(cols) if c[0] == "p"))
        return {"cost": total, "first_phase": float(least), "delivered_kwh": float(dt * res.x[p].sum()),
                "ev_cost": ev_cost}
    return total, float(least)
