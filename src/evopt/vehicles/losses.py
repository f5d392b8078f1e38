"""Drivetrain losses by operating point and the auxiliary (HVAC) load: what the battery pays beyond the wheels.

Both are pure functions of a [`Vehicle`][evopt.vehicles.vehicle.Vehicle] and arrays; their default
coefficients are measured on the BMW i3 logs bundled with evopt (``SHARED_DEFAULTS``, docs/real-data.md).
"""

from __future__ import annotations

import numpy as np

from .vehicle import Vehicle


def motor_loss_w(veh: Vehicle, torque_nm: np.ndarray, speed_radps: np.ndarray) -> np.ndarray:
    """Motor and inverter losses at an operating point [W] (``drivetrain_losses="operating_point"``).

    P_loss = c_sb P_max [w > 0] + k_cu T^2 + k_fe w^2, the copper (T^2) and iron and switching (w^2)
    losses of a permanent-magnet drive, with the coefficients scaled to the motor's rating:
    k_cu = c_cu P_max / T_max^2 (copper loss at full torque as a share of P_max) and
    k_fe = c_fe P_max / w_max^2 (speed losses at top speed as a share of P_max). The shares are
    `evopt.vehicles.vehicle.SHARED_DEFAULTS` (``loss_*_share``), measured on the BMW i3 logs bundled
    with evopt (motor torque, motor speed and battery power at 10 Hz; docs/real-data.md).

    With ``secondary_motor_share`` s (two motors, torque referred to the common reduction), the
    primary motor (rating (1 - s) P_max, (1 - s) T_max) carries the torque up to its limit and the
    secondary the rest; the secondary's standby and iron losses count only while it carries torque.
    """
    torque_nm = np.asarray(torque_nm, dtype=float)
    spinning = np.asarray(speed_radps) > 0
    s = veh.secondary_motor_share
    if s is None:
        return _drive_unit_loss_w(veh, 1.0, torque_nm, speed_radps, spinning)
    t_primary_max = (1.0 - s) * veh.motor_max_torque_nm
    t_primary = np.clip(torque_nm, -t_primary_max, t_primary_max)
    t_secondary = torque_nm - t_primary
    return (_drive_unit_loss_w(veh, 1.0 - s, t_primary, speed_radps, spinning)
            + _drive_unit_loss_w(veh, s, t_secondary, speed_radps, spinning & (t_secondary != 0)))


def _drive_unit_loss_w(veh: Vehicle, share: float, torque_nm: np.ndarray, speed_radps: np.ndarray,
                       excited: np.ndarray) -> np.ndarray:
    """Losses of a motor rated at ``share`` of the vehicle's power and torque [W]."""
    p_max = share * veh.motor_max_power_w
    k_cu = veh.loss_copper_share * p_max / (share * veh.motor_max_torque_nm) ** 2
    k_fe = veh.loss_iron_share * p_max / veh.motor_max_speed_radps ** 2
    return np.where(excited, veh.loss_standby_share * p_max + k_fe * speed_radps ** 2, 0.0) + k_cu * torque_nm ** 2


def hvac_power_w(veh: Vehicle, ambient_c: np.ndarray | float) -> np.ndarray | float:
    """Heating and air conditioning power at an ambient temperature [W] (a base load plus heating
    below ``hvac_heat_below_c`` and cooling above ``hvac_cool_above_c``, linear in the degrees)."""
    t = np.asarray(ambient_c, dtype=float)
    return (veh.hvac_base_w + veh.hvac_heating_w_per_k * np.maximum(veh.hvac_heat_below_c - t, 0.0)
            + veh.hvac_cooling_w_per_k * np.maximum(t - veh.hvac_cool_above_c, 0.0))


def regen_share_at_soc(veh: Vehicle, soc: np.ndarray | float) -> np.ndarray | float:
    """Share of ``regen_max_w`` the battery accepts at a state of charge (0-1): 1 below
    ``regen_taper_start_soc``, falling linearly to 0 at ``regen_taper_end_soc`` (a full battery
    takes no charge). Without a taper start, always 1."""
    if veh.regen_taper_start_soc is None:
        return np.ones_like(np.asarray(soc, dtype=float))
    a, b = veh.regen_taper_start_soc, veh.regen_taper_end_soc
    return np.clip((b - np.asarray(soc, dtype=float)) / (b - a), 0.0, 1.0)
