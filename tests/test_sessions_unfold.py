"""Issue 20: session predictors, sessions as they unfold, the peers, the value of prediction."""

from __future__ import annotations

import gzip
import json
from importlib import resources

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import linprog

from evopt.demand.sessions import (Blend, SiteHistory, StatedInputs, UserHistory, prediction_errors,
                                   rolling_predictions)
from evopt.errors import InputError
from evopt.station import Station, schedule_day, uncontrolled_day
from evopt.station.peers import (AdaptiveChargingACN, EarliestDeadlineFirst, LeastLaxityFirst, RoundRobin,
                                 _water_fill)
from evopt.station.policies import MPC, IntervalMPC, ScenarioMPC
from evopt.station.real_days import bundled_sessions
from evopt.station.unfolding import with_known

T0 = pd.Timestamp("2024-03-04 00:00")


def flat_series(hours: float = 24, price: float = 0.3, step: str = "15min") -> pd.DataFrame:
    idx = pd.date_range(T0, T0 + pd.Timedelta(hours=hours), freq=step, inclusive="left")
    return pd.DataFrame({"price_per_kwh": price, "load_kw": 0.0, "pv_kw": 0.0}, index=idx)


# Predictors on synthetic users with a known truth -------------------------------------------------
def synthetic_sessions(seed: int, users: int = 12, days: int = 40, sd_kwh: float = 2.0) -> pd.DataFrame:
    """Commuters: each user arrives every weekday at a habitual time, stays a habitual time, and takes
    a habitual energy plus Gaussian noise of ``sd_kwh``; the stated inputs say nothing of it (energy
    uniform in 5-80 kWh, departure 2-14 h after arrival)."""
    rng = np.random.default_rng(seed)
    rows = []
    mu = rng.uniform(8, 30, users)
    stay = rng.uniform(4, 9, users)
    clock = rng.uniform(7, 10, users)
    for d in range(days):
        day = T0 + pd.Timedelta(days=d)
        for u in range(users):
            arr = day + pd.Timedelta(hours=clock[u] + rng.normal(0, 0.2))
            dep = arr + pd.Timedelta(hours=stay[u] + rng.normal(0, 0.25))
            e = max(mu[u] + rng.normal(0, sd_kwh), 0.5)
            rows.append({"vehicle_id": f"{d}-{u}", "user_id": f"u{u}", "arrival": arr, "departure": dep,
                         "energy_kwh": e, "requested_kwh": rng.uniform(5, 80),
                         "requested_departure": arr + pd.Timedelta(hours=rng.uniform(2, 14)), "port": "l2"})
    return pd.DataFrame(rows)


def test_user_history_recovers_the_users_habits_over_ten_seeds():
    # known truth: a user's energy is its habit + N(0, 2 kWh); the median of past sessions estimates the
    # habit, so the mean |error| tends to 2 sqrt(2/pi) = 1.596 kWh (plus the median's own error,
    # ~sqrt(pi/2) 2 / sqrt(n) with n >= 14 past sessions); the 80 % interval covers about 80 %
    mae, cov, dep = [], [], []
    for seed in range(10):
        s = synthetic_sessions(seed)
        e = prediction_errors(rolling_predictions(s, UserHistory()), "all").iloc[0]
        mae.append(e.energy_mae_kwh)
        cov.append(e.energy_coverage)
        dep.append(e.departure_mae_h)
    mae, cov, dep = np.array(mae), np.array(cov), np.array(dep)
    closed = 2 * np.sqrt(2 / np.pi)
    assert closed * 0.95 < mae.mean() < closed * 1.12, mae
    assert mae.std() < 0.15
    assert 0.72 < cov.mean() < 0.88 and cov.min() > 0.65, cov
    # the departure: habit + N(0, 0.2) arrival + N(0, 0.25) stay; by stay the error is N(0, 0.25): 0.2 h
    assert 0.25 * np.sqrt(2 / np.pi) * 0.9 < dep.mean() < 0.25 * np.sqrt(2 / np.pi) * 1.25, dep


def test_stated_inputs_are_what_the_driver_said_and_the_blend_learns_to_ignore_noise():
    s = synthetic_sessions(3)
    r = rolling_predictions(s, StatedInputs()).set_index("vehicle_id")
    said = s.set_index("vehicle_id").loc[r.index]
    np.testing.assert_allclose(r.pred_energy_kwh, said.requested_kwh, rtol=1e-12)
    np.testing.assert_allclose((r.pred_departure - said.requested_departure) / pd.Timedelta(hours=1), 0.0,
                               atol=1 / 3600)
    # stated inputs independent of the truth: the blend puts (almost) no weight on them
    b = Blend().fit(s[s.arrival < T0 + pd.Timedelta(days=30)])
    assert b.energy_weights[0] <= 0.05 and b.departure_weights[0] <= 0.05


