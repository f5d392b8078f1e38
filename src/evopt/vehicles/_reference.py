"""A plain per-step Python loop of the drivetrain model, written apart from ``drivetrain``.

It is the model as the thesis's flowchart (Fig. 3.2) states it, one step at a time with scalar
math and no shared helpers, so that it can serve twice: as the independent second
implementation the tests compare [`evopt.simulate`][evopt.simulate] against, and as the straightforward
baseline the benchmark measures the vectorised version's speed-up on.
"""

from __future__ import annotations

import math

import numpy as np

from ..units import G_MPS2
from .vehicle import Vehicle


def simulate_loop(veh: Vehicle, time_s: np.ndarray, speed_mps: np.ndarray, grade: np.ndarray,
                  wind_mps: np.ndarray) -> dict[str, float | np.ndarray]:
    """Per-step simulation; returns totals [J, m] and the actual speed trace [m/s]."""
    r, ig = veh.wheel_radius_m, veh.gear_ratio
    n = len(time_s)
    v = [float(speed_mps[0])] + [0.0] * (n - 1)
    energy = distance = regen = friction = traction_work = 0.0
    misses = 0
    shortfall_max = 0.0
    for k in range(n - 1):
        dt = float(time_s[k + 1] - time_s[k])
        theta = math.atan(0.5 * (grade[k] + grade[k + 1]))
        cos_t, sin_t = math.cos(theta), math.sin(theta)
        wind = 0.5 * (wind_mps[k] + wind_mps[k + 1])
        v0, target = v[k], float(speed_mps[k + 1])
        v1 = _speed_reached(veh, v0, target, dt, cos_t, sin_t, wind)
        v[k + 1] = v1
        if target - v1 > 1e-9 * max(1.0, target):
            misses += 1
            shortfall_max = max(shortfall_max, target - v1)
        f, vb = _forces(veh, v0, v1, dt, cos_t, sin_t, wind)
        if target - v1 > 1e-9 * max(1.0, target) and f > 0.0:
            f = min(f, _torque_limit(veh, vb / r * ig) * ig * veh.eta_mech / r)  # a stall: the limit
        distance += vb * dt
        p_batt, p_regen, p_friction, p_traction = _step_power(veh, f, vb, (v1 - v0) / dt, cos_t)
        regen += p_regen * dt
        friction += p_friction * dt
        traction_work += p_traction * dt
        energy += (p_batt + veh.aux_power_w) * dt
    return {
        "energy_j": energy, "distance_m": distance, "regen_j": regen, "friction_brake_j": friction,
        "traction_j": traction_work, "trace_miss_count": misses, "max_shortfall_mps": shortfall_max,
        "speed_mps": np.array(v),
    }


def _forces(veh: Vehicle, v0: float, v1: float, dt: float, cos_t: float, sin_t: float, wind: float
            ) -> tuple[float, float]:
    """The wheel force of a step [N] and its mean speed [m/s]."""
    m, g = veh.mass_kg, G_MPS2
    vb = 0.5 * (v0 + v1)
    if vb <= 0.0:
        return 0.0, vb
    air = vb + wind
    if veh.has_coastdown:  # F = A + B v + C v^2, written out separately
        rolling = (veh.road_load_a_n + veh.road_load_b_n_per_mps * vb) * cos_t
        aero = veh.road_load_c_n_per_mps2 * air * abs(air)
    else:
        rolling = m * g * veh.f_rc * (1 + 3.6 * vb / 100) * cos_t
        aero = 0.5 * veh.f_aero * air * abs(air)
    return veh.sigma * m * (v1 - v0) / dt + rolling + aero + m * g * sin_t, vb


def _torque_limit(veh: Vehicle, w_m: float) -> float:
    t_max, p_max = veh.motor_max_torque_nm, veh.motor_max_power_w
    return t_max if w_m * t_max <= p_max else p_max / w_m


