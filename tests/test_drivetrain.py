import math

import numpy as np
import pytest

import evopt
from evopt.vehicles._reference import simulate_loop
from evopt.vehicles.drivetrain import simulate_arrays
from evopt.units import J_PER_KWH

from conftest import G, close, trip


def road_load(car, v, grade=0.0, wind=0.0):
    theta = math.atan(grade)
    return (car.mass_kg * G * car.f_rc * (1 + 3.6 * v / 100) * math.cos(theta)
            + 0.5 * car.f_aero * (v + wind) * abs(v + wind) + car.mass_kg * G * math.sin(theta))


def eta(car):
    return car.eta_motor * car.eta_mech * car.eta_batt


def test_cruise_uphill_into_wind_closed_form(car):
    v, grade, wind, duration = 60 / 3.6, 0.03, 5.0, 300.0
    t = np.arange(0, duration + 0.25, 0.5)
    res = evopt.simulate(car, trip(t, np.full_like(t, v), grade=grade, wind_mps=wind))
    expected = (road_load(car, v, grade, wind) * v / eta(car) + car.aux_power_w) * duration
    close(res.energy_j, expected, rtol=1e-12)
    close(res.distance_m, v * duration, rtol=1e-12)
    assert res.regen_j == 0 and res.trace_miss_count == 0


def test_cruise_downhill_regenerates_by_static_axle_share(car):
    # constant speed, 8 % down: the wheel force is negative; FWD regenerates the front's static share
    v, grade, duration = 50 / 3.6, -0.08, 100.0
    t = np.arange(0, duration + 0.5, 1.0)
    res = evopt.simulate(car, trip(t, np.full_like(t, v), grade=grade))
    brake_power = -road_load(car, v, grade) * v
    assert brake_power > 0
    regen = car.front_static_share * brake_power
    close(res.regen_j, regen * duration, rtol=1e-12)
    close(res.friction_brake_j, (brake_power - regen) * duration, rtol=1e-12)
    close(res.energy_j, (-regen * eta(car) + car.aux_power_w) * duration, rtol=1e-12)


def coasting_speed(car, v0, dt):
    """v1 of a step that slows exactly as coasting does (quadratic in the mean speed)."""
    a0 = car.mass_kg * G * car.f_rc
    a1, a2 = 0.036 * a0, 0.5 * car.f_aero
    sm = car.sigma * car.mass_kg
    qb, qc = 2 * sm / dt + a1, a0 - 2 * sm * v0 / dt
    vb = (-qb + math.sqrt(qb * qb - 4 * a2 * qc)) / (2 * a2)
    return 2 * vb - v0


@pytest.mark.parametrize("dt", [0.5, 1.0, 2.0])
def test_coasting_step_needs_no_force_and_gentler_slowing_needs_power(car, dt):
    v0 = 90 / 3.6
    v1 = coasting_speed(car, v0, dt)
    coast = evopt.simulate(car, trip(np.array([0.0, dt]), np.array([v0, v1])))
    assert abs(coast.steps.wheel_force_n.iloc[1]) < 1e-8
    close(coast.energy_j, car.aux_power_w * dt, rtol=1e-9)
    # decelerating more gently than coasting: the motor still pushes ("decelerating while applying power")
    gentle = evopt.simulate(car, trip(np.array([0.0, dt]), np.array([v0, v1 + 0.05])))
    assert gentle.steps.accel_mps2.iloc[1] < 0 and gentle.steps.wheel_force_n.iloc[1] > 0
    close(gentle.steps.wheel_force_n.iloc[1], car.sigma * car.mass_kg * 0.05 / dt
          + (road_load(car, v0 / 2 + (v1 + 0.05) / 2) - road_load(car, (v0 + v1) / 2)), rtol=1e-9)
    harder = evopt.simulate(car, trip(np.array([0.0, dt]), np.array([v0, v1 - 0.05])))
    assert harder.steps.wheel_force_n.iloc[1] < 0 and harder.regen_j > 0


CYCLES = ["wltc_3b", "udds", "hwfet", "us06", "tsdc_42648"]