def test_predictions_use_only_the_past():
    # the day's predictions do not change when every later session is removed
    s = synthetic_sessions(1)
    day = T0 + pd.Timedelta(days=25)
    full = rolling_predictions(s, UserHistory(), days=[day])
    cut = rolling_predictions(s[s.arrival < day + pd.Timedelta(days=1)], UserHistory(), days=[day])
    pd.testing.assert_frame_equal(full, cut)


def test_site_history_by_arrival_hour_on_a_two_population_site():
    # mornings take 20 kWh, evenings 5 kWh: a session is predicted from its own hour's neighbours
    rows = []
    for d in range(30):
        for h, e in ((8, 20.0), (19, 5.0)):
            for k in range(3):
                arr = T0 + pd.Timedelta(days=d, hours=h, minutes=10 * k)
                rows.append({"vehicle_id": f"{d}-{h}-{k}", "arrival": arr, "departure": arr + pd.Timedelta(hours=2),
                             "energy_kwh": e})
    s = pd.DataFrame(rows)
    r = rolling_predictions(s, SiteHistory())
    morning = r.arrival.dt.hour == 8
    np.testing.assert_allclose(r.pred_energy_kwh[morning], 20.0)
    np.testing.assert_allclose(r.pred_energy_kwh[~morning], 5.0)


def test_predictor_errors_on_the_acn_months():
    # issue 20's target: the per-user predictor at most half the stated inputs' mean |error| on energy
    # and departure; the stated errors recomputed here from the raw JSON (not evopt's reader)
    v = bundled_sessions("acn").vehicles
    user = prediction_errors(rolling_predictions(v, "user"), "all").iloc[0]
    stated = rolling_predictions(v, "stated")
    raw_path = resources.files("evopt").joinpath("data", "charging", "acn_site0002_2021-05_2021-07_sessions.json.gz")
    raw = json.loads(gzip.decompress(raw_path.read_bytes()))
    by_id = {r["sessionID"]: r for r in raw}
    err_e, err_d = [], []
    for sid in stated.vehicle_id:
        rec = by_id[sid]
        ui = rec.get("userInputs")
        if not ui:
            continue
        last = max(ui, key=lambda u: pd.Timestamp(u["modifiedAt"]))
        err_e.append(abs(last["kWhRequested"] - rec["kWhDelivered"]))
        err_d.append(abs((pd.Timestamp(last["requestedDeparture"]) - pd.Timestamp(rec["disconnectTime"]))
                         / pd.Timedelta(hours=1)))
    has = stated.vehicle_id.map(lambda i: bool(by_id[i].get("userInputs"))).to_numpy()
    ours = prediction_errors(stated[has], "all").iloc[0]
    assert ours.energy_mae_kwh == pytest.approx(np.mean(err_e), rel=1e-9)
    assert ours.departure_mae_h == pytest.approx(np.mean(err_d), abs=1e-3)
    assert user.energy_mae_kwh <= 0.5 * np.mean(err_e)
    assert user.departure_mae_h <= 0.5 * np.mean(err_d)
    # measured 5.6 kWh and 1.33 h with 80 % intervals covering 0.80 / 0.80; bands of about +-15 %
    assert 4.8 < user.energy_mae_kwh < 6.5 and 1.1 < user.departure_mae_h < 1.55
    assert 0.74 < user.energy_coverage < 0.86 and 0.74 < user.departure_coverage < 0.86


def test_the_prior_on_sites_it_has_not_seen_over_ten_splits():
    # the live station's prior for a station without a history (evopt.demand.sessions.bundled_prior),
    # refitted on part of the bundled logs and scored on sites left out of it (Dundee's sites split in
    # halves at random, 10 seeds; ACN, a workplace, predicted from Dundee's public sites alone). The
    # measured bands (10 seeds, this code): Dundee's unseen sites 0.84 +- 0.06 of energies and 0.85 +-
    # 0.06 of departures inside the nominal 80 % interval, ACN 0.72 +- 0.02 and 0.75 +- 0.01 (a workplace
    # is not like public chargers: under-covered, a known miss); a change outside them fails
    from evopt.demand.sessions import prior_on_unseen_sites

    t = prior_on_unseen_sites(range(10), max_sessions=800)
    assert len(t) == 20 and (t.sessions > 300).all()
    m = t.groupby("test")[["energy_coverage", "departure_coverage", "energy_mae_kwh", "departure_mae_h"]].mean()
    dundee, acn = m.loc["Dundee, unseen sites"], m.loc["ACN, an unseen workplace"]
    assert 0.76 <= dundee.energy_coverage <= 0.92 and 0.76 <= dundee.departure_coverage <= 0.93
    assert 0.66 <= acn.energy_coverage <= 0.78 and 0.70 <= acn.departure_coverage <= 0.80
    assert 4.0 <= dundee.energy_mae_kwh <= 7.5 and 7.0 <= acn.energy_mae_kwh <= 9.5


