"""Writes coastdown.csv: the closed-form coast-down of the instance's car (no evopt import).

sigma m dv/dt = -(a0 + a1 v + a2 v^2), a0 = m g f_rc, a1 = 0.036 a0, a2 = 0.5 rho C_d A_f, has
v(t) = (sqrt(D) tan(atan((2 a2 v0 + a1)/sqrt(D)) - t sqrt(D)/(2 sigma m)) - a1) / (2 a2), D = 4 a0 a2 - a1^2.
"""
import math

g, m, sigma, f_rc, f_aero = 9.80665, 1445.0, 1.05, 0.004, 1.2 * 0.29 * 2.38
a0 = m * g * f_rc
a1 = 0.036 * a0
a2 = 0.5 * f_aero
D = 4 * a0 * a2 - a1 * a1
v0 = 100 / 3.6
phi0 = math.atan((2 * a2 * v0 + a1) / math.sqrt(D))
with open("coastdown.csv", "w") as f:
    f.write("time_s,speed_mps\n")
    for i in range(241):  # 120 s at 0.5 s
        t = 0.5 * i
        v = (math.sqrt(D) * math.tan(phi0 - t * math.sqrt(D) / (2 * sigma * m)) - a1) / (2 * a2)
        f.write(f"{t:.1f},{v:.15g}\n")
