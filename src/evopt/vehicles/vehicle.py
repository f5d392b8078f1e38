"""The [`Vehicle`][evopt.vehicles.vehicle.Vehicle] description, the bundled vehicle library and vehicle files.

A vehicle is a flat, validated record of SI quantities. The five thesis cars ship as TOML files
under ``evopt/data/vehicles/``, each value with its public source; parameters that no public
source gives (efficiencies, sigma, f_rc, CG height) take the shared defaults of
`SHARED_DEFAULTS`, the same for every car, so that no car carries a fudge factor.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..checks import is_number
from ..errors import InputError
from ..units import G_MPS2, J_PER_KWH, M_PER_KM, key_to_si

Traction = Literal["FWD", "RWD", "4WD"]
TRACTIONS: tuple[str, ...] = ("FWD", "RWD", "4WD")
BrakeBlending = Literal["axle_load", "regen_first"]
DrivetrainLosses = Literal["chain", "operating_point", "constant"]
DRIVETRAIN_LOSSES: tuple[str, ...] = ("chain", "operating_point", "constant")
BRAKE_BLENDINGS: tuple[str, ...] = ("axle_load", "regen_first")

#: Values no public source gives for a particular car, shared by every bundled car.
#: Each is a textbook figure, not a fit to Table 3.2 (see docs/drivetrain.md for the references).
SHARED_DEFAULTS: dict[str, float] = {
    # rotational-inertia factor of a single-reduction EV (Ehsani et al., "Modern Electric, Hybrid
    # Electric and Fuel Cell Vehicles", 1.04 + 0.0025 i_g^2 for the ICE case is far too high for a
    # single-speed motor drive; 1.05 is the usual single-reduction figure)
    "sigma": 1.05,
    # rolling-resistance constant of the f_r = f_rc (1 + v[km/h]/100) law, from measured coast-downs:
    # the median of the thesis-form projections (Vehicle.thesis_form) of the 10 US EPA Test Car
    # List road loads bundled with evopt (BMW i3, Nissan Leaf, Tesla Model 3; 0.0064-0.0085). A
    # coast-down includes the tyres and the driveline's own drag, which the model has nowhere else;
    # the tyre alone (EU label class B at the ISO 28580 speed) would give 0.004
    "f_rc": 0.0071,
    # air density at the WLTP test temperature (23 degC, 1 atm): 1.19 kg/m^3, rounded
    "air_density_kgpm3": 1.2,
    # cycle-average efficiencies: motor + inverter, single reduction gear, battery one-way
    "eta_motor": 0.90,
    "eta_mech": 0.97,
    "eta_batt": 0.97,
    # standby draw on the road with HVAC off (12 V systems, pumps, fans, electronics): the median
    # battery power of the bundled BMW i3 logs at standstill with HVAC below 50 W, 378 W (1140 samples,
    # interquartile range 336-487 W); the thesis's 750 W (section 3.5.1) is the reproduction value
    "aux_power_w": 380.0,
    # standby draw on a chassis dynamometer (test-bench mode, evopt.validation): the time term of the
    # "chain" fit over the US EPA population (below); a car on a dyno runs no lights, no infotainment
    "bench_aux_power_w": 96.4,
    # drivetrain_losses = "chain" (the default): wheel-to-battery efficiency of traction (gear, motor,
    # inverter, battery discharge) and of recuperation (the same chain backwards, battery charge
    # acceptance included), each one number for every car: a non-negative least-squares fit of the
    # unadjusted UDDS and HWFET results at the wall of the 365 unflagged rows of the US EPA Test Car List
    # bundled with evopt (battery-electric cars, 25 makes, model years 2011-2023, both cycles, every
    # row its own coast-down road load, test weight, motor rating and driven axles; charger efficiency
    # 0.88 as below; tools/fit_population_defaults.py). Leaving each make out of the fit in turn keeps
    # eta_traction within 0.883-0.913 and eta_regen within 0.682-0.773. Losses that scale with the
    # torque or the motor speed (copper, iron) and a drive standby, with or without the motor rating,
    # the motor kind and the era were tried in the same fit; none lowered the error on makes left out of
    # it by more than 0.1 point on either cycle (the script prints the trials): the car-to-car spread is
    # each car's own efficiency (the same car's UDDS and HWFET errors correlate 0.88), which the
    # prediction interval of an unfitted car reports (evopt.vehicles.population.UNFITTED_SPREAD)
    "eta_traction": 0.8956,
    "eta_regen": 0.7067,
    # the coast-down road load holds at the SAE J1263 reference conditions (20 degC); at another
    # ambient temperature T (simulate(..., ambient_c=...)) rolling resistance (A, B) scales by
    # 1 / (1 + K_t (T - 20)) with the ISO 28580 tyre temperature coefficient K_t = 0.008 /K of
    # passenger-car (C1) tyres, and air drag (C) by the air density, (273.15 + 20) / (273.15 + T)
    "road_load_ref_c": 20.0,
    "tyre_rr_temp_coef_per_k": 0.008,
    # CG height of a passenger car (no car publishes it)
    "cg_height_m": 0.55,
    # regenerative braking fades out below walking pace; below this speed friction brakes only
    "regen_min_speed_mps": 5.0 / 3.6,
    # dry asphalt tyre-road friction, bounds what one axle can brake under "regen_first"
    "tyre_road_mu": 0.9,
    # motor + inverter losses by operating point (drivetrain_losses = "operating_point"), as shares
    # of the motor's rated power: copper loss at full torque, iron and switching loss at top speed,
    # standby while spinning. Measured on the 60 BMW i3 drives bundled with evopt: a non-negative
    # least-squares fit of battery power - logged HVAC power - motor torque x motor speed on
    # 1, T^2, w, w^2 over 755,484 samples at 10 Hz (tools/derive_motor_losses.py): 491 W + 0.151 T^2
    # + 0 w + 0.00210 w^2 [W, N m, rad/s]; the 491 W are the 380 W base load measured at standstill
    # (aux_power_w) and 111 W while the drive runs. Scaled to the i3's 125 kW, 250 N m, 1150 rad/s.
    "loss_copper_share": 0.0755,
    "loss_iron_share": 0.0222,
    "loss_standby_share": 0.00089,
    # HVAC when the ambient temperature is known (simulate(..., ambient_c=...)): zero in the comfort
    # band 18-24 degC, heating below and cooling above it, linear in the degrees (hvac_base_w is 0: the
    # standby draw is aux_power_w, the same with or without HVAC). The slopes are fitted on the only
    # HVAC logs there are, the 59 bundled BMW i3 drives with a working HVAC channel (mean heating +
    # air-conditioning power per drive, weighted by duration, non-negative least squares,
    # tools/fit_population_defaults.py): 140.6 W/K below, 194.3 W/K above. The 17 drives inside the
    # band still drew a median 559 W (fans, dehumidifying): a driver's choice that no ambient law tells
    "hvac_base_w": 0.0,
    "hvac_heating_w_per_k": 140.6,
    "hvac_cooling_w_per_k": 194.3,
    "hvac_heat_below_c": 18.0,
    "hvac_cool_above_c": 24.0,
    # AC wall to battery, charging losses included: 88 %, the middle of the 85-90 % measured for
    # Level 2 charging (Apostolaki-Iosifidou, Codani, Kempton, "Measurement of power loss during
    # electric vehicle charging and discharging", Energy 127, 2017)
    "charger_efficiency": 0.88,
    # WLTP test mass = kerb mass + 75 kg driver + 25 kg (UN GTR 15 "mass in running order" plus
    # the 25 kg allowance); the 15 % payload share is left out because GVWs are not all published
    "test_mass_allowance_kg": 100.0,
}


#: field -> (low, high, unit) of what road vehicles, cars to heavy trucks, have (SI units)
PLAUSIBLE: dict[str, tuple[float, float, str]] = {
    "mass_kg": (300.0, 60_000.0, "kg"),
    "drag_coef": (0.1, 1.5, ""),
    "frontal_area_m2": (0.8, 12.0, "m^2"),
    "wheel_radius_m": (0.15, 0.8, "m"),
    "gear_ratio": (1.0, 40.0, ""),
    "motor_max_torque_nm": (20.0, 50_000.0, "N m"),
    "motor_max_power_w": (2e3, 2e6, "W"),
    "top_speed_mps": (5.0, 125.0, "m/s"),
    "wheelbase_m": (1.0, 10.0, "m"),
    "air_density_kgpm3": (0.6, 1.6, "kg/m^3"),
    "cg_height_m": (0.2, 3.0, "m"),
    "aux_power_w": (0.0, 30e3, "W"),
    "regen_min_speed_mps": (0.0, 10.0, "m/s"),
    "battery_usable_j": (1.0 * J_PER_KWH, 2000.0 * J_PER_KWH, "J"),
    "wltp_range_m": (10e3, 2000e3, "m"),
    "road_load_a_n": (20.0, 5000.0, "N"),
    "road_load_b_n_per_mps": (0.0, 200.0, "N/(m/s)"),
    "road_load_c_n_per_mps2": (0.1, 20.0, "N/(m/s)^2"),
    "charger_efficiency": (0.5, 1.0, ""),
}


def _unit_hint(name: str, value: float) -> str:
    """The likely slip behind an implausible value, as a fix to apply."""
    lo, hi, _ = PLAUSIBLE[name]
    base = name.rsplit("_", 1)[0]
    if name.endswith("_w") and 1e-3 * lo <= value < lo:
        return f": is it kW? write {base}_kw = {value:g}"
    if name.endswith("_w") and hi < value <= 1e3 * hi:
        return f": is it W given as kW? write {base}_w = {value / 1e3:g} or {base}_kw = {value / 1e6:g}"
    if name.endswith("_m") and 1e3 * lo <= value <= 1e3 * hi:
        return f": is it mm? write {name} = {value / 1e3:g}"
    if name.endswith("_j") and value < lo:
        return f": is it kWh? write {base}_kwh = {value:g}"
    if name.endswith("_mps") and hi < value <= 3.6 * hi:
        return f": is it km/h? write {base}_kph = {value:g}"
    if name.endswith("_kg") and value > hi:
        return ": is it grams?"
    return ""


@dataclass(frozen=True)
class Vehicle:
    """A battery-electric vehicle for the backward-simulation drivetrain model (SI units).

    Parameters
    ----------
    name
        identifier, e.g. ``"bmw-i3-120ah"``.
    mass_kg
        vehicle test mass m [kg] (kerb mass + driver + load).
    sigma
        rotational-inertia factor (>= 1) on the inertial force sigma m a [-].
    f_rc
        rolling-resistance constant of f_r = f_rc (1 + 3.6 v / 100), v in m/s [-].
    air_density_kgpm3
        air density rho [kg/m^3].
    drag_coef
        aerodynamic drag coefficient C_d [-].
    frontal_area_m2
        frontal area A_f [m^2].
    wheel_radius_m
        dynamic wheel radius r_d [m].
    gear_ratio
        reduction ratio i_g, motor speed over wheel speed [-].
    eta_motor, eta_mech, eta_batt
        motor (+inverter), gearbox and battery efficiencies (0, 1].
    motor_max_torque_nm
        constant-torque limit T_max at the motor shaft [N m].
    motor_max_power_w
        constant-power limit P_max at the motor shaft [W].
    top_speed_mps
        top speed [m/s]; fixes the motor's maximum speed.
    traction
        driven axle(s): ``"FWD"``, ``"RWD"`` or ``"4WD"``.
    wheelbase_m, cg_height_m
        geometry for weight transfer under braking [m].
    front_static_share
        share of the weight on the front axle at rest [-].
    aux_power_w
        auxiliary electrical load, drawn at every step [W].
    regen_min_speed_mps
        below this mean step speed no energy is regenerated [m/s].
    brake_blending
        how braking is shared: ``"regen_first"`` (the default: series blending as in
        production EVs, the driven axles brake first, up to tyre grip mu N and the motor envelope,
        friction brakes take the rest) or ``"axle_load"`` (the thesis's: by the axles' normal
        loads with weight transfer, only the driven axles regenerate). Measured on the 60 real BMW
        i3 drives bundled with evopt: the car recuperated 33.1 kWh at its battery; the model with
        ``"regen_first"`` recovers 28.7 kWh of it (median trip 0.89 of the measured), with
        ``"axle_load"`` 14.5 kWh (0.45).
    tyre_road_mu
        tyre-road friction coefficient for ``"regen_first"`` [-].
    road_load_a_n, road_load_b_n_per_mps, road_load_c_n_per_mps2
        coast-down road load
        F = A + B v + C v^2 [N, N/(m/s), N/(m/s)^2] (optional, all three together): the form
        the industry publishes (US EPA Test Car List), which then replaces the thesis's
        f_rc (1 + 3.6 v/100) and f_aero terms; A and B act on the grade's normal load (cos theta),
        C on the air speed. Without them the thesis form is used, which maps exactly onto A, B, C
        ([`road_load`][evopt.vehicles.vehicle.Vehicle.road_load]).
    charger_efficiency
        AC wall to battery energy, charging losses included (0, 1].
    regen_max_w
        the most recuperation the battery takes, at the motor shaft [W] (optional; the
        BMW i3 logs show about 50 kW below 80 % charge). regen_taper_start_soc, regen_taper_end_soc :
        with ``simulate(..., soc_start=)``, the limit falls linearly from 1 to 0 between these states
        of charge (the i3 logs: 0.76 and 0.97, fitted to the 0.1 % quantiles of recuperation of 35 kW
        at 80-85 % and 23 kW at 85-90 %).
    hvac_base_w, hvac_heating_w_per_k, hvac_cooling_w_per_k, hvac_heat_below_c, hvac_cool_above_c :
        the HVAC load at an ambient temperature T [W, W/K, degC]: base + heating (below - T)+ +
        cooling (T - above)+, added when the simulation is given an ambient temperature.
    drivetrain_losses
        ``"chain"`` (default: traction draws wheel power / ``eta_traction`` from the
        battery, recuperation returns ``eta_regen`` x the wheel power the driven axles recover; both
        fitted across the US EPA population, `SHARED_DEFAULTS`), ``"operating_point"`` (battery
        power = motor shaft power + motor and inverter losses by torque and speed,
        [`evopt.vehicles.losses.motor_loss_w`][evopt.vehicles.losses.motor_loss_w], measured on the BMW i3 logs; the
        gear keeps
        ``eta_mech``) or ``"constant"`` (the thesis: eta_motor eta_mech eta_batt both ways).
    eta_traction, eta_regen
        wheel-to-battery efficiencies of traction and of recuperation
        (``drivetrain_losses="chain"``) (0, 1].
    road_load_ref_c, tyre_rr_temp_coef_per_k
        the road load holds at ``road_load_ref_c`` [degC];
        with an ambient temperature T, A and B scale by 1 / (1 + K_t (T - ref)) (tyres, ISO 28580) and
        C by the air density (273.15 + ref) / (273.15 + T).
    loss_copper_share, loss_iron_share, loss_standby_share
        the loss model's coefficients as
        shares of the motor's rated power (see `SHARED_DEFAULTS`).
    secondary_motor_share
        on a car with two motors, the share (0-1) of the combined power and
        torque that comes from a secondary motor left unexcited at part load (an induction motor:
        no magnets, so no drag losses when it idles). The primary motor carries the torque up to
        its own share, the secondary the rest; each motor's losses scale to its own rating.
        ``None``: one motor (or two that share every load alike).
    battery_usable_j
        usable battery energy [J] (optional; for range checks).
    wltp_range_m
        published WLTP range [m] (optional; for validation).
    description, sources
        free text and per-value citations.
    """

    name: str
    mass_kg: float
    drag_coef: float
    frontal_area_m2: float
    wheel_radius_m: float
    gear_ratio: float
    motor_max_torque_nm: float
    motor_max_power_w: float
    top_speed_mps: float
    traction: Traction
    wheelbase_m: float
    front_static_share: float
    sigma: float = SHARED_DEFAULTS["sigma"]
    f_rc: float = SHARED_DEFAULTS["f_rc"]
    air_density_kgpm3: float = SHARED_DEFAULTS["air_density_kgpm3"]
    eta_motor: float = SHARED_DEFAULTS["eta_motor"]
    eta_mech: float = SHARED_DEFAULTS["eta_mech"]
    eta_batt: float = SHARED_DEFAULTS["eta_batt"]
    cg_height_m: float = SHARED_DEFAULTS["cg_height_m"]
    aux_power_w: float = SHARED_DEFAULTS["aux_power_w"]
    regen_min_speed_mps: float = SHARED_DEFAULTS["regen_min_speed_mps"]
    brake_blending: BrakeBlending = "regen_first"
    tyre_road_mu: float = SHARED_DEFAULTS["tyre_road_mu"]
    battery_usable_j: float | None = None
    wltp_range_m: float | None = None
    road_load_a_n: float | None = None
    road_load_b_n_per_mps: float | None = None
    road_load_c_n_per_mps2: float | None = None
    charger_efficiency: float = SHARED_DEFAULTS["charger_efficiency"]
    drivetrain_losses: DrivetrainLosses = "chain"
    eta_traction: float = SHARED_DEFAULTS["eta_traction"]
    eta_regen: float = SHARED_DEFAULTS["eta_regen"]
    road_load_ref_c: float = SHARED_DEFAULTS["road_load_ref_c"]
    tyre_rr_temp_coef_per_k: float = SHARED_DEFAULTS["tyre_rr_temp_coef_per_k"]
    loss_copper_share: float = SHARED_DEFAULTS["loss_copper_share"]
    loss_iron_share: float = SHARED_DEFAULTS["loss_iron_share"]
    loss_standby_share: float = SHARED_DEFAULTS["loss_standby_share"]
    secondary_motor_share: float | None = None
    hvac_base_w: float = SHARED_DEFAULTS["hvac_base_w"]
    hvac_heating_w_per_k: float = SHARED_DEFAULTS["hvac_heating_w_per_k"]
    hvac_cooling_w_per_k: float = SHARED_DEFAULTS["hvac_cooling_w_per_k"]
    hvac_heat_below_c: float = SHARED_DEFAULTS["hvac_heat_below_c"]
    hvac_cool_above_c: float = SHARED_DEFAULTS["hvac_cool_above_c"]
    regen_max_w: float | None = None
    regen_taper_start_soc: float | None = None
    regen_taper_end_soc: float = 1.0
    description: str = ""
    sources: dict[str, str] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> InputError:
            return InputError(
                f"vehicle {self.name!r}: {name} = {getattr(self, name)!r} {why}"
            )

        def number(name: str) -> float:
            value = getattr(self, name)
            if not is_number(value) or not math.isfinite(float(value)):
                raise bad(name, "must be a finite number" + (" (a bool is not a number)"
                                                             if isinstance(value, (bool, np.bool_)) else ""))
            object.__setattr__(self, name, float(value))  # numpy scalars are numbers too
            return float(value)

        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"vehicle: name = {self.name!r} must be a non-empty string")
        for name in ("mass_kg", "drag_coef", "frontal_area_m2", "wheel_radius_m", "gear_ratio",
                     "motor_max_torque_nm", "motor_max_power_w", "top_speed_mps", "wheelbase_m",
                     "air_density_kgpm3"):
            if number(name) <= 0:
                raise bad(name, "must be a positive finite number")
        for name in ("f_rc", "cg_height_m", "aux_power_w", "regen_min_speed_mps"):
            if number(name) < 0:
                raise bad(name, "must be a finite number >= 0")
        if not 1.0 <= number("sigma") < 3.0:
            raise bad("sigma", "must be in [1, 3): the rotational-inertia factor adds to the mass")
        for name in ("eta_motor", "eta_mech", "eta_batt", "eta_traction", "eta_regen"):
            if not 0.0 < number(name) <= 1.0:
                raise bad(name, "must be an efficiency in (0, 1]")
        if not 0.0 <= number("front_static_share") <= 1.0:
            raise bad("front_static_share", "must be in [0, 1]")
        if self.traction not in TRACTIONS:
            raise bad("traction", f"must be one of {TRACTIONS}")
        if self.brake_blending not in BRAKE_BLENDINGS:
            raise bad("brake_blending", f"must be one of {BRAKE_BLENDINGS}")
        if not 0.0 < number("tyre_road_mu") <= 2.0:
            raise bad("tyre_road_mu", "must be in (0, 2]")
        for name in ("battery_usable_j", "wltp_range_m"):
            if getattr(self, name) is not None and not number(name) > 0:
                raise bad(name, "must be positive or None")
        abc = ("road_load_a_n", "road_load_b_n_per_mps", "road_load_c_n_per_mps2")
        given = [getattr(self, n) is not None for n in abc]
        if any(given) and not all(given):
            missing = [n for n, g in zip(abc, given) if not g]
            raise InputError(f"vehicle {self.name!r}: a coast-down road load needs A, B and C; missing {missing}")
        if all(given):
            for name in abc:
                if number(name) < 0:
                    raise bad(name, "must be >= 0")
            if self.road_load_a_n <= 0 or self.road_load_c_n_per_mps2 <= 0:
                raise InputError(f"vehicle {self.name!r}: road load A and C must be > 0 (rolling and air resistance)")
        if self.drivetrain_losses not in DRIVETRAIN_LOSSES:
            raise bad("drivetrain_losses", f"must be one of {DRIVETRAIN_LOSSES}")
        for name in ("loss_copper_share", "loss_iron_share", "loss_standby_share"):
            if not 0.0 <= number(name) < 0.5:
                raise bad(name, "must be a share of the motor's power in [0, 0.5)")
        if self.secondary_motor_share is not None and not 0.0 < number("secondary_motor_share") < 1.0:
            raise bad("secondary_motor_share", "must be a share in (0, 1) or None")
        for name in ("hvac_base_w", "hvac_heating_w_per_k", "hvac_cooling_w_per_k"):
            if number(name) < 0:
                raise bad(name, "must be >= 0")
        if number("hvac_heat_below_c") > number("hvac_cool_above_c"):
            raise bad("hvac_heat_below_c", "must not be above hvac_cool_above_c")
        if self.regen_max_w is not None and not number("regen_max_w") > 0:
            raise bad("regen_max_w", "must be > 0 or None")
        if self.regen_taper_start_soc is not None:
            if self.regen_max_w is None:
                raise bad("regen_taper_start_soc", "needs regen_max_w, the limit it tapers")
            if not 0.0 <= number("regen_taper_start_soc") < number("regen_taper_end_soc") <= 1.0:
                raise bad("regen_taper_start_soc", "must be below regen_taper_end_soc, both in [0, 1]")
        if not -40.0 <= number("road_load_ref_c") <= 50.0:
            raise bad("road_load_ref_c", "must be a temperature in [-40, 50] degC")
        if not 0.0 <= number("tyre_rr_temp_coef_per_k") < 0.02:
            raise bad("tyre_rr_temp_coef_per_k", "must be in [0, 0.02) per K (ISO 28580: 0.006-0.010)")
        if not 0.0 < number("charger_efficiency") <= 1.0:
            raise bad("charger_efficiency", "must be an efficiency in (0, 1]")

    def check_plausible(self, origin: str | None = None) -> "Vehicle":
        """Refuse values no road vehicle has, with the likely unit mistake (used for every vehicle file).

        The ranges (`PLAUSIBLE`) span cars to heavy trucks; a value outside one is almost
        always a unit slip: a motor of 125 W (kW meant), a wheel radius of 350 m (mm meant).
        """
        where = origin or f"vehicle {self.name!r}"
        for name, (lo, hi, unit) in PLAUSIBLE.items():
            value = getattr(self, name)
            if value is None or lo <= value <= hi:
                continue
            raise InputError(f"{where}: {name} = {value:g} is outside what road vehicles have "
                             f"[{lo:g}, {hi:g}] {unit}{_unit_hint(name, value)}")
        return self

    # Derived quantities -------------------------------------------------------------------
    @property
    def f_aero(self) -> float:
        """Aerodynamic coefficient f_aero = rho C_d A_f [kg/m] (thesis 3.15)."""
        return self.air_density_kgpm3 * self.drag_coef * self.frontal_area_m2

    @property
    def road_load(self) -> tuple[float, float, float]:
        """(A [N], B [N/(m/s)], C [N/(m/s)^2]) of F = A + B v + C v^2 on level road in still air.

        The coast-down coefficients when given, else the thesis form's exact image:
        A = m g f_rc, B = m g f_rc x 0.036 (f_r = f_rc (1 + 3.6 v / 100)), C = f_aero / 2.
        """
        if self.road_load_a_n is not None:
            return (self.road_load_a_n, self.road_load_b_n_per_mps, self.road_load_c_n_per_mps2)
        mgf = self.mass_kg * G_MPS2 * self.f_rc
        return (mgf, 0.036 * mgf, 0.5 * self.f_aero)

    @property
    def has_coastdown(self) -> bool:
        """Whether the road load is given as coast-down coefficients A, B, C."""
        return self.road_load_a_n is not None

    def thesis_form(self, max_speed_mps: float = 36.0) -> dict[str, float]:
        """Project the road load onto the thesis form: f_rc, f_aero and the residual of the projection.

        The thesis form has two parameters for three coefficients (B is tied to A: B = 0.036 A),
        so a coast-down road load is projected by least squares over 0..``max_speed_mps``;
        ``rms_residual_n`` says what the projection cannot represent.
        """
        a, b, c = self.road_load
        v = np.linspace(0.0, max_speed_mps, 200)
        mg = self.mass_kg * G_MPS2
        X = np.column_stack([mg * (1 + 0.036 * v), 0.5 * v ** 2])
        target = a + b * v + c * v ** 2
        (f_rc, f_aero), *_ = np.linalg.lstsq(X, target, rcond=None)
        resid = target - X @ np.array([f_rc, f_aero])
        return {"f_rc": float(f_rc), "f_aero": float(f_aero), "rms_residual_n": float(np.sqrt(np.mean(resid ** 2)))}

    @classmethod
    def from_coastdown(cls, base: "Vehicle | str", a_n: float, b_n_per_mps: float, c_n_per_mps2: float, *,
                       test_mass_kg: float | None = None, name: str | None = None) -> "Vehicle":
        """``base`` with a published coast-down road load (and optionally its test mass) [SI]."""
        veh = load_vehicle(base)
        changes: dict[str, Any] = {"road_load_a_n": a_n, "road_load_b_n_per_mps": b_n_per_mps,
                                   "road_load_c_n_per_mps2": c_n_per_mps2}
        if test_mass_kg is not None:
            changes["mass_kg"] = test_mass_kg
        if name is not None:
            changes["name"] = name
        return veh.replace(**changes)

    @property
    def motor_base_speed_radps(self) -> float:
        """Base speed P_max / T_max where the envelope turns from constant torque to power [rad/s]."""
        return self.motor_max_power_w / self.motor_max_torque_nm

    @property
    def motor_max_speed_radps(self) -> float:
        """Motor speed at top speed [rad/s]."""
        return self.top_speed_mps / self.wheel_radius_m * self.gear_ratio

    @property
    def battery_usable_kwh(self) -> float | None:
        """Usable battery energy [kWh], if known."""
        return None if self.battery_usable_j is None else self.battery_usable_j / J_PER_KWH

    @property
    def wltp_range_km(self) -> float | None:
        """Published WLTP range [km], if known."""
        return None if self.wltp_range_m is None else self.wltp_range_m / M_PER_KM

    @property
    def weight_n(self) -> float:
        """m g [N]."""
        return self.mass_kg * G_MPS2

    def replace(self, **changes: Any) -> "Vehicle":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def with_f_aero(self, f_aero: float) -> "Vehicle":
        """A copy whose drag coefficient gives the aerodynamic coefficient f_aero [kg/m]."""
        return self.replace(drag_coef=f_aero / (self.air_density_kgpm3 * self.frontal_area_m2))

    # Files ----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """All fields as a plain dict (SI keys), for JSON/TOML."""
        out = dataclasses.asdict(self)
        return {k: v for k, v in out.items() if v is not None}

    def to_file(self, path: str | Path) -> Path:
        """Write the vehicle as ``.json`` or ``.toml`` (by the file's suffix)."""
        path = Path(path)
        data = self.to_dict()
        if path.suffix == ".json":
            path.write_text(json.dumps(data, indent=2))
        elif path.suffix == ".toml":
            import tomli_w

            path.write_text(tomli_w.dumps(data))
        else:
            raise InputError(f"vehicle file {path}: suffix must be .json or .toml")
        return path

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, origin: str = "<dict>") -> "Vehicle":
        """Build a vehicle from a mapping whose keys may carry units (``motor_max_power_kw``).

        ``kerb_mass_kg`` is accepted instead of ``mass_kg``: the test mass is then kerb mass plus
        the WLTP allowance of `SHARED_DEFAULTS`. Values are checked against what road
        vehicles have ([`check_plausible`][evopt.vehicles.vehicle.Vehicle.check_plausible]), so a unit slip is refused
        with its likely fix.
        """
        if not isinstance(data, dict):
            raise InputError(f"vehicle file {origin}: expected a table of keys and values, got a "
                             f"{type(data).__name__}")
        fields = {f.name for f in dataclasses.fields(cls)}
        si: dict[str, Any] = {}
        given: dict[str, str] = {}
        for key, value in data.items():
            key = str(key)
            if is_number(value):
                si_key, value = key_to_si(key, value)
            else:
                si_key = key_to_si(key, 0.0)[0]
                if si_key != key and value is not None:
                    raise InputError(f"vehicle file {origin}: {key} = {value!r} must be a number")
            if si_key in given:
                raise InputError(f"vehicle file {origin}: {given[si_key]} and {key} both give {si_key}; keep one")
            given[si_key] = key
            si[si_key] = value
        if "kerb_mass_kg" in si:
            kerb = si.pop("kerb_mass_kg")
            if "mass_kg" in si:
                raise InputError(f"vehicle file {origin}: kerb_mass_kg and mass_kg both give the mass; keep one")
            if not is_number(kerb):
                raise InputError(f"vehicle file {origin}: kerb_mass_kg = {kerb!r} must be a number")
            si["mass_kg"] = float(kerb) + SHARED_DEFAULTS["test_mass_allowance_kg"]
        unknown = sorted(set(si) - fields)
        if unknown:
            raise InputError(f"vehicle file {origin}: unknown keys {unknown}; known keys: {sorted(fields)}")
        required = [f.name for f in dataclasses.fields(cls)
                    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        missing = [name for name in required if name not in si]
        if missing:
            raise InputError(f"vehicle file {origin}: missing keys {missing}")
        if "sources" in si and not isinstance(si["sources"], dict):
            raise InputError(f"vehicle file {origin}: sources must be a table of key = citation")
        for text_key in ("name", "description"):
            if text_key in si and not isinstance(si[text_key], str):
                raise InputError(f"vehicle file {origin}: {text_key} = {si[text_key]!r} must be a string")
        try:
            vehicle = cls(**si)
        except InputError as exc:
            raise InputError(f"vehicle file {origin}: {exc}") from None
        return vehicle.check_plausible(f"vehicle file {origin}")

    @classmethod
    def from_file(cls, path: str | Path) -> "Vehicle":
        """Read a vehicle from a ``.toml``, ``.json`` or ``.yaml`` file."""
        path = Path(path)
        if path.is_dir():
            raise InputError(f"vehicle file {path} is a directory, not a file")
        if not path.is_file():
            raise InputError(f"vehicle file {path} does not exist")
        if path.suffix not in (".toml", ".json", ".yaml", ".yml"):
            raise InputError(f"vehicle file {path}: suffix must be .toml, .json or .yaml")
        raw = path.read_bytes()
        if not raw.strip():
            raise InputError(f"vehicle file {path} is empty")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InputError(f"vehicle file {path} is not UTF-8 text (byte {exc.start}: binary, or another "
                             "encoding); save it as UTF-8") from None
        if "\x00" in text:
            raise InputError(f"vehicle file {path} is binary, not text")
        try:
            if path.suffix == ".toml":
                data = tomllib.loads(text)
            elif path.suffix == ".json":
                data = json.loads(text)
            else:
                try:
                    import yaml
                except ImportError:
                    raise InputError(f"vehicle file {path}: reading YAML needs PyYAML (pip install pyyaml)") from None
                try:
                    data = yaml.safe_load(text)
                except yaml.YAMLError as exc:
                    raise InputError(f"vehicle file {path} is not valid YAML: {' '.join(str(exc).split())}") from None
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"vehicle file {path} is not valid TOML: {exc}") from None
        except json.JSONDecodeError as exc:
            raise InputError(f"vehicle file {path} is not valid JSON: {exc}") from None
        return cls.from_dict(data, origin=str(path))