def test_a_predictor_must_be_fitted():
    with pytest.raises(InputError, match="fit"):
        UserHistory().predict(synthetic_sessions(0).head(3))


# Sessions as they unfold ------------------------------------------------------------------------------
def one_car(energy: float, stay_h: float, known_energy: float, known_stay_h: float, max_kw: float = 7.0):
    arr = T0 + pd.Timedelta(hours=8)
    return pd.DataFrame({"vehicle_id": ["a"], "arrival": [arr], "departure": [arr + pd.Timedelta(hours=stay_h)],
                         "energy_kwh": [energy], "max_kw": [max_kw], "known_energy_kwh": [known_energy],
                         "known_departure": [arr + pd.Timedelta(hours=known_stay_h)]})


@pytest.mark.parametrize("policy", ["mpc", "offline", "thesis"])
def test_a_car_takes_what_it_needs_and_nothing_after_it_leaves(policy):
    st = Station(slots=2, slot_kw=7.0, capacity_kw=20.0)
    # it says 40 kWh and 10 h; it needs 12 kWh and leaves after 5 h: it takes 12 kWh, never after leaving
    res = schedule_day(st, one_car(12.0, 5.0, 40.0, 10.0), flat_series(), policy=policy)
    row = res.vehicles.iloc[0]
    assert row.delivered_kwh == pytest.approx(12.0, abs=1e-6)
    assert row.status == "served"
    assert res.ev_power["a"][T0 + pd.Timedelta(hours=13):].abs().max() <= 1e-9
    # it says 5 kWh but needs 30 and stays 6 h: the rolling policy learns it still draws
    res = schedule_day(st, one_car(30.0, 6.0, 5.0, 6.0), flat_series(), policy="mpc")
    assert res.vehicles.delivered_kwh.iat[0] == pytest.approx(30.0, abs=1e-6)
    # it says 8 h and leaves after 3 h with 30 kWh to take at 7 kW: at most 21 kWh whatever the plan
    res = schedule_day(st, one_car(30.0, 3.0, 30.0, 8.0), flat_series(), policy="mpc")
    assert res.vehicles.delivered_kwh.iat[0] <= 21.0 + 1e-6
    assert res.vehicles.shortfall_vs_known_kwh.iat[0] == pytest.approx(30.0 - res.vehicles.delivered_kwh.iat[0])
    assert "left before its known departure" in res.vehicles.reason.iat[0]


def random_day(seed: int, n: int = 25):
    rng = np.random.default_rng(seed)
    arr = T0 + pd.to_timedelta(rng.uniform(6, 14, n), unit="h")
    stay = rng.uniform(1, 8, n)
    v = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(n)], "arrival": arr,
                      "departure": arr + pd.to_timedelta(stay, unit="h"), "energy_kwh": rng.uniform(2, 30, n),
                      "max_kw": 7.0})
    hour = np.arange(96) / 4
    price = np.where((hour >= 14) & (hour < 21), 0.7, 0.4)
    series = flat_series().assign(price_per_kwh=price)
    return v, series


@pytest.mark.parametrize("seed", range(3))
def test_known_equal_to_the_truth_reproduces_the_plain_run(seed):
    # a second path to the same schedule: the unfolding engine with known == truth against the engine without
    v, series = random_day(seed)
    st = Station(slots=40, slot_kw=7.0, capacity_kw=45.0)
    known = v.assign(known_energy_kwh=v.energy_kwh, known_departure=v.departure)
    for pol in ("offline", "mpc"):
        a = schedule_day(st, v, series, policy=pol, resolution="15min")
        b = schedule_day(st, known, series, policy=pol, resolution="15min")
        assert b.vehicles.delivered_kwh.sum() == pytest.approx(a.vehicles.delivered_kwh.sum(), abs=1e-5)
        assert b.costs["ev"] == pytest.approx(a.costs["ev"], abs=1e-5)


@pytest.mark.parametrize("seed", range(3))
def test_no_online_policy_beats_the_offline_energy(seed):
    # the offline optimum with the truth maximises energy first: no policy on any information delivers more
    v, series = random_day(seed)
    st = Station(slots=40, slot_kw=7.0, capacity_kw=40.0)
    best = schedule_day(st, v, series, policy="offline", resolution="15min").vehicles.delivered_kwh.sum()
    rng = np.random.default_rng(seed + 100)
    known = v.assign(known_energy_kwh=v.energy_kwh * rng.uniform(0.5, 2, len(v)),
                     known_departure=v.departure + pd.to_timedelta(rng.normal(0, 1.5, len(v)), unit="h"),
                     known_energy_low_kwh=v.energy_kwh * 0.4, known_energy_high_kwh=v.energy_kwh * 2.2,
                     known_departure_early=v.arrival + pd.Timedelta(minutes=30),
                     known_departure_late=v.departure + pd.Timedelta(hours=3))
    for pol in (MPC(), IntervalMPC(), IntervalMPC(departure="point"), ScenarioMPC(), LeastLaxityFirst(),
                EarliestDeadlineFirst(), RoundRobin()):
        res = schedule_day(st, known, series, policy=pol, resolution="15min")
        assert res.vehicles.delivered_kwh.sum() <= best + 1e-5, pol.name
        assert res.power.ev_kw.max() <= 40.0 + 1e-6
        assert (res.vehicles.delivered_kwh <= v.energy_kwh + 1e-6).all()


