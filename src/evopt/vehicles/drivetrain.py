"""Backward-simulation drivetrain model (thesis 2.1, 3.2).

From the reference speed trace, grade and wind, each step k -> k+1 computes the force at the
wheel-road contact from the step's mean speed, carries it back through gearbox, motor and
battery, and limits it by the motor's constant-torque / constant-power envelope. Where the trace
asks for more than the envelope gives, the vehicle applies the envelope's limit, reaches a lower
speed, and continues from the speed actually reached (trace miss, thesis Figs. 3.8-3.9).

Implementation: one vectorised pass assuming the vehicle follows the trace; only the stretches
where it cannot (rare on standard cycles) are stepped in Python, from the first infeasible step
until the vehicle is back on the trace; then one vectorised pass over the actual speeds gives
every output. Results are therefore identical to a plain per-step loop (``evopt.vehicles._reference``),
which the tests check.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np
import pandas as pd

from .cycles import as_trip, load_cycle
from ..errors import InputError
from ..units import G_MPS2, J_PER_KWH, M_PER_KM
from .losses import hvac_power_w, motor_loss_w, regen_share_at_soc
from .vehicle import Vehicle, load_vehicle

#: operating-region codes in the per-step table
REGIONS = ("idle", "constant_torque", "constant_power", "regen", "friction")

# relative slack on the envelope, so that a trace touching it exactly counts as followed
_SLACK = 1e-9
_BISECTION_STEPS = 60  # halves a bracket of <= 40 m/s^2 to below 1e-16 m/s^2


# Pure force and envelope functions ---------------------------------------------------------
def rolling_coefficient(f_rc: float, v_mps: np.ndarray | float) -> np.ndarray | float:
    """f_r = f_rc (1 + 3.6 v / 100) (thesis 2.3, v in m/s) [-]."""
    return f_rc * (1.0 + 0.036 * v_mps)


def road_load_factors(veh: Vehicle, ambient_c: np.ndarray | float | None) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Factors on the rolling (A, B) and air-drag (C) parts of the road load at an ambient temperature [-].

    The road load holds at ``veh.road_load_ref_c``; tyres roll harder in the cold by the ISO 28580
    temperature correction, 1 / (1 + K_t (T - ref)), and air drag scales with the air density,
    (273.15 + ref) / (273.15 + T). None (a test bench at reference conditions): (1, 1).
    """
    if ambient_c is None:
        return 1.0, 1.0
    t = np.asarray(ambient_c, dtype=float)
    ref = veh.road_load_ref_c
    return 1.0 / (1.0 + veh.tyre_rr_temp_coef_per_k * (t - ref)), (273.15 + ref) / (273.15 + t)