@pytest.mark.parametrize("cycle", CYCLES)
def test_work_energy_balance_all_cars(cars, cycle):
    # Work-energy theorem on the driven trace, integrated here from the trip and the car's constants
    # (not from the model's force columns): sum F_wheel vbar dt = sigma m (v_N^2 - v_0^2) / 2 + road-load
    # and grade work. A wrong mean speed, a missing sigma or a force law on the wrong speed breaks it.
    trip_ = evopt.load_cycle(cycle)
    dt = np.diff(trip_.time_s.to_numpy())
    theta = np.arctan(0.5 * (trip_.grade.to_numpy()[1:] + trip_.grade.to_numpy()[:-1]))
    for veh in cars:
        res = evopt.simulate(veh, trip_)
        steps = res.steps
        v = steps.speed_mps.to_numpy()
        vbar = 0.5 * (v[1:] + v[:-1])
        on = vbar > 0
        resist = on * veh.mass_kg * G * (np.cos(theta) * veh.f_rc * (1 + 3.6 * vbar / 100) + np.sin(theta)) \
            + on * 0.5 * veh.air_density_kgpm3 * veh.drag_coef * veh.frontal_area_m2 * vbar ** 2
        expected = 0.5 * veh.sigma * veh.mass_kg * (v[-1] ** 2 - v[0] ** 2) + np.sum(resist * vbar * dt)
        wheel = np.sum(steps.wheel_force_n.to_numpy()[1:] * vbar * dt)
        close(wheel / J_PER_KWH, expected / J_PER_KWH, atol=1e-9)


def _fast_launch():
    return trip(np.arange(0, 31.0), np.interp(np.arange(0, 31.0), [0, 2, 30], [0, 100 / 3.6, 100 / 3.6]))


def test_trace_miss_stays_inside_the_envelope(cars):
    for veh in cars:
        res = evopt.simulate(veh, _fast_launch())
        s = res.steps
        assert res.trace_miss_count > 0, veh.name
        traction = s.motor_torque_nm > 0
        assert (s.motor_torque_nm[traction] <= s.motor_torque_limit_nm[traction] * (1 + 1e-12)).all()
        assert (s.speed_mps <= s.speed_ref_mps + 1e-12).all()
        assert (s.region[s.trace_miss] != "idle").all()
        # after the miss the car catches the trace again and then follows it
        assert s.speed_mps.iloc[-1] == pytest.approx(100 / 3.6, rel=1e-12), veh.name


def test_top_speed_is_never_exceeded():
    i3 = evopt.load_vehicle("bmw-i3-120ah")
    t = np.arange(0, 200.0)
    v = np.minimum(t * 1.5, 180 / 3.6)
    res = evopt.simulate(i3, trip(t, v))
    assert res.steps.speed_mps.max() <= i3.top_speed_mps * (1 + 1e-12)
    close(res.max_shortfall_mps, 180 / 3.6 - i3.top_speed_mps, rtol=1e-9)


def test_a_climb_beyond_the_motor_stalls(car):
    t = np.arange(0, 20.0)
    res = evopt.simulate(car, trip(t, np.full_like(t, 5.0), grade=0.9))
    assert res.steps.speed_mps.iloc[-1] < 0.5
    s = res.steps
    traction = s.motor_torque_nm > 0
    assert (s.motor_torque_nm[traction] <= s.motor_torque_limit_nm[traction] * (1 + 1e-12)).all()


def test_fwd_regenerates_more_than_rwd_and_4wd_most(car):
    t = np.arange(0, 11.0)
    braking = trip(t, np.linspace(100 / 3.6, 20 / 3.6, t.size))
    regen = {tr: evopt.simulate(car.replace(traction=tr), braking).regen_j for tr in ("FWD", "RWD", "4WD")}
    assert regen["4WD"] > regen["FWD"] > regen["RWD"] > 0
    # constant deceleration d: shares are front = s0 + d h/(g L) and 1 - front (envelope not binding)
    d = (80 / 3.6) / 10
    front = car.front_static_share + d * car.cg_height_m / (G * car.wheelbase_m)
    close(regen["FWD"] / regen["RWD"], front / (1 - front), rtol=1e-12)
    close(regen["FWD"] / regen["4WD"], front, rtol=1e-12)


def test_regen_first_blending(car):
    t = np.arange(0, 11.0)
    braking = trip(t, np.linspace(100 / 3.6, 20 / 3.6, t.size))
    axle = evopt.simulate(car, braking)
    series = evopt.simulate(car.replace(brake_blending="regen_first"), braking)
    full = evopt.simulate(car.replace(traction="4WD"), braking)
    # 2.2 m/s^2 is within the front axle's grip (mu N_front / m ~ 5 m/s^2): all of it regenerates
    close(series.regen_j, full.regen_j, rtol=1e-12)
    assert series.regen_j > axle.regen_j


def test_regen_is_capped_by_the_envelope_and_cut_off(car):
    weak = car.replace(motor_max_power_w=10e3, traction="4WD")
    t = np.arange(0, 6.0)
    res = evopt.simulate(weak, trip(t, np.linspace(120 / 3.6, 60 / 3.6, t.size)))
    s = res.steps.iloc[1:]
    cap = s.motor_torque_limit_nm * s.motor_speed_radps / weak.eta_mech
    np.testing.assert_allclose(s.regen_power_w, cap, rtol=1e-12)
    slow = evopt.simulate(car, trip(np.arange(0, 4.0), np.array([0.9, 0.6, 0.3, 0.0])))
    assert slow.regen_j == 0 and slow.friction_brake_j > 0