def test_the_scenario_mpc_learns_what_the_car_really_needs():
    st = Station(slots=2, slot_kw=7.0, capacity_kw=20.0)
    # closed forms as for MPC above: it takes its 12 kWh and nothing after leaving; it says 5 kWh and
    # takes 30 (it still draws when the plan is done); it leaves after 3 h: at most 21 kWh
    for need, stay, said, said_stay, expect in ((12.0, 5.0, 40.0, 10.0, 12.0), (30.0, 6.0, 5.0, 6.0, 30.0),
                                                (30.0, 3.0, 30.0, 8.0, 21.0)):
        res = schedule_day(st, one_car(need, stay, said, said_stay), flat_series(), policy=ScenarioMPC())
        assert res.vehicles.delivered_kwh.iat[0] == pytest.approx(expect, abs=1e-6), (need, stay, said)
        assert res.ev_power["a"][T0 + pd.Timedelta(hours=8 + stay):].abs().max() <= 1e-9


def test_scenarios_are_the_known_quantiles_conditioned_on_what_was_seen():
    from evopt.station.model import prepare_day
    from evopt.station.unfolding import Beliefs

    st = Station(slots=2, slot_kw=7.0, capacity_kw=20.0)
    v = one_car(12.0, 9.0, 20.0, 4.0).assign(
        known_departure_early=T0 + pd.Timedelta(hours=10), known_departure_late=T0 + pd.Timedelta(hours=16),
        known_energy_low_kwh=10.0, known_energy_high_kwh=40.0)
    day = prepare_day(st, v, flat_series(step="1h"), resolution="1h")
    b = Beliefs.of(day)
    # read as the 10/50/90 % quantiles (steps 10, 12, 16 and 10, 20, 40 kWh), linear in the level between
    # them and held beyond: at 5, 30, 70 % the departure is step 10, 11 and 14, the energy 10, 15, 30 kWh
    ends, kwh, p = b.scenarios(0, np.zeros(1), np.array([0.05, 0.3, 0.7]), np.array([0.05, 0.3, 0.7]))
    assert ends[0].reshape(3, 3)[:, 0].tolist() == [10, 11, 14]
    assert kwh[0].reshape(3, 3)[0].tolist() == pytest.approx([10.0, 15.0, 30.0])
    assert p[0] == pytest.approx(np.full(9, 1 / 9))
    # at step 10 the car is still there: the 5 % departure (step 10) is gone, the two left share its
    # probability; with 16 kWh delivered the 10 and 15 kWh energies are gone
    ends, kwh, p = b.scenarios(10, np.array([16.0]), np.array([0.05, 0.3, 0.7]), np.array([0.05, 0.3, 0.7]))
    assert p[0].reshape(3, 3) == pytest.approx(np.array([[0, 0, 0], [0, 0, 0.5], [0, 0, 0.5]]))
    # past every scenario it stays another overstay (1 h) and may take another hour at full power
    ends, kwh, p = b.scenarios(15, np.array([41.0]), np.array([0.05, 0.3, 0.7]), np.array([0.05, 0.3, 0.7]))
    assert ends[0][p[0] > 0].tolist() == [16] and kwh[0][p[0] > 0] == pytest.approx([48.0])


