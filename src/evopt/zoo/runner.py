"""The zoo's runner: instances found, references validated, checks evaluated."""

from __future__ import annotations

import math
import os
import re
import textwrap
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import InputError
from .inputs import Metrics
from .kinds import KINDS


# Runner ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Instance:
    """One zoo instance (a folder)."""

    name: str
    folder: Path
    scenario: dict[str, Any]
    reference: dict[str, Any]

    @property
    def kind(self) -> str:
        return str(self.scenario.get("kind", "?"))


@dataclass(frozen=True)
class CheckResult:
    instance: str
    kind: str
    metric: str
    value: float
    reference: str
    error: float
    passed: bool
    seconds: float


def default_root() -> Path:
    """The zoo folder: ``$EVOPT_PROBLEMS``, else ``problems/`` next to the source tree (a checkout),
    else the first ``problems/`` holding zoo instances in the working directory or a parent of it
    (an installed wheel run inside the repository), else the zoo the wheel ships (``evopt/problems``)."""

    env = os.environ.get("EVOPT_PROBLEMS")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in [*here.parents, Path.cwd(), *Path.cwd().parents]:
        candidate = parent / "problems"
        if candidate.is_dir() and any(candidate.glob("*/scenario.toml")):
            return candidate
    # an installed wheel carries the zoo inside the package (setup.py's build step)
    packaged = here.parents[1] / "problems"
    if packaged.is_dir() and any(packaged.glob("*/scenario.toml")):
        return packaged
    raise InputError("no problem zoo found: run evopt zoo inside the evopt repository, or pass --root "
                     "(its problems/ folder), or set EVOPT_PROBLEMS")


def discover(root: Path | None = None) -> list[Instance]:
    """Every instance folder under ``root`` (folders whose name starts with ``_`` are skipped)."""
    root = default_root() if root is None else Path(root)
    if not root.is_dir():
        raise InputError(f"problem zoo folder {root} does not exist")
    out = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(("_", "."))):
        scen, ref = folder / "scenario.toml", folder / "reference.toml"
        if not scen.is_file() or not ref.is_file():
            raise InputError(f"zoo instance {folder.name}: needs scenario.toml and reference.toml")
        try:
            out.append(Instance(folder.name, folder, tomllib.loads(scen.read_text()), tomllib.loads(ref.read_text())))
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"zoo instance {folder.name}: invalid TOML: {exc}") from None
    names = {i.name for i in out}
    for inst in out:
        partner = inst.reference.get("paired_with")
        if partner is not None and partner not in names:
            raise InputError(f"zoo instance {inst.name}: paired_with = {partner!r} is not an instance")
    return out


def _metric(metrics: Metrics, name: str, instance: str) -> float:
    if name in metrics:
        return metrics[name]
    if "/" in name:
        num, den = name.split("/", 1)
        return _metric(metrics, num, instance) / _metric(metrics, den, instance)
    raise InputError(f"zoo instance {instance}: metric {name!r} not produced; available: {sorted(metrics)}")


#: how a reference may be obtained; ``how`` in reference.toml must be one of these
HOW = {
    "closed form": "worked by hand from the model's equations (a derivation is given)",
    "hand-worked": "a small case worked by hand, step by step",
    "second formulation": "the same problem formulated and solved separately (numpy, scipy, another solver)",
    "independent re-implementation": "a plain re-implementation of the rule that does not import evopt",
    "independent model": "another program's result on the same inputs (NREL FASTSim)",
    "published table": "a figure printed in the thesis or a public source",
    "statistical": "synthetic data with a known truth, over stated seeds, against a stated bound",
    "consistency check": "evopt's own model inverted on exact data it produced: a check of the "
                         "implementation, not of the model",
    "measured": "real measurements (logged battery energy of real trips), never fitted to the instance's data",
}


def _check(check: dict[str, Any], value: float) -> tuple[str, float, bool]:
    if "value" in check:
        ref = float(check["value"])
        rtol, atol = float(check.get("rtol", 0.0)), float(check.get("atol", 0.0))
        err = abs(value - ref)
        ok = math.isfinite(value) and err <= atol + rtol * abs(ref)
        rel = err / abs(ref) if ref != 0 else err
        tol = f"rtol {rtol:g}" if rtol else f"atol {atol:g}"
        return f"{ref:.6g} ({tol})", rel, ok
    lo, hi = float(check.get("min", -math.inf)), float(check.get("max", math.inf))
    ok = math.isfinite(value) and lo <= value <= hi
    err = max(lo - value, value - hi, 0.0) if math.isfinite(value) else math.inf
    return f"[{lo:g}, {hi:g}]", err, ok


