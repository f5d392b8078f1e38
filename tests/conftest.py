"""Shared fixtures and the one tolerance helper of the test suite."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import evopt

G = 9.80665


def close(actual: float, expected: float, *, rtol: float = 0.0, atol: float = 0.0) -> None:
    """Assert |actual - expected| <= atol + rtol |expected|, with a readable message."""
    err = abs(actual - expected)
    assert err <= atol + rtol * abs(expected), (
        f"{actual!r} != {expected!r} (error {err:.3g}, allowed {atol + rtol * abs(expected):.3g})")


@pytest.fixture(scope="session")
def wltc() -> pd.DataFrame:
    return evopt.load_cycle("wltc_3b")


@pytest.fixture(scope="session")
def cars() -> list[evopt.Vehicle]:
    return [evopt.load_vehicle(n) for n in evopt.list_vehicles()]


@pytest.fixture()
def car() -> evopt.Vehicle:
    """A fully explicit car, independent of the bundled defaults, for closed-form checks."""
    return evopt.Vehicle(
        name="test-car", mass_kg=1500.0, sigma=1.08, f_rc=0.006, air_density_kgpm3=1.2,
        drag_coef=0.3, frontal_area_m2=2.3, wheel_radius_m=0.32, gear_ratio=9.0,
        eta_motor=0.91, eta_mech=0.96, eta_batt=0.95, motor_max_torque_nm=280.0,
        motor_max_power_w=110e3, top_speed_mps=45.0, traction="FWD", wheelbase_m=2.6,
        cg_height_m=0.5, front_static_share=0.55, aux_power_w=500.0, regen_min_speed_mps=1.0,
        brake_blending="axle_load", drivetrain_losses="constant",
    )


def trip(t: np.ndarray, v: np.ndarray, **cols: np.ndarray | float) -> pd.DataFrame:
    frame = pd.DataFrame({"time_s": t, "speed_mps": v})
    for key, value in cols.items():
        frame[key] = value
    return frame


#: tests that read the same cached computation (the BMW i3 real-trip splits, about 80 s) run on one
#: xdist worker, so the suite computes it once (pytest -n runs with --dist loadgroup)
_REAL_TRIPS = ("test_tutorial_runs[validation.md]", "test_tutorial_runs[real-data.md]")


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = item.name
        param = name[name.find("[") + 1:-1] if "[" in name else ""
        if name in _REAL_TRIPS or param.startswith("real_trips"):
            item.add_marker(pytest.mark.xdist_group("real-trips"))
        elif item.module.__name__.endswith("test_zoo") and param:
            # an instance and its band test share the instance's metrics (computed once per process)
            item.add_marker(pytest.mark.xdist_group(f"zoo-{param}"))