def test_the_scenario_lp_against_a_direct_expected_energy_lp():
    # the builders' LP (EVFleet + ScenarioEnergy + capacity) against scipy's LP of the same problem built
    # cell by cell: most expected energy, then least cost
    from evopt.station.builders import Context, EVFleet, ScenarioEnergy, StationCapacity, StationProblem
    from evopt.station.model import prepare_day

    rng = np.random.default_rng(7)
    n, k, cap, dt = 6, 4, 15.0, 0.25
    v = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(n)], "arrival": T0 + pd.Timedelta(hours=8),
                      "departure": T0 + pd.Timedelta(hours=8) + pd.to_timedelta(rng.integers(8, 30, n) * 15, unit="min"),
                      "energy_kwh": 10.0, "max_kw": 7.0})
    hour = np.arange(96) / 4
    series = flat_series().assign(price_per_kwh=np.where((hour >= 9) & (hour < 11), 0.7, 0.3))
    st = Station(slots=n, slot_kw=7.0, capacity_kw=cap)
    day = prepare_day(st, v, series, resolution="15min")
    w0 = 32
    end = day.vehicles.end_step.to_numpy(int)
    ends = np.sort(rng.integers(w0 + 2, end[:, None] + 1, (n, k)), axis=1)
    ends[:, -1] = end
    kwh = rng.uniform(3, 25, (n, k))
    p = rng.dirichlet(np.ones(k), n)
    sub = day.vehicles.assign(need_kwh=kwh.max(axis=1), delivered_kwh=0.0, energy_kwh=kwh.max(axis=1),
                              scenario_end=list(ends), scenario_kwh=list(kwh), scenario_p=list(p))
    ctx = Context(day=day, start=w0, stop=day.steps)
    fleet = EVFleet(sub)
    prob = StationProblem(ctx, [fleet, ScenarioEnergy(fleet), StationCapacity(cap)])
    cost = prob.solve()
    plan = prob.values()["ev_power_kw"]  # window steps
    got_missing = sum(p[i, s] * max(kwh[i, s] - plan[i, :ends[i, s] - w0].sum() * dt, 0.0)
                      for i in range(n) for s in range(k))
    # the direct LP: x (cells), m (vehicle, scenario)
    cells = [(i, t) for i in range(n) for t in range(end[i] - w0)]
    nx, nm = len(cells), n * k
    price = series.price_per_kwh.to_numpy()[w0:]
    A, b = [], []
    for i in range(n):
        for s in range(k):
            row = np.zeros(nx + nm)
            row[[j for j, (a, t) in enumerate(cells) if a == i and t < ends[i, s] - w0]] = -dt
            row[nx + i * k + s] = -1.0
            A.append(row)
            b.append(-kwh[i, s])
        row = np.zeros(nx + nm)
        row[[j for j, (a, _) in enumerate(cells) if a == i]] = dt
        A.append(row)
        b.append(kwh[i].max())
    for t in range(day.steps - w0):
        row = np.zeros(nx + nm)
        row[[j for j, (_, s) in enumerate(cells) if s == t]] = 1.0
        A.append(row)
        b.append(cap)
    bounds = [(0, 7.0)] * nx + [(0, None)] * nm
    c1 = np.r_[np.zeros(nx), p.ravel()]
    first = linprog(c1, A_ub=np.array(A), b_ub=np.array(b), bounds=bounds, method="highs")
    c2 = np.r_[price[[t for _, t in cells]] * dt, np.zeros(nm)]
    second = linprog(c2, A_ub=np.array(A + [c1]), b_ub=np.array(b + [first.fun + 1e-7]), bounds=bounds, method="highs")
    assert first.status == 0 and second.status == 0
    assert got_missing == pytest.approx(first.fun, rel=1e-6, abs=1e-6)
    assert got_missing > 1.0  # the capacity binds: some scenarios go short
    assert cost == pytest.approx(second.fun, rel=1e-5)


def test_interval_mpc_checks_its_departure_rule():
    with pytest.raises(InputError, match="departure = 'late'"):
        IntervalMPC(departure="late")


def test_known_columns_are_checked():
    st = Station(slots=2, slot_kw=7.0, capacity_kw=20.0)
    v = one_car(12.0, 5.0, 40.0, 10.0).drop(columns=["known_departure"])
    with pytest.raises(InputError, match="known_energy_kwh without known_departure"):
        schedule_day(st, v, flat_series())
    v = one_car(12.0, 5.0, -1.0, 10.0)
    with pytest.raises(InputError, match="known_energy_kwh of vehicle 'a'"):
        schedule_day(st, v, flat_series())


# Peers -----------------------------------------------------------------------------------------------
def test_water_fill_closed_form():
    # asks 1, 2, 10, 10 share 15: the two small asks are met, the rest split equally (6 each)
    np.testing.assert_allclose(_water_fill(np.array([10.0, 1.0, 10.0, 2.0]), 15.0), [6.0, 1.0, 6.0, 2.0])
    np.testing.assert_allclose(_water_fill(np.array([3.0, 4.0]), 10.0), [3.0, 4.0])