def known_miss_table(instances: list["Instance"] | None = None) -> str:
    """The zoo's known misses as a Markdown table (instance, metric, reference, the band it is
    expected in), from the reference files: what ``problems/README.md`` lists, generated so that it
    cannot drift from them."""
    rows = ["| instance | metric | reference | expected in |", "|---|---|---|---|"]
    for inst in discover() if instances is None else instances:
        for c in inst.reference.get("check", []):
            if c.get("expect") != "miss":
                continue
            ref, _, _ = _check(c, float(c.get("value", c.get("min", 0.0))))
            lo, hi = c["band"]
            rows.append(f"| `{inst.name}` | {c['metric']} | {ref} | [{float(lo):g}, {float(hi):g}] |")
    return "\n".join(rows)


def known_miss_notes(prefix: str, instances: list["Instance"] | None = None, width: int = 110) -> list[str]:
    """One line per known miss whose instance name starts with ``prefix``: the instance, the band its
    value is held in and the first sentence of its reason, from the reference files (what
    ``evopt validate`` prints under each table, so that a miss is explained where it is shown)."""

    out = []
    for inst in discover() if instances is None else instances:
        if not inst.name.startswith(prefix):
            continue
        bands = [f"{c['metric']} in [{float(c['band'][0]):g}, {float(c['band'][1]):g}]"
                 for c in inst.reference.get("check", []) if c.get("expect") == "miss"]
        if not bands:
            continue
        reason = " ".join(str(inst.reference.get("reason", "")).split())
        sentences, first = re.split(r"(?<=\.)\s(?=[A-Z(])", reason), ""
        for sentence in sentences:  # enough sentences to say why (some open with the measured values)
            first = f"{first} {sentence}".strip()
            if len(first) >= 120:
                break
        text = f"known miss {inst.name} ({'; '.join(bands)}): {first}"
        out.append(textwrap.fill(text, width, subsequent_indent="    "))
    return out


def validate_reference(inst: "Instance") -> None:
    """Refuse a reference.toml whose checks could not fail or whose label is not one of `HOW`."""
    ref = inst.reference
    how = ref.get("how")
    if how not in HOW:
        raise InputError(f"zoo instance {inst.name}: how = {how!r} must be one of {sorted(HOW)}")
    if how == "statistical" and "seeds" not in inst.scenario and "seed" not in inst.scenario.get("inputs", {}):
        raise InputError(f"zoo instance {inst.name}: a statistical reference must state its seeds "
                         "(inputs.seed, or seeds = {{first, count}})")
    scale = inst.scenario.get("inputs", {}).get("noise_scale")
    if scale is not None and float(scale) != 1.0:
        reason = inst.scenario.get("noise_scale_reason") or inst.scenario.get("inputs", {}).get("noise_scale_reason")
        if not reason or not ref.get("paired_with"):
            raise InputError(f"zoo instance {inst.name}: noise_scale = {scale} is chosen freely: state "
                             "noise_scale_reason in scenario.toml and paired_with (the realistic-noise instance "
                             "held to the thesis's own figure) in reference.toml")
    if "expect_error" in ref:
        return
    checks = ref.get("check", [])
    if not checks:
        raise InputError(f"zoo instance {inst.name}: reference.toml has no [[check]]")
    for c in checks:
        if "metric" not in c or not ({"value", "min", "max"} & set(c)):
            raise InputError(f"zoo instance {inst.name}: every check needs a metric and a value, min or max "
                             f"(a check without a bound cannot fail): {c}")
        if "value" in c and "rtol" not in c and "atol" not in c and float(c["value"]) != float(c["value"]):
            raise InputError(f"zoo instance {inst.name}: check {c['metric']!r} has a NaN value")
    misses = [c for c in checks if c.get("expect") == "miss"]
    if ref.get("expect") == "miss" or misses:
        if not ref.get("reason"):
            raise InputError(f"zoo instance {inst.name}: a known miss must give its reason")
        if not misses:
            raise InputError(f"zoo instance {inst.name}: expect = 'miss' needs at least one check with "
                             "expect = 'miss' and its band = [low, high]")
    for c in misses:
        band = c.get("band")
        if not (isinstance(band, list) and len(band) == 2 and float(band[0]) < float(band[1])):
            raise InputError(f"zoo instance {inst.name}: check {c.get('metric')!r} is a known miss and needs "
                             "band = [low, high], the range it is expected in")