def test_real_dt_from_the_time_column(car):
    t = np.array([0.0, 0.3, 1.0, 1.1, 2.5, 4.0, 7.0])
    v = 70 / 3.6
    res = evopt.simulate(car, trip(t, np.full_like(t, v)))
    close(res.energy_j, (road_load(car, v) * v / eta(car) + car.aux_power_w) * 7.0, rtol=1e-12)


def test_standing_still_costs_only_the_auxiliary_load(car):
    t = np.arange(0, 61.0)
    res = evopt.simulate(car, trip(t, np.zeros_like(t), grade=0.05))
    close(res.energy_j, car.aux_power_w * 60, rtol=1e-15)
    assert res.distance_m == 0 and math.isnan(res.kwh_per_km)


@pytest.mark.parametrize("blending", ["axle_load", "regen_first"])
def test_vectorised_model_equals_the_per_step_loop(cars, blending):
    trips = [evopt.load_cycle(c) for c in CYCLES] + [_fast_launch()]
    for veh in cars:
        veh = veh.replace(brake_blending=blending)
        for trip_ in trips:
            trip_ = evopt.as_trip(trip_)
            arrays = [trip_[c].to_numpy() for c in ("time_s", "speed_mps", "grade", "wind_mps")]
            fast = simulate_arrays(veh, *arrays)
            slow = simulate_loop(veh, *arrays)
            np.testing.assert_allclose(fast.arrays["speed_mps"], slow["speed_mps"], rtol=0, atol=1e-9)
            for key in ("energy_j", "distance_m", "regen_j", "friction_brake_j", "traction_j"):
                close(getattr(fast, key), slow[key], rtol=1e-9, atol=1e-6)
            assert fast.trace_miss_count == slow["trace_miss_count"]


def test_steps_table_and_totals(wltc):
    res = evopt.simulate("bmw-i3-120ah", wltc)
    s = res.steps
    assert len(s) == len(wltc)
    for col in ("speed_mps", "distance_m", "accel_mps2", "wheel_force_n", "wheel_torque_nm", "wheel_power_w",
                "motor_speed_radps", "motor_torque_nm", "region", "regen_power_w", "friction_brake_power_w",
                "battery_power_w", "trace_miss"):
        assert col in s.columns
    assert set(s.region.cat.categories) == {"idle", "constant_torque", "constant_power", "regen", "friction"}
    assert {"constant_torque", "constant_power", "regen"} <= set(s.region.unique())
    close(float((s.battery_power_w * s.dt_s).sum()), res.energy_j, rtol=1e-12)
    totals = res.totals()
    close(totals["kwh_per_km"], totals["energy_kwh"] / totals["distance_km"], rtol=1e-15)


def test_simulate_many_equals_simulate(cars, wltc):
    many = evopt.simulate_many([(veh, wltc) for veh in cars] + [("bmw-i3-120ah", "udds")])
    for veh, res in zip(cars, many):
        assert res.energy_j == evopt.simulate(veh, wltc).energy_j
    assert many[-1].energy_j == evopt.simulate("bmw-i3-120ah", "udds").energy_j
    table = evopt.totals_table(many)
    assert len(table) == len(cars) + 1 and "kwh_per_km" in table


def test_operating_point_losses_in_closed_form(car):
    # cruise at 60 km/h on level road: battery = shaft power + standby + copper (T^2) + iron (w^2) + aux,
    # each written out here from the motor's rating and the loss shares
    veh = car.replace(drivetrain_losses="operating_point", loss_copper_share=0.08, loss_iron_share=0.02,
                      loss_standby_share=0.001)
    t = np.arange(0, 301.0)
    v = 60 / 3.6
    res = evopt.simulate(veh, trip(t, np.full_like(t, v)))
    force = road_load(veh, v, 0.0)
    torque = force * veh.wheel_radius_m / (veh.gear_ratio * veh.eta_mech)
    w = v / veh.wheel_radius_m * veh.gear_ratio
    w_max = veh.top_speed_mps / veh.wheel_radius_m * veh.gear_ratio
    loss = veh.motor_max_power_w * (0.001 + 0.08 * (torque / veh.motor_max_torque_nm) ** 2 + 0.02 * (w / w_max) ** 2)
    expected = (torque * w + loss + veh.aux_power_w) * 300.0
    close(res.energy_j, expected, rtol=1e-12)
    # in regeneration the losses are drawn too: the battery gets the shaft power less them
    down = evopt.simulate(veh, trip(t, np.full_like(t, v), grade=-0.06))
    assert down.energy_j < 0 and down.regen_j > 0


