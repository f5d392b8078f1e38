"""The problem zoo: regression instances with independently obtained references.

Each folder under ``problems/`` is one instance: ``scenario.toml`` names the problem ``kind`` and
its inputs; ``reference.toml`` says how the reference was obtained (``how``, ``source``) and lists
``[[check]]`` entries, each a metric with its expected ``value`` and tolerance (``rtol``/``atol``)
or bounds (``min``/``max``). A metric may be a ratio of two metrics, ``"a/b"``. An instance
whose honest result is known to leave its reference sets ``expect = "miss"`` with a ``reason``:
each check expected to miss carries ``expect = "miss"`` and the ``band = [low, high]`` it is
expected in. It then reports ``known-miss``; a value outside its band (or NaN) is ``FAIL``, and
should it ever pass its reference, ``unexpected-pass`` (a failure too, so that the reason is
revisited). ``how`` is one of `HOW`, and says truthfully how the reference was obtained.
An instance with ``seeds = {first, count}`` runs once per seed and checks ``mean.M``, ``min.M``
and ``max.M`` of every metric M (a flag's mean is its rate).

Kinds are the functions in `KINDS`; adding an instance of an existing kind is adding a
folder, nothing else.
"""

from .inputs import Metrics
from .kinds import KINDS
from .runner import (HOW, CheckResult, Instance, default_root, discover, evaluate, instance_metrics,
                     known_miss_notes, known_miss_table, run, run_instance, status_ok, validate_reference)
from .station import rolling_window_case, window_objective
from .vehicles import wheel_work_balance

__all__ = ["HOW", "KINDS", "CheckResult", "Instance", "Metrics", "default_root", "discover", "evaluate",
           "instance_metrics", "known_miss_notes", "known_miss_table", "rolling_window_case", "run", "run_instance",
           "status_ok", "validate_reference", "window_objective", "wheel_work_balance"]
