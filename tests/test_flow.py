"""The offline day as a minimum-cost flow (evopt.station.flow) against the LP: the same optimum.

The flow is what schedule_day uses for a plain offline day (tests/test_v2g_flow.py has the V2G
and storage days): every case here is solved both ways, and the flow's cost, energies and statuses must be
the LP's (HiGHS on the cvxpy model, itself held to an independent scipy formulation in
test_schedule), including partial first and last steps, infeasible demands, negative prices and
port groups. A second reference, tests/direct_lp.py, is checked on one day directly.
"""

import numpy as np
import pandas as pd
import pytest

import evopt
from evopt.fleet import synthetic_station_day
from evopt.station import flow
from evopt.station import schedule as engine
from evopt.station.builders import DeferredEnergy, EVFleet
from evopt.station.model import prepare_day
from evopt.station.policies import MPC, get_policy

pytestmark = pytest.mark.skipif(not flow.available(), reason="OR-tools (a core dependency) is not installed")


def random_day(seed, n=60, resolution_min=5, tight=False, negative=False, ports=False):
    rng = np.random.default_rng(seed)
    t0 = pd.Timestamp("2025-03-03 06:00")
    idx = pd.date_range(t0, periods=16 * 60 // resolution_min, freq=f"{resolution_min}min")
    price = rng.uniform(-0.1 if negative else 0.05, 0.4, len(idx))
    series = pd.DataFrame({"price_per_kwh": price, "load_kw": rng.uniform(5, 40, len(idx)),
                           "pv_kw": rng.uniform(0, 20, len(idx))}, index=idx)
    arrive = t0 + pd.to_timedelta(rng.integers(0, 14 * 60, n), "min")  # minutes on a coarser grid
    stay = pd.to_timedelta(rng.integers(10, 240, n), "min")
    vehicles = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(n)], "arrival": arrive,
                             "departure": np.minimum(arrive + stay, idx[-1] + pd.Timedelta(f"{resolution_min}min")),
                             "energy_kwh": rng.uniform(1, 30, n), "max_kw": rng.choice([3.7, 7.4, 11.0], n)})
    cap = (0.1 if tight else 0.3) * n * 7.0
    if ports:
        vehicles["port"] = rng.choice(["l2", "dc"], n, p=[0.8, 0.2])
        station = evopt.Station(ports=[evopt.PortGroup("l2", n, 7.4), evopt.PortGroup("dc", 4, 50.0)], capacity_kw=cap)
    else:
        station = evopt.Station(slots=n, slot_kw=11.0, capacity_kw=cap)
    return station, vehicles, series


CASES = [dict(seed=s) for s in range(4)] + [dict(seed=10, tight=True), dict(seed=11, tight=True, negative=True),
                                            dict(seed=12, ports=True), dict(seed=13, resolution_min=1, tight=True),
                                            dict(seed=14, resolution_min=15, ports=True, tight=True),
                                            dict(seed=31, resolution_min=1, tight=True, n=400),
                                            dict(seed=33, resolution_min=1, tight=True, n=800, ports=True)]


