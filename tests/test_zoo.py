"""Every problem-zoo instance is one test; plus the runner's own behaviour."""

import shutil
from pathlib import Path

import pytest

from evopt import zoo
from evopt.errors import InputError

INSTANCES = zoo.discover()


def test_zoo_is_not_empty():
    assert len(INSTANCES) >= 15


#: metrics of the known-miss instances, computed once: the band test below perturbs the same numbers
_METRICS: dict = {}


def _metrics(inst):
    if inst.name not in _METRICS:
        _METRICS[inst.name] = zoo.instance_metrics(inst)
    return _METRICS[inst.name]


@pytest.mark.parametrize("inst", INSTANCES, ids=[i.name for i in INSTANCES])
def test_instance(inst):
    assert inst.reference.get("how"), f"{inst.name}: reference.toml must say how the reference was obtained"
    miss = any(c.get("expect") == "miss" for c in inst.reference.get("check", []))
    status, results = zoo.run_instance(inst, _metrics(inst) if miss and "expect_error" not in inst.reference
                                       else None)
    failures = [f"{r.metric} = {r.value!r}, reference {r.reference}" for r in results if not r.passed]
    assert zoo.status_ok(status), f"{inst.name}: {status}: {failures}"
    if status == "known-miss":
        assert inst.reference.get("reason"), f"{inst.name}: a known miss must give its reason"


MISSES = [i for i in INSTANCES if any(c.get("expect") == "miss" for c in i.reference.get("check", []))]


def test_every_known_miss_has_a_band():
    assert len(MISSES) >= 5
    for inst in MISSES:
        zoo.validate_reference(inst)  # raises without a band


@pytest.mark.parametrize("inst", MISSES, ids=[i.name for i in MISSES])
def test_a_known_miss_outside_its_band_fails(inst):
    metrics = _metrics(inst)
    assert zoo.evaluate(inst, metrics)[0] == "known-miss"
    for check in (c for c in inst.reference["check"] if c.get("expect") == "miss"):
        lo, hi = check["band"]
        name = check["metric"]
        if "/" in name:
            continue
        for wrong in (hi + 0.5 * (hi - lo) + 1e-9, lo - 0.5 * (hi - lo) - 1e-9, float("nan")):
            status, _ = zoo.evaluate(inst, {**metrics, name: wrong})
            # below the band can be inside the reference's tolerance: then it passes, unexpectedly
            assert status in ("FAIL", "unexpected-pass") and not zoo.status_ok(status), (name, wrong, status)


def test_the_runner_refuses_checks_that_cannot_fail(tmp_path):
    src = next(i for i in INSTANCES if i.name == "table_3_2_bmw_i3").folder
    bad = tmp_path / "noband"
    shutil.copytree(src, bad)
    text = (bad / "reference.toml").read_text()
    (bad / "reference.toml").write_text("\n".join(l for l in text.splitlines() if not l.startswith("band")))
    (inst,) = zoo.discover(tmp_path)
    with pytest.raises(InputError, match="needs band"):
        zoo.run_instance(inst)
    (bad / "reference.toml").write_text(text.replace('how = "published table"', 'how = "synthetic truth"'))
    (inst,) = zoo.discover(tmp_path)
    with pytest.raises(InputError, match="how = 'synthetic truth' must be one of"):
        zoo.run_instance(inst)


def test_runner_reports_a_failure_and_an_unexpected_pass(tmp_path):
    src = next(i for i in INSTANCES if i.name == "drivetrain_cruise_80kph").folder
    bad = tmp_path / "broken"
    shutil.copytree(src, bad)
    text = (bad / "reference.toml").read_text().replace("1.4656833152204929", "1.5")
    (bad / "reference.toml").write_text(text)
    (inst,) = zoo.discover(tmp_path)
    status, results = zoo.run_instance(inst)
    assert status == "FAIL" and not results[0].passed
    passing = text.replace("1.5", "1.4656833152204929").replace("rtol = 1e-9", 'rtol = 1e-9\nexpect = "miss"\nband = [1.4, 1.6]')
    (bad / "reference.toml").write_text('reason = "x"\n' + passing)
    (inst,) = zoo.discover(tmp_path)
    assert zoo.run_instance(inst)[0] == "unexpected-pass"
    assert not zoo.status_ok("unexpected-pass")


def test_runner_errors_name_the_instance(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty: needs scenario.toml"):
        zoo.discover(tmp_path)
    with pytest.raises(InputError, match="unknown zoo instances"):
        zoo.run(["nope"])


def test_the_readmes_known_misses_are_the_reference_files():
    # problems/README.md lists each known miss as tools/zoo_readme.py writes it from the reference
    # files: a band or a reference changed without it (or a README edited by hand) fails here
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("zoo_readme", root / "tools" / "zoo_readme.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    text = (root / "problems" / "README.md").read_text()
    assert tool.section() in text, "problems/README.md: run python tools/zoo_readme.py"
    assert "| `rolling_day_thesis_v2g_ratios` | ratio.2.1 |" in tool.section()


def test_the_zoo_is_found_from_any_working_directory(tmp_path):
    # from a checkout (the source tree's problems/) or an installed wheel (the zoo it ships inside the
    # package): evopt zoo list works outside the repository too
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "EVOPT_PROBLEMS"}
    out = subprocess.run([sys.executable, "-m", "evopt.cli", "zoo", "list", "--json"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    names = [i["name"] for i in json.loads(out.stdout)["result"]["instances"]]
    from evopt import zoo

    assert names == [i.name for i in zoo.discover()]