def _library() -> Any:
    return resources.files("evopt") / "data" / "vehicles"


def list_vehicles() -> list[str]:
    """Names of the bundled vehicles."""
    return sorted(p.name[: -len(".toml")] for p in _library().iterdir() if p.name.endswith(".toml"))


def load_vehicle(name_or_path: str | Path | Vehicle) -> Vehicle:
    """A bundled vehicle by name (see [`list_vehicles`][evopt.vehicles.vehicle.list_vehicles]) or a vehicle file by
    path.

    Parameters
    ----------
    name_or_path
        A bundled name (``"bmw-i3-120ah"``), a TOML/JSON/YAML vehicle file, or a
        [`Vehicle`][evopt.vehicles.vehicle.Vehicle]
        (returned as it is).

    Returns
    -------
    Vehicle
        The checked vehicle (SI units inside).
    """
    if isinstance(name_or_path, Vehicle):
        return name_or_path
    text = str(name_or_path)
    if text in list_vehicles():
        with resources.as_file(_library() / f"{text}.toml") as path:
            return Vehicle.from_file(path)
    path = Path(text)
    if path.suffix in (".toml", ".json", ".yaml", ".yml") or path.exists():
        return Vehicle.from_file(path)
    raise InputError(f"unknown vehicle {text!r}: not a bundled vehicle {list_vehicles()} nor a file")