@pytest.mark.parametrize("case", CASES, ids=[str(c) for c in CASES])
def test_the_flow_is_the_lp_optimum(case):
    station, vehicles, series = random_day(**case)
    res = case.get("resolution_min", 5)
    kw = dict(policy="offline", resolution=f"{res}min", past_end="cut")
    mcf = evopt.schedule_day(station, vehicles, series, **kw)
    lp = evopt.schedule_day(station, vehicles, series, solver="HIGHS", **kw)
    assert list(mcf.solves.solver) == ["MCF"] and "MCF" not in set(lp.solves.solver)
    assert abs(mcf.cost - lp.cost) <= 1e-6 * max(1.0, abs(lp.cost)), (mcf.cost, lp.cost)
    a, b = mcf.vehicles.set_index("vehicle_id"), lp.vehicles.set_index("vehicle_id")
    # the total energy is the same optimum; which vehicles go short when not all can be served is
    # not unique (both are optima of the same order), so per vehicle only when every one is served
    # to 1e-7 relative, the flow's unit (before the floors' leftovers were given back: 1.9e-7 on
    # the 400-vehicle one-minute day)
    assert abs(a.delivered_kwh.sum() - b.delivered_kwh.sum()) <= 1e-7 * max(1.0, b.delivered_kwh.sum())
    assert (a.status == "rejected").equals(b.status == "rejected")
    if b.shortfall_kwh.sum() < 1e-6:
        np.testing.assert_allclose(a.delivered_kwh, b.delivered_kwh, atol=1e-5)
        assert (a.status == b.status).all()
    # the flow's schedule keeps every limit
    assert mcf.power.ev_kw.max() <= station.capacity_kw * (1 + 1e-6)
    limit = pd.Series(np.minimum(vehicles.max_kw.to_numpy(), 50.0 if case.get("ports") else 11.0),
                      index=vehicles.vehicle_id)
    assert (mcf.ev_power.max() <= limit.reindex(mcf.ev_power.columns) * (1 + 1e-6) + 1e-9).all()
    if case.get("tight"):
        assert b.shortfall_kwh.sum() > 1.0  # the lexicographic order is exercised


def test_the_flow_against_an_independent_formulation():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from direct_lp import solve_direct

    sd = synthetic_station_day("indep", 150, seed=9)
    res = evopt.schedule_day(sd.station, sd.vehicles, sd.series, policy="offline")
    ref = solve_direct(prepare_day(sd.station, sd.vehicles, sd.series), v2g=False, details=True)
    assert list(res.solves.solver) == ["MCF"]
    assert abs(res.costs["ev"] - ref["ev_cost"]) <= 1e-6 * ref["ev_cost"]
    assert abs(res.vehicles.delivered_kwh.sum() - ref["delivered_kwh"]) <= 1e-6 * ref["delivered_kwh"]


def test_which_days_take_the_flow_and_which_the_lp():
    station, vehicles, series = random_day(3, n=20)
    with_storage = evopt.Station(slots=20, slot_kw=11.0, capacity_kw=40.0, storage=evopt.Storage(50.0, 20.0))
    limited = evopt.Station(slots=20, slot_kw=11.0, capacity_kw=40.0, grid_import_kw=60.0)
    # storage stands apart from the vehicles (its own LP); V2G is the network simplex's
    res = evopt.schedule_day(with_storage, vehicles, series, policy="offline")
    assert res.path == "MCF + HIGHS (site)"
    assert evopt.schedule_day(station, vehicles, series, policy="offline", v2g=True).path == "MCF-V2G"
    # a grid limit joins them: the LP
    assert evopt.schedule_day(limited, vehicles, series, policy="offline").path == "HIGHS"
    # a rolling window is a flow too (test_rolling_windows_are_the_lp_optimum); one whose builders have
    # no flow form is not
    assert set(evopt.schedule_day(station, vehicles, series, policy="mpc", progress=False).solves.solver) == {"MCF"}
    exact = MPC(horizon="3h", segments=3)
    exact_builders = exact.builders
    exact.builders = lambda *a: [DeferredEnergy(b.fleet, b.capacity_kw, segments=3, linear=False)
                                 if isinstance(b, DeferredEnergy) else b for b in exact_builders(*a)]
    assert "HIGHS" in set(evopt.schedule_day(station, vehicles, series, policy=exact, progress=False).solves.solver)
    with pytest.raises(evopt.InputError, match="grid limits"):
        evopt.schedule_day(limited, vehicles, series, policy="offline", solver="MCF")
    res = evopt.schedule_day(station, vehicles, series, policy="offline")
    assert res.power.capacity_shadow_per_kwh.isna().all()  # no duals from the flow


