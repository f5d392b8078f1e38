"""V2G and storage days by the flows (evopt.station.flow, evopt.station.netsimplex) against LPs.

A V2G day's vehicles are a minimum-cost flow over a time-expanded network, solved by evopt's network
simplex; the storage and curtailable PV are their own LP. Each is checked against a reference that
shares no code with it: the simplex against OR-tools' cost-scaling min-cost flow on random networks
(the same integer optimum), whole days against tests/direct_lp.py (scipy's HiGHS on a formulation
written out row by row) with V2G floors, storage with and without losses, curtailable PV, port groups
and negative prices, and rolling windows (MPC, the thesis policy) against the station LP of their own
builders, into which the flow's schedule is put.
"""

import sys
from pathlib import Path

import dataclasses
import numpy as np
import pytest

import evopt
from evopt.errors import SolverError
from evopt.station import flow, netsimplex
from evopt.station import schedule as engine
from evopt.station.builders import EVFleet
from evopt.station.model import prepare_day
from evopt.station.policies import MPC, get_policy

sys.path.insert(0, str(Path(__file__).parent))
from direct_lp import solve_direct  # noqa: E402
from test_flow import put_deferred, random_day, window_state  # noqa: E402

pytestmark = pytest.mark.skipif(not netsimplex.available(), reason="numba (a core dependency) is not installed")


def test_the_network_simplex_is_the_exact_optimum():
    from ortools.graph.python import min_cost_flow as ortools_flow

    rng = np.random.default_rng(7)
    infeasible = 0
    for trial in range(300):
        n = int(rng.integers(2, 40))
        m = int(rng.integers(n, 6 * n))
        tails = rng.integers(0, n, m)
        heads = (tails + rng.integers(1, n, m)) % n
        caps, costs = rng.integers(0, 20, m), rng.integers(-10, 30, m)
        supply = np.zeros(n, np.int64)
        for _ in range(5):
            a, b = rng.integers(0, n, 2)
            x = int(rng.integers(0, 10))
            supply[a] += x
            supply[b] -= x
        ref = ortools_flow.SimpleMinCostFlow()
        ref.add_arcs_with_capacity_and_unit_cost(tails, heads, caps, costs)
        ref.set_nodes_supplies(np.arange(n), supply)
        status = ref.solve()
        flows, feasible, _ = netsimplex.min_cost_flow(tails, heads, caps, costs, supply)
        assert feasible == (status == ref.OPTIMAL), trial
        if not feasible:
            infeasible += 1
            continue
        assert int(flows @ costs) == ref.optimal_cost(), trial
        assert ((flows >= 0) & (flows <= caps)).all()
        # another pricing order: another path, the same optimum
        scanned, _, _ = netsimplex.min_cost_flow(tails, heads, caps, costs, supply, scan=rng.permutation(m))
        assert int(scanned @ costs) == ref.optimal_cost(), trial
        np.testing.assert_array_equal(np.bincount(tails, flows, n) - np.bincount(heads, flows, n), supply)
        # the potentials are optimal duals: complementary slackness on every arc that can carry flow
        _, _, _, pi = netsimplex.min_cost_flow(tails, heads, caps, costs, supply, duals=True)
        live = np.flatnonzero((caps > 0) & (tails != heads))
        rc = costs[live] - pi[tails[live]] + pi[heads[live]]
        assert (rc[flows[live] == 0] >= 0).all() and (rc[flows[live] == caps[live]] <= 0).all(), trial
        assert (rc[(flows[live] > 0) & (flows[live] < caps[live])] == 0).all(), trial
        # a given first basis: the artificial star written out is strongly feasible and taken; a tree
        # with a cycle (two nodes each other's parent) is refused for the artificial start; both reach
        # the same optimum
        live = np.flatnonzero(caps > 0)
        for pred, taken in ((np.full(n, -1), "given"), (None, "artificial")):
            if pred is None:
                if not len(live):
                    continue
                a = live[0]
                pred = np.full(n, -1)
                pred[tails[a]], pred[heads[a]] = a, a
            info = {}
            again, feasible, _ = netsimplex.min_cost_flow(tails, heads, caps, costs, supply,
                                                          start=(np.zeros(m, np.int64), pred), info=info)
            assert feasible and info["start"] == taken, trial
            assert int(again @ costs) == ref.optimal_cost(), trial
    assert 10 < infeasible < 290  # both kinds are exercised


