"""Every problem-zoo instance is one test; plus the runner's own behaviour."""

import shutil

import pytest

from evopt import zoo
from evopt.errors import InputError

INSTANCES = zoo.discover()


def test_zoo_is_not_empty():
    assert len(INSTANCES) >= 15


@pytest.mark.parametrize("inst", INSTANCES, ids=[i.name for i in INSTANCES])
def test_instance(inst):
    assert inst.reference.get("how"), f"{inst.name}: reference.toml must say how the reference was obtained"
    status, results = zoo.run_instance(inst)
    failures = [f"{r.metric} = {r.value!r}, reference {r.reference}" for r in results if not r.passed]
    assert zoo.status_ok(status), f"{inst.name}: {status}: {failures}"
    if status == "known-miss":
        assert inst.reference.get("reason"), f"{inst.name}: a known miss must give its reason"


def test_runner_reports_a_failure_and_an_unexpected_pass(tmp_path):
    src = next(i for i in INSTANCES if i.name == "drivetrain_cruise_80kph").folder
    bad = tmp_path / "broken"
    shutil.copytree(src, bad)
    text = (bad / "reference.toml").read_text().replace("1.4656833152204929", "1.5")
    (bad / "reference.toml").write_text(text)
    (inst,) = zoo.discover(tmp_path)
    status, results = zoo.run_instance(inst)
    assert status == "FAIL" and not results[0].passed
    (bad / "reference.toml").write_text('expect = "miss"\nreason = "x"\n' + text.replace("1.5", "1.4656833152204929"))
    (inst,) = zoo.discover(tmp_path)
    assert zoo.run_instance(inst)[0] == "unexpected-pass"
    assert not zoo.status_ok("unexpected-pass")


def test_runner_errors_name_the_instance(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty: needs scenario.toml"):
        zoo.discover(tmp_path)
    with pytest.raises(InputError, match="unknown zoo instances"):
        zoo.run(["nope"])
