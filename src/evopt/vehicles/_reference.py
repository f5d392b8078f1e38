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
    m, g = veh.mass_kg, G_MPS2
    r, ig = veh.wheel_radius_m, veh.gear_ratio
    t_max, p_max = veh.motor_max_torque_nm, veh.motor_max_power_w
    eta = veh.eta_motor * veh.eta_mech * veh.eta_batt
    n = len(time_s)
    v = [float(speed_mps[0])] + [0.0] * (n - 1)
    energy = distance = regen = friction = traction_work = 0.0
    misses = 0
    shortfall_max = 0.0

    def forces(v0: float, v1: float, dt: float, cos_t: float, sin_t: float, wind: float) -> tuple[float, float]:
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
        f = veh.sigma * m * (v1 - v0) / dt + rolling + aero + m * g * sin_t
        return f, vb

    def torque_limit(w_m: float) -> float:
        return t_max if w_m * t_max <= p_max else p_max / w_m

    def fits(v0: float, v1: float, dt: float, cos_t: float, sin_t: float, wind: float,
             slack: float = 1e-9) -> bool:
        if v1 > veh.top_speed_mps * (1 + slack):
            return False
        f, vb = forces(v0, v1, dt, cos_t, sin_t, wind)
        if f <= 0.0:
            return True
        w_m = vb / r * ig
        return f * r / (ig * veh.eta_mech) <= torque_limit(w_m) * (1 + slack)

    for k in range(n - 1):
        dt = float(time_s[k + 1] - time_s[k])
        theta = math.atan(0.5 * (grade[k] + grade[k + 1]))
        cos_t, sin_t = math.cos(theta), math.sin(theta)
        wind = 0.5 * (wind_mps[k] + wind_mps[k + 1])
        v0, target = v[k], float(speed_mps[k + 1])
        if fits(v0, target, dt, cos_t, sin_t, wind):
            v1 = target
        elif not fits(v0, 0.0, dt, cos_t, sin_t, wind, 0.0):
            v1 = 0.0
        else:
            lo, hi = 0.0, target  # bisection on the speed reached (lo always feasible)
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                if fits(v0, mid, dt, cos_t, sin_t, wind, 0.0):
                    lo = mid
                else:
                    hi = mid
            v1 = lo
        v[k + 1] = v1
        if target - v1 > 1e-9 * max(1.0, target):
            misses += 1
            shortfall_max = max(shortfall_max, target - v1)
        f, vb = forces(v0, v1, dt, cos_t, sin_t, wind)
        if target - v1 > 1e-9 * max(1.0, target) and f > 0.0:
            f = min(f, torque_limit(vb / r * ig) * ig * veh.eta_mech / r)  # a stall: the limit
        distance += vb * dt
        p_wheel = f * vb
        w_m = vb / r * ig
        constant = veh.drivetrain_losses == "constant"
        chain = veh.drivetrain_losses == "chain"
        if f > 0.0:
            t_m = f * r / (ig * veh.eta_mech)
            if chain:
                p_batt = p_wheel / veh.eta_traction
            else:
                p_batt = p_wheel / eta if constant else t_m * w_m + _loss(veh, t_m, w_m)
            traction_work += p_wheel * dt
        elif f < 0.0:
            a = (v1 - v0) / dt
            front = min(1.0, max(0.0, veh.front_static_share - a * veh.cg_height_m / (g * veh.wheelbase_m)))
            share = {"FWD": front, "RWD": 1.0 - front, "4WD": 1.0}[veh.traction]
            braking = -p_wheel
            if veh.brake_blending == "axle_load":
                driven = share * braking
            else:
                driven = min(braking, veh.tyre_road_mu * share * m * g * cos_t * vb)
            p_regen = min(driven, torque_limit(w_m) * w_m / veh.eta_mech) if vb >= veh.regen_min_speed_mps else 0.0
            regen += p_regen * dt
            friction += (braking - p_regen) * dt
            t_m = -p_regen * veh.eta_mech / w_m if w_m > 0 else 0.0
            if chain:
                p_batt = -p_regen * veh.eta_regen
            else:
                p_batt = -p_regen * eta if constant else -p_regen * veh.eta_mech + _loss(veh, t_m, w_m)
        else:
            p_batt = 0.0 if (constant or chain) else _loss(veh, 0.0, w_m)
        energy += (p_batt + veh.aux_power_w) * dt
    return {
        "energy_j": energy, "distance_m": distance, "regen_j": regen, "friction_brake_j": friction,
        "traction_j": traction_work, "trace_miss_count": misses, "max_shortfall_mps": shortfall_max,
        "speed_mps": np.array(v),
    }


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