def test_edf_and_llf_serve_the_urgent_car_first():
    # capacity for one car: a leaves at 10:00 needing 7 kWh (laxity 1 h), b at 12:00 needing 7 (3 h)
    arr = T0 + pd.Timedelta(hours=8)
    v = pd.DataFrame({"vehicle_id": ["b", "a"], "arrival": [arr, arr],
                      "departure": [arr + pd.Timedelta(hours=4), arr + pd.Timedelta(hours=2)],
                      "energy_kwh": [7.0, 7.0], "max_kw": 7.0})
    st = Station(slots=2, slot_kw=7.0, capacity_kw=7.0)
    for pol in (EarliestDeadlineFirst(), LeastLaxityFirst()):
        res = schedule_day(st, v, flat_series(), policy=pol, resolution="15min").ev_power
        # a charges 08:00-09:00 at 7 kW, then b
        assert res["a"][arr:arr + pd.Timedelta(minutes=45)].min() == pytest.approx(7.0)
        assert res["b"][arr:arr + pd.Timedelta(minutes=45)].max() == pytest.approx(0.0)
    rr = schedule_day(st, v, flat_series(), policy=RoundRobin(), resolution="15min").ev_power
    assert rr["a"][arr] == pytest.approx(3.5) and rr["b"][arr] == pytest.approx(3.5)


def test_rules_with_room_are_uncontrolled_charging():
    v, series = random_day(5)
    st = Station(slots=40, slot_kw=7.0, capacity_kw=500.0)
    free = uncontrolled_day(st, v, series, resolution="15min").vehicles.delivered_kwh.to_numpy()
    for pol in (LeastLaxityFirst(), EarliestDeadlineFirst(), RoundRobin()):
        got = schedule_day(st, v, series, policy=pol, resolution="15min").vehicles.delivered_kwh.to_numpy()
        np.testing.assert_allclose(got, free, atol=1e-9)


def test_acn_adaptive_first_plan_against_a_direct_lp():
    # the QP's plan against scipy's LP of the quick-charge utility (the 1e-12 regulariser changes its
    # value by less than 1e-8): same utility, same energy
    v, series = random_day(2, n=8)
    # every stay whole steps (the direct LP has no partial steps)
    v = v.assign(arrival=T0 + pd.Timedelta(hours=8))
    v = v.assign(departure=v.arrival + (v.departure - v.arrival).dt.round("15min").clip(lower=pd.Timedelta("15min")))
    st = Station(slots=20, slot_kw=7.0, capacity_kw=20.0)
    from evopt.station.model import prepare_day
    from evopt.station.policies import State

    day = prepare_day(st, v, series, resolution="15min")
    fleet = day.vehicles.assign(need_kwh=day.vehicles.energy_kwh)
    w0 = int(fleet.first_step.min())
    pol = AdaptiveChargingACN()
    plan = pol.plan(day, State(np.zeros((len(v), day.steps)), np.zeros(len(v), bool), np.zeros(len(v), int),
                               np.ones(len(v), bool)), fleet, w0, day.steps)
    end = fleet.end_step.to_numpy()
    T = int(end.max()) - w0
    cells = [(i, t) for i in range(len(v)) for t in range(T) if w0 + t < end[i]]
    c = -np.array([(T - t) / T for _, t in cells])
    A, b = [], []
    for i in range(len(v)):
        A.append([0.25 if j == i else 0.0 for j, _ in cells])
        b.append(fleet.need_kwh.iat[i])
    for t in range(T):
        A.append([1.0 if s == t else 0.0 for _, s in cells])
        b.append(20.0)
    lp = linprog(c, A_ub=np.array(A), b_ub=np.array(b), bounds=[(0, 7.0)] * len(cells), method="highs")
    ours = sum((T - t) / T * plan[i, t] for i, t in cells)
    assert ours == pytest.approx(-lp.fun, rel=1e-6)
    assert plan.sum() * 0.25 == pytest.approx(sum(lp.x) * 0.25, rel=1e-6)


# Real sessions ----------------------------------------------------------------------------------------
def test_with_known_needs_the_same_index():
    s = synthetic_sessions(0)
    p = UserHistory().fit(s.iloc[:200]).predict(s.iloc[200:210])
    with pytest.raises(InputError, match="indexed"):
        with_known(s.iloc[:10], p)
    k = with_known(s.iloc[200:210], p)
    assert (k.known_energy_kwh == p.energy_kwh).all() and (k.known_departure == p.departure).all()


# Physically sane plans: the throughput tie-break -------------------------------------------------------
def tie_day(v2g_kwh: float = 10.0):
    rng = np.random.default_rng(1)
    n = 20
    arr = T0 + pd.to_timedelta(rng.uniform(6, 14, n), unit="h")
    v = pd.DataFrame({"vehicle_id": [f"v{i}" for i in range(n)], "arrival": arr,
                      "departure": arr + pd.to_timedelta(rng.uniform(2, 8, n), unit="h"),
                      "energy_kwh": rng.uniform(5, 30, n), "max_kw": 7.0, "v2g_kwh": v2g_kwh})
    from evopt.station import Storage

    st = Station(slots=40, slot_kw=7.0, capacity_kw=45.0,
                 storage=Storage(energy_kwh=200, power_kw=50, initial_kwh=100, final_kwh=100))
    return st, v


