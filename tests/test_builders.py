"""Constraint builders tested without solving: set the variables, read the constraints (issue 5)."""

import numpy as np
import pandas as pd
import pytest

import evopt
from evopt.station.builders import Context, EVFleet, StationProblem, StorageUnit, V2GLimits
from evopt.station.model import Storage, prepare_day

T0 = pd.Timestamp("2025-01-31 09:00")


def day(steps=4):
    series = pd.DataFrame({"price_per_kwh": 0.1, "load_kw": 0.0, "pv_kw": 0.0},
                          index=pd.date_range(T0, periods=steps, freq="15min"))
    vehicles = pd.DataFrame({"vehicle_id": ["a"], "arrival": [T0], "departure": [T0 + pd.Timedelta("1h")],
                             "energy_kwh": [1.0], "v2g_kwh": [0.5]})
    return prepare_day(evopt.Station(slots=1, slot_kw=8.0), vehicles, series, resolution="15min")


def test_storage_dynamics_and_bounds_hold_for_a_hand_trajectory():
    d = day()
    ctx = Context(day=d, start=0, stop=d.steps)
    unit = StorageUnit(Storage(10.0, 4.0, min_kwh=1.0, max_kwh=9.0, initial_kwh=5.0), initial_kwh=5.0, final_kwh=5.0)
    unit.build(ctx)
    # with the throughput tie-break a lossless storage has charge and discharge parts too
    energy, charge, discharge = unit._vars["energy"], unit._vars["charge"], unit._vars["discharge"]
    charge.value = np.array([4.0, 4.0, 0.0, 0.0])           # +1 kWh per 15 min, then back
    discharge.value = np.array([0.0, 0.0, 4.0, 4.0])
    energy.value = np.array([5.0, 6.0, 7.0, 6.0, 5.0])
    assert ctx.constraints["ess.dynamics"].value()
    energy.value = np.array([5.0, 6.0, 7.5, 6.0, 5.0])      # breaks the dynamics at step 2
    assert not ctx.constraints["ess.dynamics"].value()
    # the throughput is priced: 2 kWh in and 2 kWh out (4 kW x 2 steps of 15 min each way) at 1e-5 per kWh
    assert ctx.costs["ess_throughput"].value == pytest.approx(4 * 1e-5)
    # without the tie-break a lossless storage is one signed power
    ctx = Context(day=d, start=0, stop=d.steps)
    unit = StorageUnit(Storage(10.0, 4.0, min_kwh=1.0, max_kwh=9.0, initial_kwh=5.0), initial_kwh=5.0,
                       final_kwh=5.0, throughput_cost=0.0)
    unit.build(ctx)
    energy, power = unit._vars["energy"], unit._vars["power"]
    power.value = np.array([4.0, 4.0, -4.0, -4.0])
    energy.value = np.array([5.0, 6.0, 7.0, 6.0, 5.0])
    assert ctx.constraints["ess.dynamics"].value() and "ess_throughput" not in ctx.costs


def test_v2g_cumulative_energy_ties_power_to_its_floor():
    d = day()
    v = d.vehicles.assign(need_kwh=1.0, delivered_kwh=0.0, v2g=True)
    ctx = Context(day=d, start=0, stop=d.steps)
    fleet = EVFleet(v, v2g=True)
    fleet.build(ctx)
    limits = V2GLimits(fleet)
    limits.build(ctx)
    con = ctx.constraints["v2g.cumulative_energy"]
    e = next(x for x in con.variables() if x.name() == "ev_cumulative_kwh")
    fleet.power.value = np.array([-2.0, 0.0, 4.0, 2.0])       # -0.5, -0.5, +0.5, +1.0 kWh cumulative
    e.value = np.array([-0.5, -0.5, 0.5, 1.0])
    assert con.value()
    # the floor (0.5 kWh below arrival) is a bound on e: -0.6 would be outside it
    assert e.project(np.array([-0.6, -0.5, 0.5, 1.0]))[0] == pytest.approx(-0.5)


def test_a_v2g_fleet_without_its_limits_is_refused():
    d = day()
    v = d.vehicles.assign(need_kwh=1.0, delivered_kwh=0.0, v2g=True)
    with pytest.raises(evopt.InputError, match="needs a V2GLimits builder"):
        StationProblem(Context(day=d, start=0, stop=d.steps), [EVFleet(v, v2g=True)])


def test_duplicate_constraint_names_are_refused():
    d = day()
    ctx = Context(day=d, start=0, stop=d.steps)
    s = Storage(10.0, 4.0)
    with pytest.raises(evopt.InputError, match="two builders define"):
        StationProblem(ctx, [StorageUnit(s, 5.0), StorageUnit(s, 5.0, name="ess2")])