def test_the_flow_never_exceeds_a_vehicles_power_or_the_stations_capacity():
    # issue 20's defect: one vehicle at 7 kW for 6 h asking exactly 42 kWh peaked at 7.000002 kW (cells
    # rounded up, then scaled up to the need); limits are hard, the last 1e-7 kWh of a need is not
    t0 = pd.Timestamp("2025-03-03 08:00")
    idx = pd.date_range(t0, periods=8 * 60, freq="1min")
    series = pd.DataFrame({"price_per_kwh": np.linspace(0.1, 0.3, len(idx)), "load_kw": 0.0, "pv_kw": 0.0}, index=idx)
    vehicles = pd.DataFrame({"vehicle_id": ["ev0"], "arrival": [t0 + pd.Timedelta("30min")],
                             "departure": [t0 + pd.Timedelta("390min")], "energy_kwh": [42.0], "max_kw": [7.0]})
    res = evopt.schedule_day(evopt.Station(slots=1, slot_kw=7.0, capacity_kw=50.0), vehicles, series,
                             policy="offline", resolution="1min")
    assert list(res.solves.solver) == ["MCF"]
    assert res.power_long().power_kw.max() <= 7.0
    assert res.vehicles.delivered_kwh.iloc[0] == pytest.approx(42.0, rel=1e-7)
    for case in CASES:
        station, vehicles, series = random_day(**case)
        day = evopt.schedule_day(station, vehicles, series, policy="offline",
                                 resolution=f"{case.get('resolution_min', 5)}min", past_end="cut")
        long = day.power_long().merge(vehicles[["vehicle_id", "max_kw"]], on="vehicle_id")
        assert (long.power_kw <= np.minimum(long.max_kw, 11.0) * (1 + 1e-12)).all(), case
        assert (day.power.ev_kw <= station.capacity_kw * (1 + 1e-12)).all(), case


def window_state(seed, w0, pol, tight=True, n=60, res=5, carried=False, long=False, v2g=False):
    """A random day and the policy's state at step ``w0`` after its earlier windows (solved as flows and
    committed, so that vehicles have had energy and, for the thesis policy, frozen power); with ``v2g``,
    vehicles may discharge up to 6 kWh below their arrival energy."""
    import copy

    station, vehicles, series = random_day(seed, n=n, tight=tight, resolution_min=res)
    if long:
        # long stays and a big need: what vehicles defer past the window outgrows what the station can
        # still deliver by their departures (DeferredEnergy's bound binds)
        vehicles["departure"] = np.minimum(vehicles.arrival + pd.Timedelta("9h"), series.index[-1])
        vehicles["energy_kwh"] *= 2.0
    if carried:
        # some stay past the day's end: what they can get after it is not owed inside the day
        vehicles.loc[vehicles.index[::7], "departure"] = series.index[-1] + pd.Timedelta("3h")
    if v2g:
        vehicles["v2g_kwh"] = np.random.default_rng(seed).uniform(0, 6, len(vehicles))
    day = prepare_day(station, vehicles, series, resolution=f"{res}min", past_end="carry" if carried else "cut")
    v = day.vehicles
    day.vehicles = v.assign(v2g=v2g, need_kwh=v["energy_kwh"].to_numpy(float), delivered_kwh=0.0)
    nv, T = len(v), day.steps
    state = engine.State(ev=np.zeros((nv, T)), scheduled=np.zeros(nv, bool),
                         considered_from=v["first_step"].to_numpy(int).copy(),
                         active=(v["status"] != "rejected").to_numpy(), v2g=v2g)
    H = pol.horizon_steps(day)
    restarts = [int(r) for r in pol.restarts(day)]
    w0 = min(r for r in restarts if r >= w0)  # a window the policy solves
    starts = [r for r in restarts if r < w0] + [w0]
    for a, b in zip(starts[:-1], starts[1:]):
        win = engine.solve_window(day, state, pol, a, min(a + H, T), use_flow=True, v2g=v2g)
        pol.commit(day, state, win.rows, win.ev, a, min(a + H, T), b)
    return day, (lambda: copy.deepcopy(state)), w0, min(w0 + H, T)


