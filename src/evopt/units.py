"""Physical constants and the unit conversions used at the edges (files, CLI, tables).

Inside evopt every quantity is SI (m, s, kg, N, W, J, rad/s). kWh, km, km/h and kW appear only
in names that say so (``energy_kwh``, ``speed_kph``, ``slot_kw``).
"""

from __future__ import annotations

import math

G_MPS2 = 9.80665  #: standard gravity [m/s^2]
J_PER_KWH = 3.6e6  #: [J/kWh]
M_PER_KM = 1000.0
MPS_PER_KPH = 1.0 / 3.6
RADPS_PER_RPM = 2.0 * math.pi / 60.0

#: suffix of a key in a file -> (SI suffix, factor to SI). ``motor_max_power_kw = 125`` in a
#: vehicle file becomes ``motor_max_power_w = 125000``.
SUFFIX_TO_SI: dict[str, tuple[str, float]] = {
    "_kw": ("_w", 1e3),
    "_kwh": ("_j", J_PER_KWH),
    "_kph": ("_mps", MPS_PER_KPH),
    "_km": ("_m", M_PER_KM),
    "_rpm": ("_radps", RADPS_PER_RPM),
}


def key_to_si(key: str, value: float) -> tuple[str, float]:
    """Map a unit-suffixed key and its value to the SI key and value (unchanged if already SI)."""
    for suffix, (si_suffix, factor) in SUFFIX_TO_SI.items():
        if key.endswith(suffix):
            return key[: -len(suffix)] + si_suffix, float(value) * factor
    return key, value
