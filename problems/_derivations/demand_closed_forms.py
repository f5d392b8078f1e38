"""Closed form of demand_profile_vs_per_trip (no evopt import).

Two constant-speed trips of 600 s with the generic car (generic-compact-ev.toml): 40 and 100 km/h.
At constant speed the battery power is F v / eta + P_aux with F the road load, so kWh/km is closed
form. "per_trip" = total energy / total distance; "profile" = the mean trip, a constant 70 km/h.
"""
g = 9.80665
m = 1478.5 + 100.0
f_rc, f_aero = 0.004, 1.2 * 0.29 * 2.33
eta = 0.90 * 0.97 * 0.97
aux = 750.0


def energy_kwh(v, seconds=600.0):
    force = m * g * f_rc * (1 + 0.036 * v) + 0.5 * f_aero * v * v
    return (force * v / eta + aux) * seconds / 3.6e6


v1, v2 = 40 / 3.6, 100 / 3.6
per_trip = (energy_kwh(v1) + energy_kwh(v2)) / ((v1 + v2) * 600 / 1000)
vm = 0.5 * (v1 + v2)
profile = energy_kwh(vm) / (vm * 600 / 1000)
print("per_trip kWh/km", per_trip, "x 150 km", 150 * per_trip)
print("profile  kWh/km", profile, "x 150 km", 150 * profile)
