"""The network simplex's own choices (issue 23): hub potentials and the block search's block, on the
V2G day's merged relaxation (the first network `solve_v2g_flow` gives the simplex) on the thesis day with
V2G and on the large-station benchmark's days (one-minute grid 09:00-22:00, binding capacity).

For each size, the same network is solved with each choice in turn, ``--repeats`` rounds (so the
machine's drift falls on all of them), and the median time printed beside the pivots, the nodes the
potentials' updates touched a pivot, and the ratio to LEMON's choice (plain potentials, blocks of
sqrt(arcs)). Every choice must reach the same optimum (checked: the same cost, exactly). The defaults
(`netsimplex.HUB_DEGREE`, `netsimplex.BLOCK_MAX`) are the ones this measures.

Run: python benchmarks/bench_netsimplex.py [--sizes 1000 4000] [--blocks 120 200 324] [--repeats 5]
     [--record docs/_measured/netsimplex.json]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from _timing import record
from evopt import schedule_day
from evopt.fleet import synthetic_station_day
from evopt.station import netsimplex


def relaxation(n: int | None) -> dict:
    """The arguments of the day's first simplex solve (its merged relaxation), caught on the way: the
    large-station day of n vehicles, or (None) the thesis day with V2G (Table 4.3, test 3)."""
    import evopt

    plain, caught = netsimplex.min_cost_flow, []

    def spy(*args, **kwargs):
        if not caught:
            caught.append((args, kwargs))
        return plain(*args, **kwargs)

    netsimplex.min_cost_flow = spy
    try:
        if n is None:
            sc = evopt.thesis_day()
            schedule_day(sc.station, sc.vehicles, sc.series, policy="offline", v2g=True, horizon=sc.horizon,
                         restart=sc.restart, progress=False)
        else:
            sd = synthetic_station_day(f"large-{n}", n, seed=0)
            schedule_day(sd.station, sd.vehicles, sd.series, policy="offline", v2g=True, progress=False)
    finally:
        netsimplex.min_cost_flow = plain
    (tails, heads, caps, costs, supply), kwargs = caught[0]
    return {"tails": tails, "heads": heads, "caps": caps, "costs": costs, "supply": supply,
            "scan": kwargs.get("scan"), "start": kwargs.get("start")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 4000])
    ap.add_argument("--blocks", type=int, nargs="+", default=[120, 200, 324])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--record", default=None)
    args = ap.parse_args()
    netsimplex.warm()
    keep = netsimplex.BLOCK_MAX
    choices = [("plain", 0)] + [(h, b) for h in ("plain", "hubs") for b in args.blocks]  # 0: sqrt(arcs)
    rows = []
    try:
        for n in [None] + args.sizes:  # the thesis day first
            net = relaxation(n)
            day = "thesis day" if n is None else f"{n} vehicles"
            nodes, arcs = len(net["supply"]), len(net["tails"])
            runs = {c: [] for c in choices}
            for _ in range(args.repeats):
                for hubs, block in choices:
                    netsimplex.BLOCK_MAX = block or 1 << 40
                    info = {}
                    start = time.perf_counter()
                    flows, _, _ = netsimplex.min_cost_flow(
                        net["tails"], net["heads"], net["caps"], net["costs"], net["supply"], scan=net["scan"],
                        start=net["start"], info=info, hubs=np.zeros(nodes, bool) if hubs == "plain" else None)
                    cost = int(flows.astype(object) @ np.asarray(net["costs"]).astype(object))
                    runs[(hubs, block)].append((time.perf_counter() - start, info, cost))
            base = float(np.median([r[0] for r in runs[("plain", 0)]]))
            costs = {r[2] for rs in runs.values() for r in rs}
            assert len(costs) == 1, f"{day}: the choices' optima differ: {costs}"
            print(f"{day}: {nodes} nodes, {arcs} arcs "
                  f"(median of {args.repeats}; ratio to plain, sqrt(arcs))")
            print(f"  {'potentials':>10s} {'block':>6s} {'s':>7s} {'ratio':>6s} {'pivots':>8s} "
                  f"{'touched/pivot':>13s} {'hubs':>5s}")
            for (hubs, block), rs in runs.items():
                med = float(np.median([r[0] for r in rs]))
                info = rs[0][1]
                label = str(block) if block else f"{int(np.ceil(np.sqrt(arcs)))}*"
                print(f"  {hubs:>10s} {label:>6s} {med:7.3f} {med / base:6.2f} {info['pivots']:8d} "
                      f"{info['shifted'] / max(info['pivots'], 1):13.0f} {info['hubs']:5d}")
                rows.append({"day": day, "vehicles": n, "nodes": nodes, "arcs": arcs, "potentials": hubs,
                             "block": block or int(np.ceil(np.sqrt(arcs))), "seconds": med, "ratio": med / base,
                             "runs_s": [r[0] for r in rs], "pivots": info["pivots"], "touched": info["shifted"],
                             "hubs": info["hubs"], "default": hubs == "hubs" and block == keep})
            print("  * sqrt(arcs), LEMON's block")
    finally:
        netsimplex.BLOCK_MAX = keep
    if args.record:
        record(args.record, {"benchmark": "benchmarks/bench_netsimplex.py", "rows": rows})


if __name__ == "__main__":
    main()
