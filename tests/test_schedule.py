"""Station schedules (issue 5): the LP against an independent formulation, invariants, policies."""

import numpy as np
import pandas as pd
import pytest

import evopt
from evopt.station.schedule import schedule_day, uncontrolled_day
from evopt.station.model import Station, Storage, prepare_day

from direct_lp import solve_direct

T0 = pd.Timestamp("2025-01-31 09:00")


def random_instance(seed, *, steps=60, n=12, storage=True, lossy=False, negative=False, export=False,
                    curtail=False, tight=False):
    rng = np.random.default_rng(seed)
    idx = pd.date_range(T0, periods=steps // 5, freq="5min")  # 5-minute prices on a 1-minute grid
    price = rng.uniform(0.02, 0.30, len(idx))
    if negative:
        price[rng.random(len(idx)) < 0.3] *= -1
    series = pd.DataFrame({"price_per_kwh": price, "load_kw": rng.uniform(10, 40, len(idx)),
                           "pv_kw": rng.uniform(0, 60, len(idx))}, index=idx)
    arrival = T0 + pd.to_timedelta(rng.integers(0, steps - 10, n), "min")
    departure = arrival + pd.to_timedelta(rng.integers(5, 50, n), "min")
    departure = departure.where(departure <= T0 + pd.Timedelta(minutes=steps), T0 + pd.Timedelta(minutes=steps))
    demand = rng.uniform(0.2, 6.0 if tight else 3.0, n)
    vehicles = pd.DataFrame({"vehicle_id": [f"ev{i}" for i in range(n)], "arrival": arrival, "departure": departure,
                             "energy_kwh": demand, "v2g_kwh": rng.choice([0.0, 1.0], n),
                             "label": rng.random(n) < 0.3})
    # a labelled driver wants the energy half-way through the stay
    vehicles["deadline"] = (vehicles.arrival + (vehicles.departure - vehicles.arrival) / 2).dt.floor("min").where(
        vehicles.label, pd.NaT)
    st = Storage(40.0, 15.0, charge_efficiency=0.95 if lossy else 1.0,
                 discharge_efficiency=0.95 if lossy else 1.0) if storage else None
    station = Station(slots=10, slot_kw=7.0, capacity_kw=25.0 if tight else 50.0, storage=st,
                      export_price_per_kwh=float(min(price.min(), 0.0) - 0.01) if export else None,
                      pv_curtailable=curtail, grid_export_kw=30.0 if export else None)
    return station, vehicles, series


CASES = [dict(seed=s, v2g=bool(s % 2), storage=s % 3 != 0, lossy=s % 4 == 1, negative=s % 5 in (0, 3),
              export=s % 6 == 2, curtail=s % 7 == 3, tight=s % 4 == 3) for s in range(20)]


@pytest.mark.parametrize("case", CASES, ids=[f"seed{c['seed']}{'-v2g' if c['v2g'] else ''}" for c in CASES])
def test_single_lp_equals_an_independent_formulation(case):
    case = dict(case)
    v2g = case.pop("v2g")
    station, vehicles, series = random_instance(**case, steps=60)
    res = schedule_day(station, vehicles, series, policy="single", v2g=v2g, end=T0 + pd.Timedelta("60min"))
    day = prepare_day(station, vehicles, series, end=T0 + pd.Timedelta("60min"))
    ref_cost, ref_short = solve_direct(day, v2g)
    # the first phase: kWh short at departure plus 1 % of the kWh late at deadlines
    ours = res.vehicles.shortfall_kwh.sum() + 0.01 * res.vehicles.late_kwh.sum()
    assert ours == pytest.approx(ref_short, rel=1e-6, abs=1e-6)
    assert res.cost == pytest.approx(ref_cost, rel=1e-6, abs=1e-6)
    check_invariants(res, station, day, v2g)


def check_invariants(res, station, day, v2g, tol=1e-6):
    v = res.vehicles
    ev = res.ev_power.to_numpy()
    dt = day.dt_h
    # every vehicle in comes out; delivered + shortfall = demand
    assert len(v) == len(day.vehicles)
    np.testing.assert_allclose(v.delivered_kwh + v.shortfall_kwh, v.energy_kwh, atol=1e-6)
    assert set(v.status) <= {"served", "partly served", "rejected"}
    assert (v.reason[v.status != "served"] != "").all()
    # slot limits and presence windows
    dv = day.vehicles
    steps = np.arange(day.steps)
    present = (steps[None, :] >= dv.first_step.to_numpy()[:, None]) & (steps[None, :] < dv.end_step.to_numpy()[:, None])
    assert np.all(np.abs(ev[~present.T]) <= tol)
    assert ev.max(initial=0) <= station.slot_kw + tol
    assert ev.min(initial=0) >= (-station.slot_kw - tol if v2g else -tol)
    # station limit
    total = ev.sum(axis=1)
    assert np.all(np.abs(total) <= station.capacity_kw + tol)
    # storage bounds and dynamics
    if station.storage is not None and res.policy != "uncontrolled":
        s = station.storage
        e = res.power.ess_energy_kwh.to_numpy()
        assert e.min() >= s.min_kwh - tol and e.max() <= s.max_kwh + tol
        assert np.all(np.abs(res.power.ess_kw) <= s.power_kw + tol)
        if s.lossless:
            np.testing.assert_allclose(np.diff(np.r_[s.initial_kwh, e]), res.power.ess_kw * dt, atol=1e-6)
        assert e[-1] >= s.final_kwh - tol
    # V2G floors: never below the allowed discharge
    if v2g:
        cum = np.cumsum(ev, axis=0) * dt
        floor = -dv.v2g_kwh.to_numpy()
        assert np.all(cum >= floor[None, :] - 1e-6)
    # cost = itemised sum = price x net
    assert res.cost == pytest.approx(res.costs.sum(), rel=1e-12)
    p = res.power
    net_cost = float((p.price_per_kwh * p.net_kw).sum() * dt)
    extra = res.costs.get("export_adjustment", 0.0)
    assert res.cost == pytest.approx(net_cost + extra, rel=1e-9, abs=1e-9)


@pytest.fixture(scope="module")
def rolling_case():
    station, vehicles, series = random_instance(5, steps=120, n=25)
    offline = schedule_day(station, vehicles, series, policy="single")
    return station, vehicles, series, offline


@pytest.mark.parametrize("policy", ["mpc", "thesis"])
def test_rolling_policies_keep_the_invariants_and_order(policy, rolling_case):
    station, vehicles, series, offline = rolling_case
    day = prepare_day(station, vehicles, series)
    res = schedule_day(station, vehicles, series, policy=policy, horizon="40min", restart="10min")
    check_invariants(res, station, day, False)
    check_invariants(offline, station, day, False)
    # the lexicographic order: no online policy delivers more than the offline optimum, and one that
    # delivers as much costs at least as much (the instance is one where the rolling policy falls short)
    got, best = res.summary["energy_delivered_kwh"], offline.summary["energy_delivered_kwh"]
    assert got <= best + 1e-6
    assert got < best - 1e-3 or res.cost >= offline.cost - 1e-9
    # and the offline optimum is the independent LP's (tests/direct_lp.py: the same energy)
    ref = solve_direct(day, v2g=False, details=True)
    assert best == pytest.approx(ref["delivered_kwh"], abs=1e-6)


def test_offline_optimum_bounds_the_online_policies():
    # every vehicle servable: the offline LP is the cheapest, MPC and thesis can only cost more
    station, vehicles, series = random_instance(11, steps=120, n=20)
    station = Station(slots=30, slot_kw=7.0, capacity_kw=50.0, storage=station.storage)
    vehicles = vehicles.assign(energy_kwh=0.5, departure=vehicles.arrival + pd.Timedelta("45min")).drop(columns="deadline")
    vehicles = vehicles[vehicles.arrival < T0 + pd.Timedelta("60min")]  # every one sees a restart in time
    costs = {}
    for policy in ("single", "mpc", "thesis"):
        res = schedule_day(station, vehicles, series, policy=policy, horizon="60min", restart="15min")
        assert (res.vehicles.status == "served").all(), policy
        costs[policy] = res.cost
    assert costs["single"] <= costs["mpc"] + 1e-9 and costs["single"] <= costs["thesis"] + 1e-9
    base = uncontrolled_day(station, vehicles, series)
    assert (base.vehicles.status == "served").all()
    assert costs["single"] <= base.cost + 1e-9


def small_day():
    idx = pd.date_range(T0, periods=6, freq="10min")
    series = pd.DataFrame({"price_per_kwh": [0.3, 0.1, 0.2, 0.05, 0.4, 0.2], "load_kw": 0.0, "pv_kw": 0.0}, index=idx)
    vehicles = pd.DataFrame({"vehicle_id": ["a", "b"], "arrival": [T0, T0 + pd.Timedelta("20min")],
                             "departure": [T0 + pd.Timedelta("40min"), T0 + pd.Timedelta("60min")],
                             "energy_kwh": [1.0, 2.0]})
    return Station(slots=2, slot_kw=6.0), vehicles, series


def test_hand_worked_two_vehicles():
    # a: 09:00-09:40, 1 kWh at <= 6 kW (1 kWh per 10 min): its cheapest 10 min is 09:30 (0.05) -> 0.05 $
    # b: 09:20-10:00, 2 kWh: 09:30 (0.05) gives 1 kWh, the next cheapest is 0.2 (09:20 or 09:50) -> 0.25 $
    # (each has its own 6 kW slot; the station allows 12 kW)
    station, vehicles, series = small_day()
    res = schedule_day(station, vehicles, series, policy="single")
    assert res.cost == pytest.approx(0.30, abs=1e-9)
    assert res.ev_power.loc[T0 + pd.Timedelta("35min"), "a"] == pytest.approx(6.0, abs=1e-9)
    assert (res.vehicles.status == "served").all()


def test_infeasible_demand_is_served_as_far_as_it_can_be_and_reported():
    station, vehicles, series = small_day()
    vehicles.loc[0, "energy_kwh"] = 10.0  # 40 min x 6 kW = 4 kWh at most
    res = schedule_day(station, vehicles, series, policy="single")
    a = res.vehicles.set_index("vehicle_id").loc["a"]
    assert a.status == "partly served" and a.delivered_kwh == pytest.approx(4.0, abs=1e-6)
    assert a.shortfall_kwh == pytest.approx(6.0, abs=1e-6) and "dwell x power" in a.reason
    # and b is still served at its own minimum cost
    assert res.vehicles.set_index("vehicle_id").loc["b", "status"] == "served"
    assert res.costs["ev"] == pytest.approx(0.3 + 0.1 + 0.2 + 0.05 + 0.25, abs=1e-6)


def test_capacity_shortfall_is_lexicographic():
    # capacity 6 kW for both: 09:20-09:40 is shared; max service first, then least cost
    station, vehicles, series = small_day()
    station = Station(slots=2, slot_kw=6.0, capacity_kw=6.0)
    vehicles.loc[:, "energy_kwh"] = [4.0, 4.0]  # 8 kWh asked, 6 steps x 1 kWh = 6 kWh possible
    res = schedule_day(station, vehicles, series, policy="single")
    assert res.vehicles.delivered_kwh.sum() == pytest.approx(6.0, abs=1e-6)
    assert res.cost == pytest.approx(0.3 + 0.1 + 0.2 + 0.05 + 0.4 + 0.2, abs=1e-6)  # every step used once
    assert all(r.startswith("station capacity (6 kW) full") for r in res.vehicles.reason[res.vehicles.status != "served"])


def test_a_failed_solve_falls_back_and_says_so():
    # HiGHS refuses an unknown option with a ValueError (not a cvxpy SolverError): a failed try
    station, vehicles, series = small_day()
    res = schedule_day(station, vehicles, series, policy="single", solver_options={"no_such_option": 1})
    assert res.cost == pytest.approx(0.30, abs=1e-7)
    assert res.solves.solver.iloc[-1] == "CLARABEL"
    assert "HIGHS: ValueError" in res.solves.fallback_from.iloc[-1]


def test_a_time_limit_holds_for_the_whole_solve_fallback_included():
    station, vehicles, series = small_day()
    with pytest.raises(evopt.SolverError, match="time limit of 1e-09 s is spent"):
        schedule_day(station, vehicles, series, policy="single", solver_options={"time_limit": 1e-9})


@pytest.mark.parametrize("change, message", [
    (lambda v, s: v.assign(vehicle_id=["a", "a"]), "duplicate vehicle_id 'a'"),
    (lambda v, s: v.assign(departure=v.arrival), "departure .* is not after arrival .* for vehicle 'a'"),
    (lambda v, s: v.assign(energy_kwh=[1.0, -2.0]), "energy_kwh of vehicle 'b' is -2.0"),
    (lambda v, s: v.assign(energy_kwh=[np.nan, 2.0]), "energy_kwh of vehicle 'a' is nan"),
    (lambda v, s: v.assign(arrival=[T0 - pd.Timedelta("1h"), T0]), "arrival .* of vehicle 'a' is before the start of the day.*before_start='carry'"),
    (lambda v, s: v.drop(columns="energy_kwh"), r"missing columns \['energy_kwh'\]"),
])
def test_bad_vehicles_are_named(change, message):
    station, vehicles, series = small_day()
    with pytest.raises(evopt.InputError, match=message):
        schedule_day(station, change(vehicles, series), series)


def test_bad_series_and_station_are_named():
    station, vehicles, series = small_day()
    bad = series.copy()
    bad.iloc[2, 0] = np.nan
    with pytest.raises(evopt.InputError, match="'price_per_kwh' is NaN .* 09:20"):
        schedule_day(station, vehicles, bad)
    with pytest.raises(evopt.InputError, match="gap of 0 days 00:30:00 between 2025-01-31 09:10:00"):
        schedule_day(station, vehicles, series.drop(series.index[2:4]))
    with pytest.raises(evopt.InputError, match=r"missing columns \['pv_kw'\]"):
        schedule_day(station, vehicles, series.drop(columns="pv_kw"))
    with pytest.raises(evopt.InputError, match="energy bounds contradict"):
        Storage(100.0, 10.0, min_kwh=60.0, max_kwh=50.0)
    with pytest.raises(evopt.InputError, match="initial_kwh = 95 is outside"):
        Storage(100.0, 10.0, initial_kwh=95.0)
    with pytest.raises(evopt.InputError, match="policy must be one of"):
        schedule_day(station, vehicles, series, policy="greedy")


def test_no_vehicle_is_dropped_when_slots_run_out():
    station, vehicles, series = small_day()
    station = Station(slots=1, slot_kw=6.0)
    vehicles.loc[1, "arrival"] = T0 + pd.Timedelta("10min")  # arrives while a holds the only slot
    res = schedule_day(station, vehicles, series, policy="single")
    b = res.vehicles.set_index("vehicle_id").loc["b"]
    assert b.status == "rejected" and "no free slot" in b.reason and b.shortfall_kwh == 2.0
    assert len(res.vehicles) == 2


def test_a_labelled_deadline_moves_the_charging_earlier():
    # b stays 09:20-10:00; cheapest blocks 09:30 (0.05) then 09:50 (0.2). With its 2 kWh due by 09:40
    # (label + deadline) it must take 09:20 (0.2) and 09:30 (0.05): same cost here, so make 09:50 cheaper
    station, vehicles, series = small_day()
    series.iloc[5, 0] = 0.01
    free = schedule_day(station, vehicles, series, policy="single")
    labelled = vehicles.assign(label=[False, True], deadline=[pd.NaT, T0 + pd.Timedelta("40min")])
    due = schedule_day(station, labelled, series, policy="single")
    # free: b = 1 kWh at 0.01 (09:50) + 1 kWh at 0.05 (09:30); due: 0.05 + 0.2 (09:20)
    assert free.cost == pytest.approx(0.05 + 0.01 + 0.05, abs=1e-9)
    assert due.cost == pytest.approx(0.05 + 0.05 + 0.2, abs=1e-9)
    late = due.ev_power.loc[T0 + pd.Timedelta("40min"):, "b"]
    assert np.all(np.abs(late) <= 1e-9)
    with pytest.raises(evopt.InputError, match="deadline .* of vehicle 'b' is not within"):
        schedule_day(station, labelled.assign(deadline=[pd.NaT, T0 + pd.Timedelta("2h")]), series)


def test_clarabel_gives_the_same_optimum():
    station, vehicles, series = random_instance(3, steps=60, storage=True)
    a = schedule_day(station, vehicles, series, policy="single", v2g=True)
    b = schedule_day(station, vehicles, series, policy="single", v2g=True, solver="CLARABEL")
    assert b.solves.solver.iloc[0] == "CLARABEL"
    assert b.cost == pytest.approx(a.cost, rel=1e-6, abs=1e-6)


def test_the_capacity_shadow_price_is_the_displacement_cost():
    # capacity 6 kW: a and b both want 09:30 (0.05 $/kWh). b keeps it (its next option costs 0.2),
    # a moves to 09:10 (0.1): one kWh more capacity at 09:30 would save 0.1 - 0.05 = 0.05 $
    station, vehicles, series = small_day()
    station = Station(slots=2, slot_kw=6.0, capacity_kw=6.0)
    res = schedule_day(station, vehicles, series, policy="single", solver="HIGHS")  # the LP's duals
    assert res.cost == pytest.approx(0.1 + 0.05 + 0.2, abs=1e-9)
    # the flow (the default for this plain day) finds the same schedule's cost, without duals
    assert schedule_day(station, vehicles, series, policy="single").cost == pytest.approx(res.cost, abs=1e-6)
    shadow = res.power.capacity_shadow_per_kwh
    at = (shadow.index >= T0 + pd.Timedelta("30min")) & (shadow.index < T0 + pd.Timedelta("40min"))
    np.testing.assert_allclose(shadow[at], 0.05, atol=1e-9)
    # 09:10 is full too (a at its 6 kW slot limit), but more capacity there would buy nothing
    np.testing.assert_allclose(shadow[~at], 0.0, atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_one_absurd_demand_leaves_the_others_as_they_were(seed):
    # random fleets, the capacity binding on half of them: a vehicle asking 1e8 kWh (a unit slip) is
    # rejected with its reason, and every other vehicle gets what it gets without it
    station, vehicles, series = random_instance(seed, tight=seed % 2 == 1)
    absurd = vehicles.iloc[[0]].assign(vehicle_id="absurd", energy_kwh=1e8, label=False, deadline=pd.NaT)
    without = schedule_day(station, vehicles, series, policy="single").vehicles.set_index("vehicle_id")
    res = schedule_day(station, pd.concat([vehicles, absurd], ignore_index=True), series, policy="single")
    out = res.vehicles.set_index("vehicle_id")
    assert out.loc["absurd", "status"] == "rejected" and "more than any EV battery" in out.loc["absurd", "reason"]
    np.testing.assert_allclose(out.delivered_kwh.drop("absurd"), without.delivered_kwh, atol=1e-6)
    assert res.cost == pytest.approx(schedule_day(station, vehicles, series, policy="single").cost, abs=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_demand_beyond_dwell_x_power_is_short_outside_the_lp(seed):
    # plausible but undeliverable (900 kWh at a 7 kW slot for under an hour): the vehicle gets its full
    # dwell x power, its shortfall is the rest with the true reason, the others are as without it
    station, vehicles, series = random_instance(seed)
    station = Station(slots=20, slot_kw=7.0, storage=station.storage)  # capacity not binding
    big = vehicles.iloc[[0]].assign(vehicle_id="big", energy_kwh=900.0, label=False, deadline=pd.NaT)
    without = schedule_day(station, vehicles, series, policy="single").vehicles.set_index("vehicle_id")
    out = schedule_day(station, pd.concat([vehicles, big], ignore_index=True), series,
                       policy="single").vehicles.set_index("vehicle_id")
    dwell_h = (big.departure.iloc[0] - big.arrival.iloc[0]) / pd.Timedelta("1h")
    assert out.loc["big", "delivered_kwh"] == pytest.approx(7.0 * dwell_h, abs=1e-6)
    assert out.loc["big", "reason"].startswith("dwell x power below demand")
    np.testing.assert_allclose(out.delivered_kwh.drop("big"), without.delivered_kwh, atol=1e-6)


@pytest.mark.parametrize("seed, storage", [(0, True), (0, False), (3, True)])
def test_price_spikes_of_1e9_solve_and_match_the_direct_lp(seed, storage):
    # two steps at 1e9 $/kWh on a capacity-bound day: the penalised phase at 1e12 failed in HiGHS and
    # Clarabel before the objective was scaled. The independent LP (scipy's HiGHS) solves these days;
    # energy to 1e-6 kWh, and the cost to what 1e-6 kWh at the spike price is (1e3 $ of ~1e9)
    station, vehicles, series = random_instance(seed, steps=120, n=20, tight=True, storage=storage)
    series = series.copy()
    series.iloc[[5, 9], 0] = 1e9
    res = schedule_day(station, vehicles, series, policy="single", progress=False)
    ref = solve_direct(prepare_day(station, vehicles, series), v2g=False, details=True)
    assert res.summary["energy_delivered_kwh"] == pytest.approx(ref["delivered_kwh"], abs=1e-6)
    assert res.cost == pytest.approx(ref["cost"], abs=1e3)
    online = schedule_day(station, vehicles, series, policy="mpc", progress=False)
    assert online.summary["energy_delivered_kwh"] <= res.summary["energy_delivered_kwh"] + 1e-6


def test_pv_above_the_export_limit_is_the_least_excess_and_named():
    # 1 h of 10-min steps: 30 kW of PV that cannot be curtailed, 5 kW of load, export limit 10 kW.
    # One car (7 kW, 09:20-09:40, 5 kWh) absorbs what it can. By hand: the excess is 15 kW where the
    # car is away and 15 - 7 = 8 kW while it charges; the window was infeasible before the limit was soft
    idx = pd.date_range(T0, periods=6, freq="10min")
    series = pd.DataFrame({"price_per_kwh": 0.2, "load_kw": 5.0, "pv_kw": 30.0}, index=idx)
    vehicles = pd.DataFrame({"vehicle_id": ["a"], "arrival": [T0 + pd.Timedelta("20min")],
                             "departure": [T0 + pd.Timedelta("40min")], "energy_kwh": [5.0]})
    station = Station(slots=1, slot_kw=7.0, grid_export_kw=10.0)
    for policy in ("single", "mpc"):
        res = schedule_day(station, vehicles, series, policy=policy, resolution="10min", progress=False)
        net = res.power.net_kw.to_numpy()
        np.testing.assert_allclose(-net - 10.0, [15, 15, 8, 8, 15, 15], atol=1e-6)
        assert res.vehicles.delivered_kwh.iloc[0] == pytest.approx(7.0 * 20 / 60, abs=1e-6)
        assert any("grid_export_kw = 10 kW at 6 steps" in n and "by up to 15 kW" in n for n in res.notes), res.notes