def _fits(veh: Vehicle, v0: float, v1: float, dt: float, cos_t: float, sin_t: float, wind: float,
          slack: float = 1e-9) -> bool:
    """Whether the motor can take the step from v0 to v1."""
    if v1 > veh.top_speed_mps * (1 + slack):
        return False
    f, vb = _forces(veh, v0, v1, dt, cos_t, sin_t, wind)
    if f <= 0.0:
        return True
    w_m = vb / veh.wheel_radius_m * veh.gear_ratio
    return f * veh.wheel_radius_m / (veh.gear_ratio * veh.eta_mech) <= _torque_limit(veh, w_m) * (1 + slack)


def _speed_reached(veh: Vehicle, v0: float, target: float, dt: float, cos_t: float, sin_t: float,
                   wind: float) -> float:
    """The target speed if the motor can reach it, else the fastest it can (bisection), else a stop."""
    if _fits(veh, v0, target, dt, cos_t, sin_t, wind):
        return target
    if not _fits(veh, v0, 0.0, dt, cos_t, sin_t, wind, 0.0):
        return 0.0
    lo, hi = 0.0, target  # bisection on the speed reached (lo always feasible)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _fits(veh, v0, mid, dt, cos_t, sin_t, wind, 0.0):
            lo = mid
        else:
            hi = mid
    return lo


def _step_power(veh: Vehicle, f: float, vb: float, a: float, cos_t: float) -> tuple[float, float, float, float]:
    """A step's battery power without the auxiliaries, its recuperated, friction-braked and traction power [W]."""
    m, g, r, ig = veh.mass_kg, G_MPS2, veh.wheel_radius_m, veh.gear_ratio
    eta = veh.eta_motor * veh.eta_mech * veh.eta_batt
    p_wheel = f * vb
    w_m = vb / r * ig
    constant = veh.drivetrain_losses == "constant"
    chain = veh.drivetrain_losses == "chain"
    if f > 0.0:
        t_m = f * r / (ig * veh.eta_mech)
        if chain:
            return p_wheel / veh.eta_traction, 0.0, 0.0, p_wheel
        return (p_wheel / eta if constant else t_m * w_m + _loss(veh, t_m, w_m)), 0.0, 0.0, p_wheel
    if f < 0.0:
        front = min(1.0, max(0.0, veh.front_static_share - a * veh.cg_height_m / (g * veh.wheelbase_m)))
        share = {"FWD": front, "RWD": 1.0 - front, "4WD": 1.0}[veh.traction]
        braking = -p_wheel
        if veh.brake_blending == "axle_load":
            driven = share * braking
        else:
            driven = min(braking, veh.tyre_road_mu * share * m * g * cos_t * vb)
        p_regen = min(driven, _torque_limit(veh, w_m) * w_m / veh.eta_mech) if vb >= veh.regen_min_speed_mps else 0.0
        t_m = -p_regen * veh.eta_mech / w_m if w_m > 0 else 0.0
        if chain:
            p_batt = -p_regen * veh.eta_regen
        else:
            p_batt = -p_regen * eta if constant else -p_regen * veh.eta_mech + _loss(veh, t_m, w_m)
        return p_batt, p_regen, braking - p_regen, 0.0
    return (0.0 if (constant or chain) else _loss(veh, 0.0, w_m)), 0.0, 0.0, 0.0


def _loss(veh, torque: float, w: float) -> float:
    """Motor and inverter losses at one operating point, written out (evopt.vehicles.losses.motor_loss_w)."""
    w_max = veh.top_speed_mps / veh.wheel_radius_m * veh.gear_ratio
    s = veh.secondary_motor_share
    # (share of the rating, torque carried, excited) per motor; the primary takes torque first
    if s is None:
        units = [(1.0, torque, w > 0.0)]
    else:
        t1_max = (1.0 - s) * veh.motor_max_torque_nm
        t1 = max(-t1_max, min(t1_max, torque))
        units = [(1.0 - s, t1, w > 0.0), (s, torque - t1, w > 0.0 and torque != t1)]
    total = 0.0
    for share, t, excited in units:
        p = share * veh.motor_max_power_w
        total += veh.loss_copper_share * p * (t / (share * veh.motor_max_torque_nm)) ** 2
        if excited:
            total += p * (veh.loss_standby_share + veh.loss_iron_share * (w / w_max) ** 2)
    return total
