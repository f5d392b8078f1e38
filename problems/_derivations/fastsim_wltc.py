"""The fastsim_wltc_* references: NREL FASTSim 2.1.5 on each car's public specs over WLTC class 3b.

Run in an environment with FASTSim and without evopt (the two are never imported together):

    python -m venv /tmp/fsenv && /tmp/fsenv/bin/pip install fastsim==2.1.5 tomli
    /tmp/fsenv/bin/python problems/_derivations/fastsim_wltc.py

The template is FASTSim's own vehicle database entry 20 (2016 Nissan Leaf 30 kWh, a BEV); each car's public
specs replace its mass, drag, frontal area, wheel radius, motor power, battery size and traction; the rolling
coefficient is the thesis's tyre-only 0.004 and the auxiliary load 750 W, as in the instances. Everything else
(FASTSim's motor efficiency map, its regenerative-braking model, no sigma factor, no speed term in rolling
resistance) is FASTSim's own; the efficiencies are the thesis's constants (motor 0.90, transmission 0.97, battery
0.97 each way), so that the two programs share the drivetrain's assumptions and differ in their own modelling. The cycle is FASTSim's bundled wltc_3b.csv. The printed kWh/km is battery-side
(the battery's output energy, net of regeneration, over the distance driven): the values in reference.toml.
"""
from pathlib import Path

import numpy as np
import tomli
from fastsim import cycle, simdrive, vehicle

HERE = Path(__file__).resolve().parent
VEHICLES = HERE.parents[1] / "src" / "evopt" / "data" / "vehicles"
CARS = {"bmw_i3": "bmw-i3-120ah", "nissan_leaf": "nissan-leaf-40kwh", "peugeot_e208": "peugeot-e208",
        "renault_zoe": "renault-zoe-ze50-r135", "tesla_model3": "tesla-model3-lr-awd"}
TEST_MASS_ALLOWANCE_KG = 100.0  # WLTP: kerb mass + 75 kg driver + 25 kg (UN GTR 15), as the instances' cars
F_RC, AUX_KW = 0.004, 0.75
ETA_MOTOR, ETA_MECH, ETA_BATT = 0.90, 0.97, 0.97  # the thesis's constant efficiencies, as the instances' cars


def specs(name: str) -> dict:
    """A car's public specs from its bundled TOML file (data, not code)."""
    with open(VEHICLES / f"{name}.toml", "rb") as fh:
        return tomli.load(fh)


def kwh_per_km(name: str, constant_efficiency: bool = True) -> tuple[float, float]:
    """Battery-side kWh/km and the distance driven [km]; ``constant_efficiency``: the thesis model's motor 0.90,
    transmission 0.97 and battery 0.97 each way in place of FASTSim's own motor map and efficiencies."""
    s = specs(name)
    veh = vehicle.Vehicle.from_vehdb(20)
    veh.veh_override_kg = float(s["kerb_mass_kg"]) + TEST_MASS_ALLOWANCE_KG
    veh.drag_coef = float(s["drag_coef"])
    veh.frontal_area_m2 = float(s["frontal_area_m2"])
    veh.wheel_radius_m = float(s["wheel_radius_m"])
    veh.wheel_rr_coef = F_RC
    veh.aux_kw = AUX_KW
    veh.mc_max_kw = float(s["motor_max_power_kw"])
    veh.ess_max_kwh = float(s["battery_usable_kwh"]) / 0.9  # FASTSim uses 5-95 % of the rated size
    veh.ess_max_kw = 2 * veh.mc_max_kw
    veh.fwd_wheels = s.get("traction", "FWD") == "FWD"
    if constant_efficiency:
        veh.mc_eff_map = np.full(len(veh.mc_eff_map), ETA_MOTOR)
        veh.trans_eff = ETA_MECH
        veh.ess_round_trip_eff = ETA_BATT ** 2
    veh.set_derived()
    cyc = cycle.Cycle.from_file("wltc_3b")
    sim = simdrive.SimDrive(cyc, veh)
    sim.sim_drive()
    dt = np.diff(np.asarray(sim.cyc.time_s), prepend=0.0)
    e_kwh = float(np.sum(np.asarray(sim.ess_kw_out_ach) * dt) / 3600.0)
    dist_km = float(np.sum(np.asarray(sim.mps_ach) * dt) / 1000.0)
    return e_kwh / dist_km, dist_km


def shared_physics(name: str) -> dict[str, float]:
    """What the instance gives evopt so that both programs model the same car: FASTSim's speed-independent
    rolling resistance as a road load A = m g f_rc, B = 0, C = rho C_d A_f / 2, and FASTSim's rotating
    inertia (four wheels of the template's 0.815 kg m^2) as the mass factor sigma = 1 + 4 J / (r^2 m)."""
    s = specs(name)
    mass = float(s["kerb_mass_kg"]) + TEST_MASS_ALLOWANCE_KG
    template = vehicle.Vehicle.from_vehdb(20)
    return {"road_load_a_n": mass * 9.80665 * F_RC, "road_load_b_n_per_mps": 0.0,
            "road_load_c_n_per_mps2": 0.5 * 1.2 * float(s["drag_coef"]) * float(s["frontal_area_m2"]),
            "sigma": 1.0 + template.num_wheels * template.wheel_inertia_kg_m2 / (float(s["wheel_radius_m"]) ** 2 * mass)}


if __name__ == "__main__":
    for instance, name in CARS.items():
        value, dist = kwh_per_km(name)
        own, _ = kwh_per_km(name, constant_efficiency=False)
        print(f"fastsim_wltc_{instance}: kwh_per_km {value:.4f} over {dist:.3f} km "
              f"(with FASTSim's own efficiencies {own:.4f}); evopt inputs "
              + ", ".join(f"{k} = {v:.6g}" for k, v in shared_physics(name).items()))
