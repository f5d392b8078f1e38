"""The offline day as a minimum-cost flow (evopt.station.flow) against the LP: the same optimum.

The flow is what schedule_day uses for a plain offline day (no storage, V2G, deadlines, grid
limits): every case here is solved both ways, and the flow's cost, energies and statuses must be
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
from evopt.station.model import prepare_day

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
                                            dict(seed=14, resolution_min=15, ports=True, tight=True)]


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
    assert abs(a.delivered_kwh.sum() - b.delivered_kwh.sum()) <= 1e-5 * max(1.0, b.delivered_kwh.sum())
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


def test_days_that_are_not_transportation_problems_use_the_lp():
    station, vehicles, series = random_day(3, n=20)
    with_storage = evopt.Station(slots=20, slot_kw=11.0, capacity_kw=40.0, storage=evopt.Storage(50.0, 20.0))
    assert "MCF" not in set(evopt.schedule_day(with_storage, vehicles, series, policy="offline").solves.solver)
    assert "MCF" not in set(evopt.schedule_day(station, vehicles, series, policy="offline", v2g=True).solves.solver)
    assert "MCF" not in set(evopt.schedule_day(station, vehicles, series, policy="mpc", progress=False).solves.solver)
    with pytest.raises(evopt.InputError, match="storage"):
        evopt.schedule_day(with_storage, vehicles, series, policy="offline", solver="MCF")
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