def test_losses_are_positive_at_every_operating_point():
    from evopt.vehicles.losses import motor_loss_w

    i3 = evopt.load_vehicle("bmw-i3-120ah")
    torque = np.linspace(-250, 250, 41)[:, None]
    w = np.linspace(0, i3.motor_max_speed_radps, 30)[None, :]
    loss = motor_loss_w(i3, torque, w)
    assert (loss >= 0).all()
    # efficiency at a mid-load cruise point of the i3 (60 N m at 70 km/h) is that of a PM drive: 0.93-0.97
    w70 = 70 / 3.6 / i3.wheel_radius_m * i3.gear_ratio
    eff = 60 * w70 / (60 * w70 + float(motor_loss_w(i3, np.array(60.0), np.array(w70))))
    assert 0.93 < eff < 0.97


def test_two_motor_losses_in_closed_form():
    """A secondary motor idle at part load: below the primary's torque only the primary's losses,
    at its own rating; above, both. Written out from the shares here, and against the loop model."""
    from evopt.vehicles._reference import _loss
    from evopt.vehicles.losses import motor_loss_w

    one = evopt.load_vehicle("tesla-model3-lr-awd").replace(secondary_motor_share=None)
    two = one.replace(secondary_motor_share=0.4)
    P, T, wm = one.motor_max_power_w, one.motor_max_torque_nm, one.motor_max_speed_radps
    c_cu, c_fe, c_sb = one.loss_copper_share, one.loss_iron_share, one.loss_standby_share
    w = 0.3 * wm
    # cruise: 100 N m, under the primary's 0.6 T; the primary is rated 0.6 P and 0.6 T
    cruise = 0.6 * P * (c_sb + c_cu * (100 / (0.6 * T)) ** 2 + c_fe * 0.3 ** 2)
    close(float(motor_loss_w(two, np.array(100.0), np.array(w))), cruise, rtol=1e-12)
    # full torque: the primary at its limit, the secondary with the rest (0.4 T), both excited
    full = (0.6 * P * (c_sb + c_cu + c_fe * 0.09)) + (0.4 * P * (c_sb + c_cu + c_fe * 0.09))
    close(float(motor_loss_w(two, np.array(T), np.array(w))), full, rtol=1e-12)
    # at cruise the idle secondary saves its standby and iron losses against one motor of the sum
    assert float(motor_loss_w(two, np.array(20.0), np.array(w))) < float(motor_loss_w(one, np.array(20.0), np.array(w)))
    rng = np.random.default_rng(7)
    for tq, sp in zip(rng.uniform(-T, T, 50), rng.uniform(0, wm, 50)):
        close(float(motor_loss_w(two, np.array(tq), np.array(sp))), _loss(two, float(tq), float(sp)), rtol=1e-12)
    with pytest.raises(evopt.InputError, match="secondary_motor_share"):
        one.replace(secondary_motor_share=1.0)


def test_recuperation_limit_and_its_taper_at_high_charge(car):
    # 8 % downhill at 90 km/h: the wheels could give back far more than 5 kW
    t = np.arange(0, 121.0)
    down = trip(t, np.full_like(t, 25.0), grade=-0.08)
    free = evopt.simulate(car, down)
    capped = evopt.simulate(car.replace(regen_max_w=5e3), down)
    steps = capped.steps.iloc[1:]
    assert free.steps.regen_power_w.iloc[1:].min() > 5e3 / car.eta_mech
    np.testing.assert_allclose(steps.regen_power_w, 5e3 / car.eta_mech, rtol=1e-12)  # the limit, at the shaft
    assert capped.friction_brake_j > free.friction_brake_j
    # the taper: the share at each step's state of charge, consistent with the energy recuperated so far
    veh = car.replace(regen_max_w=5e3, regen_taper_start_soc=0.8, regen_taper_end_soc=1.0, battery_usable_j=5 * 3.6e6)
    res = evopt.simulate(veh, down, soc_start=0.9)
    p = res.steps.battery_power_w.to_numpy()[1:]
    soc = 0.9 - np.concatenate([[0.0], np.cumsum(p * np.diff(t))[:-1]]) / veh.battery_usable_j
    expected = 5e3 * np.clip((1.0 - soc) / 0.2, 0, 1) / car.eta_mech
    np.testing.assert_allclose(res.steps.regen_power_w.to_numpy()[1:], expected, rtol=1e-6)
    assert res.regen_j < capped.regen_j
    with pytest.raises(evopt.InputError, match="soc_start needs the usable battery energy"):
        evopt.simulate(car.replace(regen_max_w=5e3, regen_taper_start_soc=0.8), down, soc_start=0.9)
    with pytest.raises(evopt.InputError, match="regen_taper_start_soc .* needs regen_max_w"):
        car.replace(regen_taper_start_soc=0.8)
