"""Rolling V2G windows (issue 23's "reuse" item): does a window's simplex pay to start from the last
window's plan?

The default MPC with V2G on the large-station day (`bench_large_station.py`'s generator); each window
after the first is solved again three ways: from the simplex's artificial tree, from the one-way
day's flow (the default crash start: `evopt.station.flow._v2g_start`), and from the previous window's
plan on this window's cells (full charge and full discharge cells at their bounds, a vehicle's cells
from its first one outside its band on dropped, as the crash start does). Prints the pivots and the
seconds of each, and the one-way flows' own time (what the previous plan would save).

Run: python benchmarks/bench_window_reuse.py [--vehicles 1000]
"""
import argparse
import os
import time

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

from evopt import schedule_day  # noqa: E402
from evopt.fleet import synthetic_station_day  # noqa: E402
import evopt.station.flow as fl  # noqa: E402
import evopt.station.schedule as engine  # noqa: E402


def start_from(net, layout, power_kw, steps):
    """The first basis from a signed plan per cell [kW] (the crash start's tree, with discharges)."""
    veh, step, upper = layout["veh"], layout["step"], layout["upper"]
    u, at, ids, k, one = net["units"], net["at"], net["ids"], net["k"], net["one"]
    nv, m = len(u["need"]), len(k)
    c = np.where((power_kw >= upper * (1 - 1e-9)) & (upper > 0), u["cell"], 0)
    d = np.where((power_kw <= -upper * (1 - 1e-9)) & (upper > 0) & (layout["lower"] < 0), u["cell"], 0)
    first = np.concatenate([[0], np.cumsum(layout["n_i"])[:-1]])
    two = layout["lower"] < 0
    stock = np.where(two, u["stock"][veh], 0)
    band = np.where(two, u["band"][veh], np.iinfo(np.int64).max // 4)
    for _ in range(6):
        net_u = c - d
        cum = np.cumsum(net_u)
        cum = cum - (cum[first] - net_u[first])[veh]
        level = stock + cum
        bad = (level < 0) | (level > band) | (cum > u["need"][veh])
        # zero every cell from a vehicle's first bad one on
        badc = np.cumsum(bad)
        badc = badc - (badc[first] - bad[first])[veh]
        c, d = np.where(badc > 0, 0, c), np.where(badc > 0, 0, d)
        per = np.bincount(step, weights=c - d, minlength=steps).astype(np.int64)
        over = (per > u["up"]) | (-per > u["down"])
        c, d = np.where(over[step], 0, c), np.where(over[step], 0, d)
        if not bad.any() and not over.any():
            break
    net_u = c - d
    per = np.bincount(step, weights=net_u, minlength=steps).astype(np.int64)
    cum = np.cumsum(net_u)
    cum = cum - (cum[first] - net_u[first])[veh]
    short = u["need"] - np.bincount(veh, weights=net_u, minlength=nv).astype(np.int64)
    flows = np.zeros(len(net["tails"]), np.int64)
    flows[at["grid"]:at["grid"] + steps] = np.maximum(per, 0)
    flows[at["grid"] + steps:at["grid"] + 2 * steps] = np.maximum(-per, 0)
    flows[at["one"]:at["one"] + len(one)] = c[one]
    flows[at["charge"]:at["charge"] + m] = c[k]
    flows[at["discharge"]:at["discharge"] + m] = d[k]
    ends = np.r_[net["seg"][1:] != net["seg"][:-1], True] if m else np.zeros(0, bool)
    chain = (u["stock"][veh[k]] + cum[k])[ends]
    flows[at["battery"]:at["battery"] + len(chain)] = chain
    flows[at["short"]] = short.sum()
    flows[at["short_each"]:at["short_each"] + nv] = short
    pred = np.full(net["nodes"], -1, np.int64)
    pred[ids["S"]] = np.where(per > 0, at["grid"] + np.arange(steps), at["grid"] + steps + np.arange(steps))
    pred[ids["X"]] = at["short"] if short.sum() > 0 else -1
    pred[ids["E"]] = np.where(short > 0, at["short_each"] + np.arange(nv), -1)
    pred[ids["N"]] = np.where(chain < u["band"][veh[k][ends]], at["battery"] + np.arange(len(chain)), -1)
    return flows, pred



def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=1000, help="the day's vehicles (default 1000)")
    args = parser.parse_args()
    flows_args, windows = [], []
    orig_flow, orig_win = fl.solve_v2g_flow, engine.solve_window

    def record_flow(*a, **kw):
        flows_args.append((a, kw))
        return orig_flow(*a, **kw)

    def record_window(view, state, pol, w0, w1, **kw):
        plan = orig_win(view, state, pol, w0, w1, **kw)
        windows.append((w0, w1, plan.rows.copy(), plan.ev.copy()))
        return plan

    fl.solve_v2g_flow, engine.solve_window = record_flow, record_window
    sd = synthetic_station_day(f"large-{args.vehicles}", args.vehicles, seed=0)
    schedule_day(sd.station, sd.vehicles, sd.series, policy="mpc", v2g=True, progress=False)
    fl.solve_v2g_flow, engine.solve_window = orig_flow, orig_win
    assert len(flows_args) == len(windows)
    tot = {"artificial": [0, 0.0], "one-way flow": [0, 0.0], "previous plan": [0, 0.0]}
    one_way_s, crash_start = 0.0, fl._v2g_start
    for j in range(1, len(windows)):
        (layout, floor, head, price, cap, dt, steps), kw = flows_args[j]
        w0, _, rows, _ = windows[j]
        p0, p1, prow, pev = windows[j - 1]
        where = {r: i for i, r in enumerate(prow)}
        veh, step = layout["veh"], layout["step"]
        prev = np.zeros(len(veh))
        for r_i, r in enumerate(rows):
            if r in where:
                sel = np.flatnonzero(veh == r_i)
                at = step[sel] + w0
                ok = (at >= p0) & (at < p1)
                prev[sel[ok]] = pev[where[r], at[ok] - p0]
        for name in tot:
            if name == "previous plan":  # the crash start's one-way flow is then not used
                fl._v2g_start = lambda net, lay, one_way, st: start_from(net, lay, prev, st)  # noqa: E731
            start = time.perf_counter()
            _, _, rec = orig_flow(layout, floor, head, price, cap, dt, steps, **kw, crash=name != "artificial")
            tot[name][0] += rec["pivots"]
            tot[name][1] += time.perf_counter() - start
            fl._v2g_start = crash_start
            assert rec["start"] == ("artificial" if name == "artificial" else "given"), (name, j)
        base = kw.get("base_kw")
        capv = np.broadcast_to(np.asarray(cap, float), (steps,)) - (0 if base is None else base)
        start = time.perf_counter()
        fl.solve_flow(layout, price, capv, dt, steps, cell_cost=kw.get("cell_cost"), deferred=kw.get("deferred"))
        one_way_s += time.perf_counter() - start
    print(f"default MPC with V2G, {args.vehicles} vehicles: windows 2-{len(windows)} solved again")
    for name, (pivots, seconds) in tot.items():
        print(f"  from the {name:13s}: {pivots:9d} pivots, {seconds:6.2f} s")
    print(f"  the one-way flows themselves: {one_way_s:.2f} s (what starting from the previous plan saves at most)")


if __name__ == "__main__":
    main()