def evaluate(inst: "Instance", metrics: Metrics, seconds: float = 0.0) -> tuple[str, list["CheckResult"]]:
    """The status of an instance from its metrics (see the module docstring for the rules).

    A check marked ``expect = "miss"`` must leave its reference *and* stay inside its ``band``:
    outside the band (or NaN) is ``FAIL``, passing the reference is ``unexpected-pass``.
    """
    validate_reference(inst)
    results, status = [], "pass"
    misses = 0
    for check in inst.reference["check"]:
        value = _metric(metrics, check["metric"], inst.name)
        ref, err, ok = _check(check, value)
        if check.get("expect") == "miss":
            lo, hi = (float(x) for x in check["band"])
            in_band = math.isfinite(value) and lo <= value <= hi
            ref = f"{ref}; known miss, band [{lo:g}, {hi:g}]"
            if ok:
                status = "FAIL" if status == "FAIL" else "unexpected-pass"
            elif not in_band:
                status = "FAIL"
            else:
                misses += 1
            ok = in_band and not ok
        elif not ok:
            status = "FAIL"
        results.append(CheckResult(inst.name, inst.kind, check["metric"], value, ref, err, ok, seconds))
    if status == "pass" and misses:
        status = "known-miss"
    return status, results


def _seeded_metrics(inst: "Instance") -> Metrics:
    """Run an instance once per seed of ``seeds = {first, count}``: metrics ``mean.M``, ``min.M``, ``max.M``."""
    spec = inst.scenario["seeds"]
    if not (isinstance(spec, dict) and {"first", "count"} <= set(spec)):
        raise InputError(f"zoo instance {inst.name}: seeds must be {{first = N, count = K}}")
    runs = []
    for seed in range(int(spec["first"]), int(spec["first"]) + int(spec["count"])):
        scenario = {**inst.scenario, "inputs": {**inst.scenario.get("inputs", {}), "seed": seed}}
        runs.append(KINDS[inst.kind](scenario, inst.folder))
    common = set.intersection(*(set(r) for r in runs))
    out: Metrics = {"seeds": float(len(runs))}
    for name in sorted(common):
        values = np.array([r[name] for r in runs], dtype=float)
        out[f"mean.{name}"], out[f"min.{name}"], out[f"max.{name}"] = (float(values.mean()), float(values.min()),
                                                                       float(values.max()))
    return out


def run_instance(inst: Instance, metrics: Metrics | None = None) -> tuple[str, list[CheckResult]]:
    """Run one instance; returns its status and one result per check. ``metrics`` already computed by
    `instance_metrics` are evaluated as they are (the instance is not run again)."""
    if inst.kind not in KINDS:
        raise InputError(f"zoo instance {inst.name}: unknown kind {inst.kind!r}; known: {sorted(KINDS)}")
    validate_reference(inst)
    start = time.perf_counter()
    expected_error = inst.reference.get("expect_error")
    if expected_error is not None:
        # a degenerate member: the right answer is a clear error saying why
        try:
            KINDS[inst.kind](inst.scenario, inst.folder)
        except InputError as exc:
            ok = expected_error.lower() in str(exc).lower()
            result = CheckResult(inst.name, inst.kind, "raises InputError", float(ok), f"contains {expected_error!r}",
                                 0.0 if ok else 1.0, ok, time.perf_counter() - start)
            return ("pass" if ok else "FAIL"), [result]
        return "FAIL", [CheckResult(inst.name, inst.kind, "raises InputError", 0.0, f"contains {expected_error!r}",
                                    1.0, False, time.perf_counter() - start)]
    if metrics is None:
        metrics = instance_metrics(inst)
    return evaluate(inst, metrics, time.perf_counter() - start)


def instance_metrics(inst: Instance) -> Metrics:
    """The metrics of one instance (its kind's function, over its seeds if it has them)."""
    return _seeded_metrics(inst) if "seeds" in inst.scenario else KINDS[inst.kind](inst.scenario, inst.folder)


def status_ok(status: str) -> bool:
    """Whether a status leaves the zoo green."""
    return status in ("pass", "known-miss")


def run(names: list[str] | None = None, root: Path | None = None) -> pd.DataFrame:
    """Run the zoo (or the named instances) and return one row per check."""
    instances = discover(root)
    if names:
        known = {i.name for i in instances}
        unknown = [n for n in names if n not in known]
        if unknown:
            raise InputError(f"unknown zoo instances {unknown}; see `evopt zoo list`")
        instances = [i for i in instances if i.name in names]
    rows = []
    for inst in instances:
        status, results = run_instance(inst)
        for r in results:
            rows.append({"instance": r.instance, "kind": r.kind, "status": status, "metric": r.metric,
                         "value": r.value, "reference": r.reference, "error": r.error,
                         "check_passed": r.passed, "time_s": r.seconds})
    return pd.DataFrame(rows)