@pytest.mark.parametrize("v2g", [False, True])
def test_at_a_flat_price_nothing_cycles_and_the_cost_is_the_same(v2g, monkeypatch):
    # at a flat price any storage cycle back to its start energy and any vehicle-to-vehicle transfer cost
    # nothing: the tie-break's optimum has none (throughput 0, closed form), at the cost of the plan
    # without it (the same LP with the tie-break at 0, a second solve)
    import evopt.station.builders as b

    st, v = tie_day()
    res = schedule_day(st, v, flat_series(), policy="offline", v2g=v2g, resolution="15min")
    ev = res.ev_power.to_numpy()
    assert res.power.ess_kw.abs().max() <= 1e-7
    assert np.minimum(np.clip(ev, 0, None).sum(axis=1), -np.clip(ev, None, 0).sum(axis=1)).max() <= 1e-7
    monkeypatch.setattr(b, "THROUGHPUT_COST", 0.0)
    free = schedule_day(st, v, flat_series(), policy="offline", v2g=v2g, resolution="15min")
    assert free.power.ess_kw.abs().sum() > 1.0  # without it the LP does cycle (what the issue saw)
    assert res.cost == pytest.approx(free.cost, rel=1e-9, abs=1e-9)
    assert res.vehicles.delivered_kwh.sum() == pytest.approx(free.vehicles.delivered_kwh.sum(), rel=1e-9)


def test_the_tie_break_keeps_arbitrage_that_pays(monkeypatch):
    # a price of 0.1 then 0.5: the storage buys low and sells high (it pays 0.4/kWh, 40000 x the tie-break);
    # the cost differs from the plan without the tie-break by at most the tie-break on its throughput
    import evopt.station.builders as b

    st, v = tie_day(v2g_kwh=0.0)
    hour = np.arange(96) / 4
    series = flat_series().assign(price_per_kwh=np.where(hour < 12, 0.1, 0.5), load_kw=40.0)
    res = schedule_day(st, v, series, policy="offline", resolution="15min")
    through = res.power.ess_kw.abs().sum() * 0.25
    assert through >= 100.0  # it charges in the cheap half and discharges in the dear one
    monkeypatch.setattr(b, "THROUGHPUT_COST", 0.0)
    free = schedule_day(st, v, series, policy="offline", resolution="15min")
    assert -1e-6 <= res.cost - free.cost <= 1e-5 * through + 1e-6
    assert free.power.ess_kw.abs().sum() * 0.25 >= through - 1e-6