def wheel_force_terms(veh: Vehicle, v_bar: np.ndarray, accel: np.ndarray, cos_t: np.ndarray,
                      sin_t: np.ndarray, wind: np.ndarray,
                      factors: tuple[np.ndarray | float, np.ndarray | float] = (1.0, 1.0)
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Inertial, rolling, aerodynamic and grade forces at the wheels [N] (thesis 2.2-2.5, 2.7).

    The road load is the vehicle's F = A + B v + C v^2
    ([`Vehicle.road_load`][evopt.vehicles.vehicle.Vehicle.road_load]): with the thesis
    form, A + B v = m g f_rc (1 + 3.6 v / 100) and C = f_aero / 2 exactly. The "rolling" term is
    the part on the normal load, (A + B v) cos(theta); the "aero" term C (v + v_wind)|v + v_wind|.
    Rolling resistance acts only while the vehicle moves (v_bar > 0); the air-speed term keeps
    the sign of (v + v_wind), so a tail wind faster than the vehicle pushes it. ``factors`` scale the
    rolling and air parts ([`road_load_factors`][evopt.vehicles.drivetrain.road_load_factors], per step or one value).
    """
    moving = v_bar > 0.0
    inertia = veh.sigma * veh.mass_kg * accel
    a, b, c = veh.road_load  # F = A + B v + C v^2 (the thesis form maps onto it exactly)
    rolling = np.where(moving, factors[0] * (a + b * v_bar) * cos_t, 0.0)
    air = v_bar + wind
    aero = np.where(moving, factors[1] * c * air * np.abs(air), 0.0)
    grade = np.where(moving, veh.weight_n * sin_t, 0.0)
    return inertia, rolling, aero, grade


def motor_torque_limit(veh: Vehicle, motor_speed_radps: np.ndarray | float) -> np.ndarray | float:
    """Envelope: T_max below base speed, P_max / w above (thesis Fig. 3.1) [N m]."""
    w = np.maximum(motor_speed_radps, 1e-12)
    return np.minimum(veh.motor_max_torque_nm, veh.motor_max_power_w / w)


def tractive_force_limit(veh: Vehicle, v_bar: np.ndarray | float) -> np.ndarray | float:
    """Largest wheel force the motor can give at mean step speed v_bar [N] (envelope x gear / r)."""
    w_m = v_bar / veh.wheel_radius_m * veh.gear_ratio
    return motor_torque_limit(veh, w_m) * veh.gear_ratio * veh.eta_mech / veh.wheel_radius_m


# Trace-miss stepping -----------------------------------------------------------------------
class _StepModel:
    """Scalar force model of one step, for the few steps where the trace is missed."""

    def __init__(self, veh: Vehicle, factors: tuple[np.ndarray, np.ndarray]):
        self.veh = veh
        self.f_roll, self.f_air = factors
        self.sm = veh.sigma * veh.mass_kg
        self.mg = veh.weight_n
        self.rl_a, self.rl_b, self.rl_c = veh.road_load
        self.v_max = veh.top_speed_mps
        self.f_ct = veh.motor_max_torque_nm * veh.gear_ratio * veh.eta_mech / veh.wheel_radius_m
        self.p_eff = veh.motor_max_power_w * veh.eta_mech
        self.v_base = veh.motor_base_speed_radps * veh.wheel_radius_m / veh.gear_ratio

    def excess(self, v0: float, a: float, dt: float, cos_t: float, sin_t: float, wind: float,
               slack: float = _SLACK, k: int = 0) -> float:
        """Required wheel force minus the envelope's limit [N] (> 0: infeasible); inf above top speed.

        ``slack`` (relative) lets a trace that touches the envelope count as followed; the
        limited step itself is solved with no slack.
        """
        v1 = v0 + a * dt
        if v1 > self.v_max * (1.0 + slack):
            return np.inf
        v1 = max(v1, 0.0)
        vb = 0.5 * (v0 + v1)
        if vb <= 0.0:
            return -np.inf
        air = vb + wind
        force = (self.sm * (v1 - v0) / dt + self.f_roll[k] * (self.rl_a + self.rl_b * vb) * cos_t
                 + self.f_air[k] * self.rl_c * air * abs(air) + self.mg * sin_t)
        if force <= 0.0:
            return force - 1.0  # braking or coasting: always within the envelope
        limit = self.f_ct if vb <= self.v_base else self.p_eff / vb
        return force - limit * (1.0 + slack)

    def limited_speed(self, v0: float, v_target: float, dt: float, cos_t: float, sin_t: float,
                      wind: float, k: int = 0) -> float:
        """Speed reached after one step at the envelope's limit (bisection on the acceleration).

        The bracket's lower end is always feasible and is what is returned, so the step never
        leaves the envelope, even by rounding.
        """
        a_hi = (v_target - v0) / dt
        a_lo = -v0 / dt  # come to rest: needs no traction unless on a steep climb
        if self.excess(v0, a_lo, dt, cos_t, sin_t, wind, 0.0, k) > 0.0:
            return 0.0  # cannot hold speed at all (climb beyond the motor): stall
        for _ in range(_BISECTION_STEPS):
            mid = 0.5 * (a_lo + a_hi)
            if self.excess(v0, mid, dt, cos_t, sin_t, wind, 0.0, k) > 0.0:
                a_hi = mid
            else:
                a_lo = mid
        return max(v0 + a_lo * dt, 0.0)


def _actual_speed(veh: Vehicle, t: np.ndarray, v_ref: np.ndarray, cos_t: np.ndarray,
                  sin_t: np.ndarray, wind: np.ndarray, factors: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Actual speed at every sample: the trace where the envelope allows it, else the limit."""
    dt = np.diff(t)
    v0, v1 = v_ref[:-1], v_ref[1:]
    v_bar = 0.5 * (v0 + v1)
    forces = wheel_force_terms(veh, v_bar, (v1 - v0) / dt, cos_t, sin_t, wind, factors)
    force = forces[0] + forces[1] + forces[2] + forces[3]
    infeasible = ((force > 0.0) & (force > tractive_force_limit(veh, v_bar) * (1.0 + _SLACK))) | (
        v1 > veh.top_speed_mps * (1.0 + _SLACK))
    if not infeasible.any():
        return v_ref.copy()
    v = v_ref.copy()
    model = _StepModel(veh, factors)
    n_steps = len(dt)
    k = int(np.argmax(infeasible))
    while k < n_steps:
        # here v[k] may be below the trace; step until a step ends on the trace again
        while k < n_steps:
            ct, st, wd, step = float(cos_t[k]), float(sin_t[k]), float(wind[k]), float(dt[k])
            v_now, target = float(v[k]), float(v_ref[k + 1])
            if model.excess(v_now, (target - v_now) / step, step, ct, st, wd, k=k) <= 0.0:
                v[k + 1] = target
                k += 1
                break
            v[k + 1] = model.limited_speed(v_now, target, step, ct, st, wd, k)
            k += 1
        # back on the trace: the vectorised pass is valid again from step k on
        later = np.flatnonzero(infeasible[k:])
        if later.size == 0:
            break
        k += int(later[0])
    return v


# Results -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimulationResult:
    """Outcome of [`simulate`][evopt.vehicles.drivetrain.simulate].

    Totals are attributes; [`steps`][evopt.vehicles.drivetrain.SimulationResult.steps] is the per-sample DataFrame
    (row i holds the actual
    speed at sample i and the step (i-1 -> i) quantities; row 0 has no step and zero power).
    """

    vehicle: Vehicle
    arrays: dict[str, np.ndarray] = field(repr=False)
    energy_j: float
    distance_m: float
    duration_s: float
    trace_miss_count: int
    max_shortfall_mps: float
    regen_j: float
    friction_brake_j: float
    traction_j: float

    @property
    def energy_kwh(self) -> float:
        """Battery energy used over the trip, auxiliary load included [kWh]."""
        return self.energy_j / J_PER_KWH

    @property
    def distance_km(self) -> float:
        """Distance actually driven [km]."""
        return self.distance_m / M_PER_KM

    @property
    def kwh_per_km(self) -> float:
        """Battery energy per distance [kWh/km] (NaN for a trip that does not move)."""
        return self.energy_kwh / self.distance_km if self.distance_m > 0 else float("nan")

    @property
    def steps(self) -> pd.DataFrame:
        """Per-sample table (SI units, see module docs for the columns)."""
        frame = pd.DataFrame({k: v for k, v in self.arrays.items() if k != "region_code"})
        frame["region"] = pd.Categorical.from_codes(self.arrays["region_code"], REGIONS)
        return frame

    def totals(self) -> dict[str, float | int | str]:
        """Trip totals with units in the names (for tables and ``--json``)."""
        return {
            "vehicle": self.vehicle.name,
            "energy_kwh": self.energy_kwh,
            "distance_km": self.distance_km,
            "kwh_per_km": self.kwh_per_km,
            "duration_s": self.duration_s,
            "traction_kwh": self.traction_j / J_PER_KWH,
            "regen_kwh": self.regen_j / J_PER_KWH,
            "friction_brake_kwh": self.friction_brake_j / J_PER_KWH,
            "trace_miss_count": self.trace_miss_count,
            "max_shortfall_kph": self.max_shortfall_mps * 3.6,
        }

    def plot(self, path: str | None = None):  # -> matplotlib Figure
        """Speed trace (reference and actual), battery power, and motor operating points over the
        envelope (thesis Figs. 3.3, 3.4, 3.7). Needs matplotlib (``pip install evopt[plot]``);
        saves to ``path`` if given and returns the figure."""
        try:
            import matplotlib.pyplot as plt
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("plotting needs matplotlib: pip install 'evopt[plot]'") from exc
        a, veh = self.arrays, self.vehicle
        fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(15, 4))
        ax1.plot(a["time_s"], a["speed_ref_mps"] * 3.6, label="reference", lw=1)
        ax1.plot(a["time_s"], a["speed_mps"] * 3.6, label="actual", lw=1, ls="--")
        ax1.set(xlabel="time [s]", ylabel="speed [km/h]", title=f"{veh.name}: speed")
        ax1.legend()
        ax2.plot(a["time_s"], a["battery_power_w"] / 1e3, lw=0.8)
        ax2.set(xlabel="time [s]", ylabel="battery power [kW]", title="battery power (negative: regen)")
        w = np.linspace(1e-3, veh.motor_max_speed_radps, 300)
        limit = motor_torque_limit(veh, w)
        ax3.plot(w * 60 / (2 * np.pi), limit, "k-", lw=1, label="envelope")
        ax3.plot(w * 60 / (2 * np.pi), -limit, "k-", lw=1)
        ax3.scatter(a["motor_speed_radps"] * 60 / (2 * np.pi), a["motor_torque_nm"], s=3, label="operating points")
        ax3.set(xlabel="motor speed [rpm]", ylabel="motor torque [N m]", title="motor operating points")
        ax3.legend()
        fig.tight_layout()
        if path:
            fig.savefig(path, dpi=120)
        return fig

    def __repr__(self) -> str:
        return (f"SimulationResult({self.vehicle.name}: {self.energy_kwh:.3f} kWh over "
                f"{self.distance_km:.2f} km = {self.kwh_per_km:.4f} kWh/km, "
                f"{self.trace_miss_count} trace-miss steps)")


