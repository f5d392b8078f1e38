import json

import pytest

import evopt
from evopt.units import J_PER_KWH


def test_bundled_library_has_the_five_thesis_cars_and_the_generic_one():
    assert evopt.list_vehicles() == sorted([
        "bmw-i3-120ah", "renault-zoe-ze50-r135", "nissan-leaf-40kwh", "peugeot-e208", "tesla-model3-lr-awd",
        "generic-compact-ev"])


def test_unit_suffixed_keys_are_converted_to_si():
    i3 = evopt.load_vehicle("bmw-i3-120ah")
    assert i3.motor_max_power_w == pytest.approx(125e3, rel=1e-15)
    assert i3.top_speed_mps == pytest.approx(150 / 3.6, rel=1e-15)
    assert i3.battery_usable_j == pytest.approx(37.9 * J_PER_KWH, rel=1e-15)
    assert i3.wltp_range_m == pytest.approx(310e3, rel=1e-15)
    # kerb mass + 75 kg driver + 25 kg WLTP allowance
    assert i3.mass_kg == pytest.approx(1345 + 100, rel=1e-15)
    assert i3.f_aero == pytest.approx(1.2 * 0.29 * 2.38, rel=1e-15)
    assert i3.motor_base_speed_radps == pytest.approx(125e3 / 250, rel=1e-15)
    assert i3.sources["specs"].startswith("BMW")


def test_every_bundled_car_names_its_source():
    for name in evopt.list_vehicles():
        veh = evopt.load_vehicle(name)
        assert veh.sources.get("specs"), name
        if name != "generic-compact-ev":  # not a real car: no published range
            assert veh.battery_usable_kwh and veh.wltp_range_km, name


@pytest.mark.parametrize("field, value, fragment", [
    ("mass_kg", -10.0, "mass_kg"),
    ("eta_motor", 1.2, "eta_motor"),
    ("sigma", 0.9, "sigma"),
    ("traction", "AWD", "traction"),
    ("front_static_share", 1.5, "front_static_share"),
    ("f_rc", float("nan"), "f_rc"),
    ("brake_blending", "magic", "brake_blending"),
])
def test_bad_values_are_rejected_by_name(car, field, value, fragment):
    with pytest.raises(evopt.InputError, match=fragment) as info:
        car.replace(**{field: value})
    assert "test-car" in str(info.value)


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_round_trip_through_a_file(car, tmp_path, suffix):
    path = car.to_file(tmp_path / f"car{suffix}")
    assert evopt.load_vehicle(path) == car


def test_user_file_with_kw_units_and_yaml(tmp_path):
    text = """
name: my-van
kerb_mass_kg: 2000
drag_coef: 0.35
frontal_area_m2: 3.0
wheel_radius_m: 0.34
gear_ratio: 10
motor_max_power_kw: 90
motor_max_torque_nm: 300
top_speed_kph: 120
traction: FWD
wheelbase_m: 3.1
front_static_share: 0.6
"""
    path = tmp_path / "van.yaml"
    path.write_text(text)
    van = evopt.load_vehicle(path)
    assert van.motor_max_power_w == 90e3 and van.mass_kg == 2100.0


def test_unknown_and_missing_keys_are_named(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"name": "x", "mass_kg": 1000, "wings": 2}))
    with pytest.raises(evopt.InputError, match="wings"):
        evopt.load_vehicle(path)
    path.write_text(json.dumps({"name": "x", "mass_kg": 1000}))
    with pytest.raises(evopt.InputError, match="missing keys"):
        evopt.load_vehicle(path)


def test_unknown_vehicle_name():
    with pytest.raises(evopt.InputError, match="unknown vehicle 'tesla-roadster'"):
        evopt.load_vehicle("tesla-roadster")


def test_with_f_aero_sets_the_drag_coefficient(car):
    assert car.with_f_aero(0.7389).f_aero == pytest.approx(0.7389, rel=1e-14)