# Currency on the tariff -----------------------------------------------------------------------------------
def test_the_currency_goes_from_the_tariff_to_the_result_json_and_plot(tmp_path):
    # (the service's: tests/test_service.py)
    import json as _json
    import subprocess
    import sys

    import matplotlib

    matplotlib.use("Agg")
    from evopt.station.real_days import tou_series
    from evopt.station.scenarios import thesis_series

    assert thesis_series().attrs["currency"] == "AUD"
    series = tou_series(T0, T0 + pd.Timedelta(hours=24), resolution="15min")
    assert series.attrs["currency"] == "USD"
    v = one_car(12.0, 5.0, 12.0, 5.0).drop(columns=["known_energy_kwh", "known_departure"])
    st = Station(slots=2, slot_kw=7.0, capacity_kw=20.0)
    res = schedule_day(st, v, series, resolution="15min")
    assert res.currency == "USD" and res.summary["currency"] == "USD" and "USD" in repr(res)
    assert schedule_day(st, v, series, resolution="15min", currency="eur").currency == "EUR"
    assert uncontrolled_day(st, v, series, resolution="15min").currency == "USD"
    fig = res.plot()
    assert "USD" in fig.axes[0].get_title() and "USD/kWh" in fig.axes[-1].get_ylabel()
    with pytest.raises(InputError, match="three-letter ISO 4217"):
        schedule_day(st, v, series, resolution="15min", currency="dollars")
    # the CLI: a scenario file's [tariff] currency in the JSON and the printed costs; a bad one exits 2
    from evopt.station.scenario_file import write_example

    folder = tmp_path / "ex"
    write_example(folder)
    toml = folder / "scenario.toml"
    out = subprocess.run([sys.executable, "-m", "evopt", "schedule", str(toml), "--json"], capture_output=True,
                         text=True, check=True)
    assert _json.loads(out.stdout)["result"]["summary"]["currency"] == "USD"
    out = subprocess.run([sys.executable, "-m", "evopt", "schedule", str(toml), "--currency", "AUD"],
                         capture_output=True, text=True, check=True)
    assert "cost_ev" in out.stdout and [l for l in out.stdout.splitlines() if "cost_ev" in l][0].endswith(" AUD")
    bad = subprocess.run([sys.executable, "-m", "evopt", "schedule", str(toml), "--currency", "12"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "ISO 4217" in bad.stderr


# ACN-Sim as the independent simulator --------------------------------------------------------------------
def gridded_acn_day(date: str = "2021-07-22"):
    """A bundled ACN day with every stay shrunk to whole 5-minute periods (arrival up, departure down), so
    that ACN-Sim's periods and evopt's steps hold the same stays."""
    from evopt.io.sessions import SessionLog
    from evopt.station.real_days import tou_series

    log = bundled_sessions("acn")
    d = pd.Timestamp(date).tz_localize(log.zone)
    v = log.day(d).assign(label=False).drop(columns=["deadline"])
    v = v.assign(arrival=v.arrival.dt.ceil("5min"), departure=v.departure.dt.floor("5min"))
    v = v[v.departure > v.arrival].reset_index(drop=True)
    # a car that took more than its shrunk stay holds at full power is owed only what it holds
    hold = v.max_kw * (v.departure - v.arrival) / pd.Timedelta(hours=1)
    v = v.assign(energy_kwh=np.minimum(v.energy_kwh, hold))
    series = tou_series(d, d + pd.Timedelta(hours=36), resolution="5min")
    groups = SessionLog(vehicles=v, report=log.report, source="", zone=log.zone).port_groups()
    free = uncontrolled_day(Station(ports=tuple(groups)), v, series, resolution="5min", past_end="cut")
    cap = 0.5 * float(free.power.ev_kw.max())
    return v, series, Station(ports=tuple(groups), capacity_kw=cap), d


def test_acnsim_runs_the_same_day_as_evopt():
    # the same sessions, the same capacity and the same rules in two simulators: ACN-Sim (acnportal's own
    # sorting algorithms, its own battery and network model) and evopt's engine with its peers
    pytest.importorskip("acnportal")
    from evopt.station import acnsim

    v, series, st, d = gridded_acn_day()
    opts = dict(resolution="5min", past_end="cut")
    best = schedule_day(st, v, series, policy="offline", **opts).vehicles.delivered_kwh.sum()
    algos = acnsim.acnportal_algorithms()
    for name, ours in (("llf", LeastLaxityFirst()), ("edf", EarliestDeadlineFirst()), ("round-robin", RoundRobin())):
        theirs = acnsim.acnsim_day(v, st.capacity_kw, d, algos[name]).delivered_kwh.sum()
        mine = schedule_day(st, v, series, policy=ours, **opts).vehicles.delivered_kwh.sum()
        # measured: 242.017 / 242.018, 241.947 / 241.948, 223.792 / 223.804 kWh; ACN-Sim's round robin
        # hands out 1 A increments where evopt water-fills exactly
        assert theirs == pytest.approx(mine, rel=1e-4 if name != "round-robin" else 1e-3), name
        assert theirs <= best * (1 + 1e-4), name  # evopt's offline optimum bounds ACN-Sim's runs too
    # evopt's MPC inside ACN-Sim as an algorithm: within 1 % of the offline optimum, never above it
    algo = acnsim.evopt_algorithm(series, st.capacity_kw, policy=MPC(horizon="48h", restart="48h"))
    inside = acnsim.acnsim_day(v, st.capacity_kw, d, algo).delivered_kwh.sum()
    mpc = schedule_day(st, v, series, policy="mpc", **opts).vehicles.delivered_kwh.sum()
    assert inside == pytest.approx(mpc, rel=1e-4) and inside <= best * (1 + 1e-6)


def test_the_cli_predicts_a_log(tmp_path):
    import json as _json
    import subprocess
    import sys

    log = resources.files("evopt").joinpath("data", "charging", "acn_site0002_2021-05_2021-07_sessions.json.gz")
    csv = tmp_path / "pred.csv"
    out = subprocess.run([sys.executable, "-m", "evopt", "sessions", str(log), "--format", "acn", "--predict", "user",
                          "--predictions", str(csv), "--json"], capture_output=True, text=True, check=True)
    months = _json.loads(out.stdout)["result"]["prediction_errors"]
    assert [m["month"] for m in months] == ["2021-05", "2021-06", "2021-07"]
    assert sum(m["sessions"] for m in months) == len(pd.read_csv(csv)) == 1077
    bad = subprocess.run([sys.executable, "-m", "evopt", "sessions", str(log), "--format", "acn", "--predictions",
                          str(csv)], capture_output=True, text=True)
    assert bad.returncode == 2 and "--predict" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


def test_the_value_table_in_parallel_is_the_table_in_sequence():
    from evopt.station.value import value_of_prediction

    pols = {"llf": LeastLaxityFirst()}
    one = value_of_prediction("acn", max_days=2, predictors=("user",), policies=pols)
    two = value_of_prediction("acn", max_days=2, predictors=("user",), policies=pols, workers=2)
    cols = ["date", "information", "policy", "delivered_kwh", "cost"]
    pd.testing.assert_frame_equal(one[cols], two[cols])
    assert one.date.nunique() == 2
