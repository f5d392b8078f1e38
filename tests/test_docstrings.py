"""The API reference's parameter tables: numpy-style docstrings that match the signatures.

mkdocstrings renders a docstring's Parameters/Attributes section as a table; a parameter missing
from it, or a documented name the signature no longer has, is a defect a reader meets. The
check parses the docstrings with griffe, the parser the docs site uses.
"""

import logging

import pytest

import griffe  # griffelib, in the test extra

#: the functions and classes a user calls first (docs/api.md lists them); every parameter documented
CORE = [
    "vehicles.drivetrain.simulate", "vehicles.drivetrain.simulate_many", "vehicles.vehicle.load_vehicle",
    "station.schedule.schedule_day", "station.schedule.uncontrolled_day", "demand.prediction.predict_demand",
    "station.queue.run_queue", "estimation.parameters.characterise", "estimation.parameters.estimate_road_load",
    "estimation.parameters.estimate_mass", "estimation.parameters.estimate_from_energy",
    "estimation.state_estimation.estimate_states", "estimation.battery_model.estimate_battery_model",
    "io.sessions.read_acn", "io.sessions.read_dundee", "io.trip_logs.read_trip_log", "io.trip_logs.load_trip_log",
    "station.scenario_file.load_scenario", "station.scenario_file.run_scenario", "station.scenario_file.write_example",
    "station.policies.MPC", "station.policies.Offline", "station.policies.ThesisPolicy",
    "station.model.Station", "station.model.Storage", "station.model.PortGroup",
    "fleet.characterise.characterise", "fleet.days.schedule_days", "fleet.synthetic.write_synthetic_fleet",
    "vehicles.population.calibrate_to_figure", "vehicles.population.epa_population",
]
#: the modules docs/api.md renders
MODULES = ["vehicles.vehicle", "vehicles.drivetrain", "vehicles.losses", "vehicles.population", "estimation.parameters",
           "estimation.battery_model", "estimation.state_estimation", "demand.prediction", "station.model",
           "station.policies", "station.builders", "station.schedule", "station.scenario_file", "io.sessions",
           "io.trip_logs", "fleet.characterise", "fleet.days", "fleet.synthetic"]


@pytest.fixture(scope="module")
def package():
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "src"
    return griffe.load("evopt", search_paths=[str(src)], docstring_parser="numpy")


def _documented(obj) -> set[str]:
    kinds = (griffe.DocstringSectionKind.parameters, griffe.DocstringSectionKind.attributes)
    names: set[str] = set()
    for section in obj.docstring.parsed if obj.docstring else []:
        if section.kind in kinds:
            for item in section.value:
                names |= {n.strip() for n in item.name.split(",")}
    return names


def _signature(path: str) -> list[str]:
    """The parameters a caller passes, from the live object (a class: its constructor's)."""
    import importlib
    import inspect

    module, name = f"evopt.{path}".rsplit(".", 1)
    out = []
    for p in inspect.signature(getattr(importlib.import_module(module), name)).parameters.values():
        star = {p.VAR_KEYWORD: "**", p.VAR_POSITIONAL: "*"}.get(p.kind, "")
        out.append(star + p.name)
    return out


@pytest.mark.parametrize("path", CORE)
def test_every_parameter_is_documented(package, path):
    obj = package[path]
    documented = _documented(obj)
    wanted = _signature(path)
    missing = [n for n in wanted if n not in documented]
    stale = sorted(documented - set(wanted))
    assert not missing, f"{path}: parameters without a docstring entry: {missing}"
    assert not stale, f"{path}: docstring entries the signature does not have: {stale}"


@pytest.mark.parametrize("module", MODULES)
def test_docstrings_parse_without_warnings(package, module, caplog):
    caplog.set_level(logging.WARNING, logger="griffe")
    for obj in [package[module], *package[module].members.values()]:
        if obj.is_alias or obj.name.startswith("_"):
            continue
        for o in [obj, *(m for m in obj.members.values() if not m.is_alias and not m.name.startswith("_"))] \
                if obj.is_class else [obj]:
            if o.docstring:
                o.docstring.parse("numpy")  # not the cached .parsed: parsing logs the warnings
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert not warnings, f"{module}: {len(warnings)} docstring warnings, first: {warnings[:3]}"