def put_deferred(prob, pol, day, state, fleet, lay, cells, short, w0, w1):
    """Put a flow's cumulative deferred energy by departure into the window LP's variable, checking it
    against its bound (the capacity left by then) within the flow's unit; returns (deferred, bound),
    or None if the window has no such bound."""
    deliverable = prob.ctx.constraints.get("deferred.deliverable")
    if deliverable is None:
        return None
    cum = next(x for x in deliverable.variables() if x.name() == "deferred_cumulative_kwh")
    energy = np.bincount(lay["veh"], weights=cells * day.dt_h, minlength=len(lay["need"]))
    d = next(b for b in pol.builders(day, state, fleet, w0, w1) if isinstance(b, DeferredEnergy))
    t = d.terms(prob.ctx, fleet.vehicles, lay["need"], lay["leaves_inside"])
    deferred = np.cumsum((lay["need"] - energy - short)[t["out"][t["order"]]])
    assert (deferred <= t["room"] + 1e-6).all() and (deferred >= -1e-6).all()
    cum.value = np.clip(deferred, 0.0, t["room"])
    return deferred, t["room"]


ROLLING = [(p, s, w0, h, c, False) for p in ("mpc", "thesis") for s in range(3)
           for w0, h in ((24, "3h"), (100, "3h"), (150, "3h"), (40, "20h")) for c in (False, True)]
ROLLING += [("mpc", s, w0, "3h", False, True) for s, w0 in ((0, 120), (1, 120), (2, 120), (1, 60), (2, 60))]


@pytest.mark.parametrize("policy,seed,w0,horizon,carried,long", ROLLING)
def test_rolling_windows_are_the_lp_optimum(policy, seed, w0, horizon, carried, long, monkeypatch):
    # a rolling window from a state mid-day (MPC: the early-charging tie-break, deferred energy priced and
    # bounded by the capacity after the window; the thesis policy: earlier windows' power frozen) solved
    # as a flow and by the lexicographic LP of its builders: the flow's schedule, put into the LP,
    # keeps every constraint and reaches the LP's optimum (energy served first, then cost)
    made = []

    class Recorded(engine.StationProblem):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            made.append(self)

    pol = MPC(horizon=horizon) if policy == "mpc" else get_policy("thesis", horizon=horizon, restart="30min")
    day, state, w0, w1 = window_state(seed, w0, pol, carried=carried, long=long)
    monkeypatch.setattr(engine, "StationProblem", Recorded)
    engine.solve_window(day, state(), pol, w0, w1, solver_options={"presolve": "off"})
    prob = made[-1]
    lp_cost, lp_short = float(prob.cost.value), float(prob.shortfall.value)
    assert len(made) == 1 and prob.solves  # a window with vehicles to plan
    fleet = next(b for b in prob.builders if isinstance(b, EVFleet))
    lay = fleet.layout(prob.ctx)
    terms = flow.window_terms(pol.builders(day, state(), fleet, w0, w1), prob.ctx, lay)
    assert terms is not None
    base = pol.base_ev_kw(day, state(), w0, w1)
    cap = day.station.capacity_kw - (0.0 if base is None else base)
    cells, short, _ = flow.solve_flow(lay, day.price[w0:w1], cap, day.dt_h, w1 - w0,
                                      cell_cost=terms[0], deferred=terms[1])
    fleet.power.value, fleet.shortfall.value = cells, short
    deferred = put_deferred(prob, pol, day, state(), fleet, lay, cells, short, w0, w1)
    if long:
        assert deferred is not None and np.isclose(deferred[0], deferred[1], atol=1e-6).any()  # the bound binds
    for name, con in prob.ctx.constraints.items():
        assert np.max(con.violation(), initial=0.0) <= 1e-6, name
    assert short.sum() == pytest.approx(lp_short, abs=1e-5)
    assert float(prob.cost.value) == pytest.approx(lp_cost, rel=1e-6, abs=1e-6)