def test_hub_potentials_change_the_work_not_the_path():
    """The simplex holds each node's potential as its nearest hub's plus an offset (netsimplex's
    ``hubs``). The potentials are the same integers as held plainly, so every mask of hubs takes the
    same pivots to the same flow and duals; the optimum is OR-tools' on networks with a few nodes of
    many arcs (the default finds them), hundreds of pivots each, most of them feasible."""
    from ortools.graph.python import min_cost_flow as ortools_flow

    rng = np.random.default_rng(23)
    found, feasible_count = 0, 0
    for trial in range(40):
        n = int(rng.integers(50, 400))
        m = int(rng.integers(2 * n, 5 * n))
        tails, heads = rng.integers(0, n, m), rng.integers(0, n, m)
        centre = rng.choice(n, int(rng.integers(2, 12)), replace=False)
        near = rng.uniform(size=m) < 0.6  # most arcs touch a hub, in either direction
        side = rng.uniform(size=m) < 0.5
        tails = np.where(near & side, rng.choice(centre, m), tails)
        heads = np.where(near & ~side, rng.choice(centre, m), heads)
        heads = np.where(heads == tails, (heads + 1) % n, heads)
        caps, costs = rng.integers(0, 30, m), rng.integers(-20, 40, m)
        # supplies with a dear arc for each, so that most networks are feasible
        pairs = rng.choice(n, (n // 3, 2))
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
        sent = rng.integers(0, 15, len(pairs))
        supply = np.bincount(pairs[:, 0], sent, n).astype(np.int64) - np.bincount(pairs[:, 1], sent, n).astype(np.int64)
        if trial % 4:
            tails, heads = np.r_[tails, pairs[:, 0]], np.r_[heads, pairs[:, 1]]
            caps, costs = np.r_[caps, sent], np.r_[costs, np.full(len(pairs), 100)]
        ref = ortools_flow.SimpleMinCostFlow()
        ref.add_arcs_with_capacity_and_unit_cost(tails, heads, caps, costs)
        ref.set_nodes_supplies(np.arange(n), supply)
        status = ref.solve()
        runs = []
        for hubs in (np.zeros(n, bool), None, np.ones(n, bool), rng.uniform(size=n) < 0.3):
            info = {}
            flows, feasible, pivots, pi = netsimplex.min_cost_flow(tails, heads, caps, costs, supply, duals=True,
                                                                   hubs=hubs, info=info, max_pivots=200_000)
            runs.append((flows, feasible, pivots, pi, info))
        plain = runs[0]
        assert plain[4]["hubs"] == 0
        found += runs[1][4]["hubs"] > 0
        for flows, feasible, pivots, pi, _ in runs[1:]:
            assert feasible == plain[1] and pivots == plain[2], trial
            np.testing.assert_array_equal(flows, plain[0])
            np.testing.assert_array_equal(pi, plain[3])
        assert plain[1] == (status == ref.OPTIMAL), trial
        if plain[1]:
            assert int(plain[0] @ costs) == ref.optimal_cost(), trial
        feasible_count += plain[1]
    assert found >= 30  # the default found hubs on most networks
    with pytest.raises(SolverError, match="hubs has shape"):  # a mask of the wrong length is refused
        netsimplex.min_cost_flow(tails, heads, caps, costs, supply, hubs=np.ones(n + 1, bool))
    assert 20 <= feasible_count < 40  # both kinds are exercised


def v2g_day(seed):
    """A random day (test_flow.random_day) with V2G floors, and by seed storage (lossless or with
    losses), curtailable PV, port groups, negative prices and a tight capacity."""
    rng = np.random.default_rng(seed + 1000)
    station, vehicles, series = random_day(seed, n=30, tight=seed % 2 == 0, negative=seed % 3 == 0, ports=seed % 4 == 1)
    vehicles["v2g_kwh"] = rng.uniform(0, 8, len(vehicles)) * (rng.uniform(size=len(vehicles)) < 0.7)
    eff = (1.0, 0.92)[seed % 2]
    storage = evopt.Storage(60.0, 25.0, charge_efficiency=eff, discharge_efficiency=eff) if seed % 3 != 2 else None
    slots = dict(slots=None, slot_kw=None) if station.ports else {}
    station = dataclasses.replace(station, storage=storage, pv_curtailable=seed % 5 == 0, **slots)
    return station, vehicles, series


@pytest.mark.parametrize("seed", range(12))
def test_v2g_days_are_the_lp_optimum(seed):
    station, vehicles, series = v2g_day(seed)
    kw = dict(policy="offline", resolution="5min", past_end="cut", v2g=True)
    res = evopt.schedule_day(station, vehicles, series, **kw)
    assert res.path.startswith("MCF-V2G")
    assert ("HIGHS (site)" in res.path) == (station.storage is not None or station.pv_curtailable)
    ref = solve_direct(prepare_day(station, vehicles, series, resolution="5min", past_end="cut"), v2g=True,
                       details=True)
    # the same optimum: the most energy, then the least cost (measured: 2e-7 at worst over these days)
    assert abs(res.cost - ref["cost"]) <= 1e-6 * max(1.0, abs(ref["cost"])), (res.cost, ref["cost"])
    assert abs(res.vehicles.delivered_kwh.sum() - ref["delivered_kwh"]) <= 1e-6 * max(1.0, ref["delivered_kwh"])
    lp = evopt.schedule_day(station, vehicles, series, solver="HIGHS", **kw)
    assert abs(res.vehicles.shortfall_kwh.sum() - lp.vehicles.shortfall_kwh.sum()) <= 1e-6 * max(
        1.0, lp.vehicles.shortfall_kwh.sum())
    if seed % 2 == 0:
        assert lp.vehicles.shortfall_kwh.sum() > 1.0  # the lexicographic order is exercised
    # every limit holds exactly: each vehicle's power, the station's capacity, the V2G floors
    day = prepare_day(station, vehicles, series, resolution="5min", past_end="cut")
    v = day.vehicles.set_index("vehicle_id")
    power = res.ev_power[v.index]
    assert (power.abs().to_numpy() <= v.max_kw.to_numpy()).all()
    # the station's total: its flow units are within the capacity; the float sum of the cells may
    # pass it by rounding (measured 4e-15 kW)
    assert (res.power.ev_kw.abs() <= station.capacity_kw * (1 + 1e-12)).all()
    cumulative = power.cumsum().to_numpy() * day.dt_h
    assert (cumulative >= -v.v2g_kwh.to_numpy() - 1e-9).all()
    assert (cumulative <= v.energy_kwh.to_numpy() + 1e-9).all()
    assert (v.v2g_kwh > 0).any() and (power.to_numpy() < -1e-6).any()  # vehicles do discharge


@pytest.mark.parametrize("share", ["default", 0.09])
def test_block_priced_v2g_days_keep_the_band_at_every_step(share, monkeypatch):
    # prices constant over an hour (12 steps) or the whole day: a battery node covers a stretch of one
    # price, which the flow splits where the energy leaves the band inside it (the tight days need
    # it: measured up to 6 rounds). Against the direct LP, which has the band at every step.
    # share 0.09: the merged stations' relaxation may not be split past 9 % of the steps (hourly prices
    # make 8 %), so the tight days fall back to the network itself
    if share != "default":
        monkeypatch.setattr(flow, "MERGE_SHARE", share)
    rounds, relaxations, paths = [], [], set()
    for seed in range(8):
        station, vehicles, series = v2g_day(seed)
        block = 12 if seed < 4 else len(series)
        series["price_per_kwh"] = series["price_per_kwh"].to_numpy()[np.arange(len(series)) // block * block]
        kw = dict(policy="offline", resolution="5min", past_end="cut", v2g=True)
        res = evopt.schedule_day(station, vehicles, series, **kw)
        rounds.append(int(res.solves["rounds"].max()))
        relaxations.append(int(res.solves["relaxations"].max()))
        paths.add(res.solves["start"].iloc[0])
        day = prepare_day(station, vehicles, series, resolution="5min", past_end="cut")
        ref = solve_direct(day, v2g=True, details=True)
        assert abs(res.cost - ref["cost"]) <= 1e-6 * max(1.0, abs(ref["cost"])), (seed, res.cost, ref["cost"])
        assert abs(res.vehicles.delivered_kwh.sum() - ref["delivered_kwh"]) <= 1e-6 * max(1.0, ref["delivered_kwh"])
        v = day.vehicles.set_index("vehicle_id")
        cumulative = res.ev_power[v.index].cumsum().to_numpy() * day.dt_h
        assert (cumulative >= -v.v2g_kwh.to_numpy() - 1e-9).all(), seed
        assert (cumulative <= v.energy_kwh.to_numpy() + 1e-9).all(), seed
    assert max(rounds) > 2 and min(rounds) == 1, rounds  # the splitting is exercised, and not always needed
    if share == "default":
        # the merged stations' relaxation is exact at once on some days; on the tight ones its
        # minimum cut splits merged nodes and it is solved again (measured: up to 10 relaxations a day),
        # and every day ends on it
        assert max(relaxations) > 2 and min(relaxations) == 1, relaxations
        assert paths == {"merged stations"}, paths
    else:
        assert paths == {"merged stations", "given"}, paths


def test_a_split_relaxation_starts_from_the_last_ones_basis(monkeypatch):
    # hourly prices: the merged stations' relaxation is split by its minimum cut and solved again
    # (measured: 10 relaxations in 6 rounds on this day); again from the last one's basis
    # (`_split_start`), which the simplex takes where it is strongly feasible (measured: 2 of 4 here;
    # a tree with two nodes out of balance may not be), to the same optimum as from its artificial start
    station, vehicles, series = v2g_day(0)
    series["price_per_kwh"] = series["price_per_kwh"].to_numpy()[np.arange(len(series)) // 12 * 12]
    kw = dict(policy="offline", resolution="5min", past_end="cut", v2g=True)
    starts, plain = [], netsimplex.min_cost_flow

    def spy(*a, **k):
        k.setdefault("info", {})
        out = plain(*a, **k)
        if k.get("start") is not None:
            starts.append(k["info"]["start"])
        return out

    monkeypatch.setattr(netsimplex, "min_cost_flow", spy)
    warm = evopt.schedule_day(station, vehicles, series, **kw)
    assert warm.solves["relaxations"].max() > 2 and "given" in starts, starts
    monkeypatch.setattr(flow, "_split_start", lambda *a: None)
    cold = evopt.schedule_day(station, vehicles, series, **kw)
    assert abs(warm.cost - cold.cost) <= 1e-9 * abs(cold.cost)
    assert abs(warm.vehicles.delivered_kwh.sum() - cold.vehicles.delivered_kwh.sum()) <= 1e-9
    assert warm.solves["pivots"].sum() < cold.solves["pivots"].sum()


def test_the_crash_start_changes_the_path_not_the_optimum():
    station, vehicles, series = v2g_day(4)
    day = prepare_day(station, vehicles, series, resolution="5min", past_end="cut")
    fleet = EVFleet(day.vehicles.assign(need_kwh=day.vehicles.energy_kwh), v2g=True)
    ctx = engine.Context(day=day, start=0, stop=day.steps)
    lay = fleet.layout(ctx)
    floor, head = flow.v2g_limits(fleet.vehicles, lay)
    got = {}
    for crash in (False, True):
        cells, short, rec = flow.solve_v2g_flow(lay, floor, head, day.price, station.capacity_kw, day.dt_h,
                                                day.steps, crash=crash, merge=False)
        got[crash] = (float(np.bincount(lay["step"], cells, day.steps) @ day.price) * day.dt_h, short.sum(), rec)
    assert got[False][2]["start"] == "artificial" and got[True][2]["start"] == "given"
    assert got[True][2]["pivots"] < got[False][2]["pivots"]
    assert abs(got[True][0] - got[False][0]) <= 1e-9 * abs(got[False][0])
    assert abs(got[True][1] - got[False][1]) <= 1e-9


@pytest.mark.parametrize("policy,seed,w0", [(p, s, w) for p in ("mpc", "thesis") for s in range(3) for w in (36, 96)])
def test_v2g_rolling_windows_are_the_lp_optimum(policy, seed, w0, monkeypatch):
    # a window from a state mid-day (vehicles with energy already, some discharged; MPC's deferred
    # energy, the thesis policy's frozen power): the V2G flow's schedule, put into the window's LP,
    # keeps every constraint and reaches the LP's optimum (energy first, then cost with the tie-breaks)
    made = []

    class Recorded(engine.StationProblem):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            made.append(self)

    pol = MPC(horizon="3h") if policy == "mpc" else get_policy("thesis", horizon="3h", restart="30min")
    monkeypatch.setattr(engine, "StationProblem", Recorded)
    for start in range(w0, w0 + 60, 6):  # the first window from w0 with vehicles to plan (the thesis
        day, state, start, w1 = window_state(seed, start, pol, v2g=True)  # policy plans only new arrivals)
        engine.solve_window(day, state(), pol, start, w1, v2g=True, solver_options={"presolve": "off"})
        if made and hasattr(made[-1].cost, "value"):
            break
    w0, prob = start, made[-1]
    lp_cost, lp_short = float(prob.cost.value), float(prob.shortfall.value)
    fleet = next(b for b in prob.builders if isinstance(b, EVFleet))
    lay = fleet.layout(prob.ctx)
    assert lay["v2g"].any()
    terms = flow.window_terms(pol.builders(day, state(), fleet, w0, w1), prob.ctx, lay)
    floor, head = flow.v2g_limits(fleet.vehicles, lay)
    cells, short, _ = flow.solve_v2g_flow(lay, floor, head, day.price[w0:w1], day.station.capacity_kw, day.dt_h,
                                          w1 - w0, base_kw=pol.base_ev_kw(day, state(), w0, w1),
                                          cell_cost=terms[0], deferred=terms[1])
    fleet.power.value, fleet.shortfall.value = cells, short
    two_way = np.flatnonzero(fleet.v2g_cells)
    for var in prob.ctx.constraints["v2g.cumulative_energy"].variables():
        if var.name() == "ev_cumulative_kwh":
            veh = lay["veh"][two_way]
            cum = np.zeros(len(two_way))
            for i in np.unique(veh):
                at = veh == i
                cum[at] = np.cumsum(cells[two_way][at]) * day.dt_h
            var.value = cum
    for var in prob.ctx.constraints["v2g.discharge_part"].variables():
        if var.name() == "v2g_discharge_kw":
            var.value = np.maximum(-cells[two_way], 0.0)
    put_deferred(prob, pol, day, state(), fleet, lay, cells, short, w0, w1)
    for name, con in prob.ctx.constraints.items():
        assert np.max(con.violation(), initial=0.0) <= 1e-6, name
    assert short.sum() == pytest.approx(lp_short, abs=1e-5)
    assert float(prob.cost.value) == pytest.approx(lp_cost, rel=1e-6, abs=1e-6)


def test_days_the_flow_cannot_take_go_to_the_lp():
    station, vehicles, series = v2g_day(3)
    kw = dict(policy="offline", resolution="5min", past_end="cut", v2g=True)
    for changed, why in ((dict(grid_import_kw=80.0), "grid limits"), (dict(export_price_per_kwh=-0.2), "export price")):
        day = dataclasses.replace(station, **changed)
        assert evopt.schedule_day(day, vehicles, series, **kw).path == "HIGHS"
        with pytest.raises(evopt.InputError, match=why):
            evopt.schedule_day(day, vehicles, series, solver="MCF", **kw)
    labelled = vehicles.assign(label=np.arange(len(vehicles)) % 4 == 0,
                               deadline=vehicles.arrival + (vehicles.departure - vehicles.arrival) / 2)
    assert evopt.schedule_day(station, labelled, series, **kw).path == "HIGHS"
    # a label without a deadline before departure binds nothing: still the flow
    assert evopt.schedule_day(station, vehicles.assign(label=True), series, **kw).path.startswith("MCF-V2G")