# The model ---------------------------------------------------------------------------------
#: a reference speed above this multiple of the top speed is a unit error, not a trace miss
TRACE_TOP_SPEED_FACTOR = 1.25


def simulate_arrays(veh: Vehicle, time_s: np.ndarray, speed_mps: np.ndarray, grade: np.ndarray,
                    wind_mps: np.ndarray, ambient_c: np.ndarray | float | None = None,
                    soc_start: float | None = None) -> SimulationResult:
    """[`simulate`][evopt.vehicles.drivetrain.simulate] on already checked float arrays (no validation; for batch
    use).

    ``ambient_c`` [degC] (per sample, or one value) adds the HVAC load
    ([`hvac_power_w`][evopt.vehicles.losses.hvac_power_w]) and
    moves the road load off its reference temperature
    ([`road_load_factors`][evopt.vehicles.drivetrain.road_load_factors]); None leaves HVAC
    off and the road load at its reference, as on a test bench. ``soc_start`` (0-1) tracks the state of charge for
    the recuperation taper at high charge (``Vehicle.regen_taper_start_soc``)."""
    t = time_s
    dt = np.diff(t)
    theta = np.arctan(0.5 * (grade[:-1] + grade[1:]))
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    wind = 0.5 * (wind_mps[:-1] + wind_mps[1:])
    amb_step = None
    if ambient_c is not None:
        amb = np.broadcast_to(np.asarray(ambient_c, dtype=float), time_s.shape)
        amb_step = 0.5 * (amb[1:] + amb[:-1])
    factors = tuple(np.broadcast_to(f, dt.shape) for f in road_load_factors(veh, amb_step))
    v = _actual_speed(veh, t, speed_mps, cos_t, sin_t, wind, factors)

    v0, v1 = v[:-1], v[1:]
    v_bar = 0.5 * (v0 + v1)
    accel = (v1 - v0) / dt
    f_inertia, f_roll, f_aero, f_grade = wheel_force_terms(veh, v_bar, accel, cos_t, sin_t, wind, factors)
    force = f_inertia + f_roll + f_aero + f_grade
    ref_end = speed_mps[1:]
    shortfall = ref_end - v1
    missed = shortfall > 1e-9 * np.maximum(1.0, ref_end)
    if missed.any():
        # a stall (the limit cannot even hold the speed, the car stops within the step and the
        # brakes hold it) asks more than the limit of the mean-speed step: apply the limit
        capped = np.where(missed, np.minimum(force, tractive_force_limit(veh, v_bar)), force)
        f_inertia = f_inertia + (capped - force)
        force = capped
    p_wheel = force * v_bar
    w_wheel = v_bar / veh.wheel_radius_m
    w_motor = w_wheel * veh.gear_ratio
    traction, braking = force > 0.0, force < 0.0

    p_brake, p_regen_free, t_limit = _recoverable(veh, accel, p_wheel, braking, cos_t, v_bar, w_motor)
    p_trac = np.where(traction, p_wheel, 0.0)
    hvac = 0.0 if amb_step is None else hvac_power_w(veh, amb_step)

    def battery(p_regen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _battery_power(veh, p_trac, p_regen, force, traction, w_motor, hvac)

    p_regen = _regen_within_limit(veh, p_regen_free, battery, dt, soc_start)
    p_friction = p_brake - p_regen
    p_batt, motor_torque = battery(p_regen)
    region = np.where(traction, np.where(w_motor <= veh.motor_base_speed_radps, 1, 2),
                      np.where(p_regen > 0, 3, np.where(braking, 4, 0)))

    def pad(x: np.ndarray, fill: float = 0.0) -> np.ndarray:
        return np.concatenate([[fill], x])

    arrays = {
        "time_s": t,
        "dt_s": pad(dt),
        "speed_ref_mps": speed_mps,
        "speed_mps": v,
        "distance_m": pad(np.cumsum(v_bar * dt)),
        "accel_mps2": pad(accel),
        "grade": grade,
        "force_inertia_n": pad(f_inertia),
        "force_rolling_n": pad(f_roll),
        "force_aero_n": pad(f_aero),
        "force_grade_n": pad(f_grade),
        "wheel_force_n": pad(force),
        "wheel_torque_nm": pad(force * veh.wheel_radius_m),
        "wheel_power_w": pad(p_wheel),
        "wheel_speed_radps": pad(w_wheel),
        "motor_speed_radps": pad(w_motor),
        "motor_torque_nm": pad(motor_torque),
        "motor_torque_limit_nm": pad(t_limit),
        "regen_power_w": pad(p_regen),
        "friction_brake_power_w": pad(p_friction),
        "battery_power_w": pad(p_batt),
        "trace_miss": pad(missed.astype(bool), False).astype(bool),
        "region_code": pad(region, 0).astype(np.int8),
    }
    return SimulationResult(
        vehicle=veh, arrays=arrays, energy_j=float(np.dot(p_batt, dt)), distance_m=float(arrays["distance_m"][-1]),
        duration_s=float(t[-1] - t[0]), trace_miss_count=int(missed.sum()),
        max_shortfall_mps=float(max(0.0, shortfall.max())), regen_j=float(np.dot(p_regen, dt)),
        friction_brake_j=float(np.dot(p_friction, dt)), traction_j=float(np.dot(p_trac, dt)))


def _recoverable(veh: Vehicle, accel, p_wheel, braking, cos_t, v_bar, w_motor):
    """Braking power [W], the part the motor could recover [W] and the motor's torque limit [N m].

    Braking is shared by axle loads (weight moves forward as the vehicle slows); only the driven
    axle(s) regenerate, within the motor envelope and above the low-speed cut-off."""
    front_share = np.clip(veh.front_static_share - accel * veh.cg_height_m / (G_MPS2 * veh.wheelbase_m), 0.0, 1.0)
    if veh.traction == "FWD":
        driven_share = front_share
    elif veh.traction == "RWD":
        driven_share = 1.0 - front_share
    else:
        driven_share = np.ones_like(front_share)
    p_brake = np.where(braking, -p_wheel, 0.0)
    if veh.brake_blending == "axle_load":
        p_driven = driven_share * p_brake
    else:  # regen_first: the driven axles take the braking force up to their grip
        grip_n = veh.tyre_road_mu * driven_share * veh.weight_n * cos_t
        p_driven = np.minimum(p_brake, grip_n * v_bar)
    t_limit = motor_torque_limit(veh, w_motor)
    regen_cap = t_limit * w_motor / veh.eta_mech
    return p_brake, np.where(v_bar >= veh.regen_min_speed_mps, np.minimum(p_driven, regen_cap), 0.0), t_limit


def _battery_power(veh: Vehicle, p_trac, p_regen, force, traction, w_motor, hvac) -> tuple[np.ndarray, np.ndarray]:
    """Battery power [W] (traction, recuperation, losses, auxiliaries and HVAC) and the motor torque [N m]."""
    torque = np.where(traction, force * veh.wheel_radius_m / (veh.gear_ratio * veh.eta_mech),
                      -np.divide(p_regen * veh.eta_mech, w_motor, out=np.zeros_like(w_motor), where=w_motor > 0))
    if veh.drivetrain_losses == "chain":
        p = p_trac / veh.eta_traction - p_regen * veh.eta_regen + veh.aux_power_w
    elif veh.drivetrain_losses == "operating_point":
        # battery terminals = motor shaft power + motor and inverter losses at the operating point
        shaft = p_trac / veh.eta_mech - p_regen * veh.eta_mech
        p = shaft + motor_loss_w(veh, torque, w_motor) + veh.aux_power_w
    else:  # the thesis's constant efficiencies
        eta_total = veh.eta_motor * veh.eta_mech * veh.eta_batt
        p = p_trac / eta_total - p_regen * eta_total + veh.aux_power_w
    return p + hvac, torque


def _regen_within_limit(veh: Vehicle, p_regen_free, battery, dt, soc_start: float | None) -> np.ndarray:
    """The recuperation within the battery's limit, tapered at high charge when ``soc_start`` is given."""
    if veh.regen_max_w is None:
        return p_regen_free
    limited = veh.regen_taper_start_soc is not None and soc_start is not None
    p_regen = np.minimum(p_regen_free, veh.regen_max_w / veh.eta_mech)
    # the state of charge depends on the recuperation it limits: iterate to the fixed point (a
    # contraction: a step's limit moves with the energy of the steps before it, ~1e-4 per W s/J)
    for _ in range(50 if limited else 0):
        p_now, _ = battery(p_regen)
        soc = soc_start - np.concatenate([[0.0], np.cumsum(p_now * dt)[:-1]]) / veh.battery_usable_j
        new = np.minimum(p_regen_free, veh.regen_max_w * regen_share_at_soc(veh, soc) / veh.eta_mech)
        done = np.max(np.abs(new - p_regen), initial=0.0) <= 1e-9 * max(veh.regen_max_w, 1.0)
        p_regen = new
        if done:
            break
    return p_regen


def trip_arrays(trip: pd.DataFrame | str, origin: str = "trip") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    frame = load_cycle(trip) if isinstance(trip, str) else as_trip(trip, origin=origin)
    return tuple(frame[c].to_numpy(dtype=float) for c in ("time_s", "speed_mps", "grade", "wind_mps"))  # type: ignore[return-value]


def simulate(vehicle: Vehicle | str, trip: pd.DataFrame | str, *, ambient_c: float | None = None,
             soc_start: float | None = None) -> SimulationResult:
    """Simulate one trip with one vehicle (backward simulation, thesis 3.1).

    Parameters
    ----------
    vehicle
        A [`Vehicle`][evopt.vehicles.vehicle.Vehicle], or the name or file of one
        ([`evopt.load_vehicle`][evopt.load_vehicle]).
    trip
        A trip DataFrame (`evopt.vehicles.cycles.as_trip` columns: ``time_s``, ``speed_mps``,
        optional ``grade``, ``wind_mps``), or a cycle name or CSV path.
    ambient_c
        Ambient temperature [degC]: adds the vehicle's HVAC load and moves the road load off its
        reference temperature. None leaves HVAC off, as on a test bench (the EPA dynamometer, the
        thesis's Table 3.2). A trip table with an ``ambient_c`` column (per sample) is used as it is;
        give the temperature once, in the column or here, not both.
    soc_start
        State of charge at the start (0-1), for the recuperation taper at high charge
        (``Vehicle.regen_taper_start_soc``); None: no taper.

    Returns
    -------
    SimulationResult
        Totals (``energy_kwh``, ``distance_km``, ``kwh_per_km``, trace-miss count and largest power
        shortfall) and the per-step table ``.steps``.
    """
    veh = load_vehicle(vehicle)
    arrays = trip_arrays(trip)
    check_trip_for(veh, arrays[1], origin=trip if isinstance(trip, str) else "trip")
    if ambient_c is not None and (isinstance(ambient_c, bool)
                                  or not (isinstance(ambient_c, (int, float, np.floating)) and -60 < ambient_c < 60)):
        raise InputError(f"ambient_c = {ambient_c!r} must be a temperature in degC within (-60, 60)")
    column = trip_ambient_c(trip)
    if column is not None:
        if ambient_c is not None:
            raise InputError("trip: column 'ambient_c' and the argument ambient_c both give the ambient "
                             "temperature; keep one")
        ambient_c = column
    if soc_start is not None:
        if not (isinstance(soc_start, (int, float, np.floating)) and 0.0 <= soc_start <= 1.0):
            raise InputError(f"soc_start = {soc_start!r} must be a state of charge in [0, 1]")
        if veh.battery_usable_j is None:
            raise InputError(f"soc_start needs the usable battery energy of vehicle {veh.name!r} (battery_usable_kwh)")
    result = simulate_arrays(veh, *arrays, ambient_c=ambient_c, soc_start=soc_start)
    ref_m = float(np.dot(0.5 * (arrays[1][1:] + arrays[1][:-1]), np.diff(arrays[0])))
    if ref_m > 1.0 and result.distance_m < 0.01 * ref_m:
        # the envelope cannot overcome the road load: the result would be NaN kWh/km
        start = np.flatnonzero(arrays[1] > 0)[0]
        raise InputError(f"vehicle {veh.name!r} cannot follow the trip: it drives {result.distance_m:.1f} m of "
                         f"{ref_m:.0f} m, its motor (at most {tractive_force_limit(veh, 0.0):.0f} N at the wheels) does "
                         f"not overcome its road load and grade from row {start}; check mass_kg ({veh.mass_kg:g} kg), "
                         "the motor limits and the grade")
    return result


def trip_ambient_c(trip: pd.DataFrame | str, origin: str = "trip") -> np.ndarray | None:
    """The ``ambient_c`` column of a trip table, checked [degC per sample]; None if it has none.

    A value that is not a number, or is outside (-60, 60) degC, is an error naming its row (a
    temperature in kelvin or Fahrenheit would otherwise pass silently).
    """
    if not isinstance(trip, pd.DataFrame) or "ambient_c" not in trip.columns:
        return None
    values = pd.to_numeric(trip["ambient_c"], errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(~(np.isfinite(values) & (values > -60) & (values < 60)))
    if len(bad):
        k = int(bad[0])
        raise InputError(f"{origin}: column 'ambient_c' is {trip['ambient_c'].iloc[k]!r} at row {k}: it must be a "
                         "temperature in degC within (-60, 60) at every row (kelvin or Fahrenheit?)")
    return values


def check_trip_for(veh: Vehicle, speed_mps: np.ndarray, origin: str = "trip") -> None:
    """Refuse a trace far above the vehicle's top speed: almost always km/h written as m/s."""
    limit = TRACE_TOP_SPEED_FACTOR * veh.top_speed_mps
    fast = np.flatnonzero(speed_mps > limit)
    if len(fast):
        k = int(fast[0])
        raise InputError(f"{origin}: column 'speed_mps' is {speed_mps[k]:.1f} m/s at row {k}, "
                         f"{speed_mps[k] / veh.top_speed_mps:.1f} x the top speed of {veh.name} "
                         f"({veh.top_speed_mps:.1f} m/s): is the speed in km/h? name the column speed_kph")


def simulate_many(pairs: Iterable[tuple[Vehicle | str, pd.DataFrame | str]]) -> list[SimulationResult]:
    """Simulate many (vehicle, trip) pairs; each distinct trip is checked and converted once.

    Parameters
    ----------
    pairs
        (vehicle, trip) pairs, each as [`simulate`][evopt.vehicles.drivetrain.simulate] takes them.

    Returns
    -------
    list of SimulationResult
        One result per pair, in order.
    """
    cache: dict[int, tuple[tuple[np.ndarray, ...], object]] = {}
    vehicles: dict[str, Vehicle] = {}
    out = []
    for vehicle, trip in pairs:
        if isinstance(vehicle, str):
            vehicle = vehicles.setdefault(vehicle, load_vehicle(vehicle))
        key = id(trip)
        if key not in cache:
            cache[key] = (trip_arrays(trip), trip)  # keep trip alive so its id stays unique
        out.append(simulate_arrays(vehicle, *cache[key][0]))
    return out


def totals_table(results: Sequence[SimulationResult]) -> pd.DataFrame:
    """Totals of many results as a DataFrame, one row each."""
    return pd.DataFrame([r.totals() for r in results])


__all__ = [
    "SimulationResult", "simulate", "simulate_many", "simulate_arrays", "totals_table", "trip_arrays",
    "wheel_force_terms", "motor_torque_limit", "tractive_force_limit", "rolling_coefficient",
    "InputError",
]
