"""Hand-worked references of the closed-form drivetrain instances (no evopt import).

Run: python problems/_derivations/drivetrain_closed_forms.py; the printed numbers are the ones in
drivetrain_cruise_80kph, drivetrain_coast_step, drivetrain_trace_miss and drivetrain_fwd_rwd_regen.
"""
import math

g = 9.80665
m, sigma, f_rc, rho, cd, area = 1445.0, 1.05, 0.004, 1.2, 0.29, 2.38
f_aero = rho * cd * area
eta = 0.90 * 0.97 * 0.97
aux, r, ig, t_max, p_max = 750.0, 0.35, 9.665, 250.0, 125000.0
a0, a1, a2 = m * g * f_rc, m * g * f_rc * 0.036, 0.5 * f_aero

# cruise at 80 km/h for 600 s
v = 80 / 3.6
force = a0 + a1 * v + a2 * v * v
print("cruise: energy_kwh", (force * v / eta + aux) * 600 / 3.6e6, "distance_km", v * 600 / 1000)


def step_at_force(v0, force, dt=1.0):
    """v1 with sigma m (v1 - v0)/dt + a0 + a1 vb + a2 vb^2 = force, vb = (v0 + v1)/2."""
    qa, qb, qc = a2, 2 * sigma * m / dt + a1, a0 - 2 * sigma * m * v0 / dt - force
    vb = (-qb + math.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa)
    return 2 * vb - v0


print("coast step: v1_kph", step_at_force(100 / 3.6, 0.0) * 3.6, "energy_kwh", aux / 3.6e6)
f_ct = t_max * ig * 0.97 / r
v1 = step_at_force(0.0, f_ct)
v2 = step_at_force(v1, f_ct)
print("trace miss: v(1)", v1, "v(2)", v2, "base speed", p_max / t_max * r / ig)
x = 2.0 * 0.55 / (g * 2.57)
print("fwd/rwd regen ratio", (0.5 + x) / (0.5 - x))

# climb at 50 km/h for 300 s up a constant 5 % grade (rise over run): theta = atan(0.05); the normal load
# carries the rolling resistance, the slope's component of the weight is the grade force
v, theta = 50 / 3.6, math.atan(0.05)
force = m * g * math.cos(theta) * f_rc * (1 + 0.036 * v) + a2 * v * v + m * g * math.sin(theta)
print("climb 5 %: energy_kwh", (force * v / eta + aux) * 300 / 3.6e6, "distance_km", v * 300 / 1000,
      "climb_m", v * 300 * math.sin(theta), "force_n", force)
