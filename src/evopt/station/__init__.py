"""The charging station: its model, the LP builders, the scheduling policies and the queue.

- :mod:`evopt.station.model`: :class:`Station`, :class:`Storage`, :class:`PortGroup` and
  :func:`prepare_day` (the checked inputs on the step grid);
- :mod:`evopt.station.builders`: the constraint builders the LP of a window is assembled from;
- :mod:`evopt.station.policies`: what enters a window, what is frozen and what ties a window's
  end to the rest of the day (:class:`Offline`, :class:`MPC`, :class:`ThesisPolicy`);
- :mod:`evopt.station.schedule`: the rolling engine :func:`schedule_day`, the uncontrolled
  baseline and :class:`ScheduleResult`;
- :mod:`evopt.station.unfolding`: sessions as they unfold (plans on what is known, a day on what is true);
- :mod:`evopt.station.peers`: least laxity first, earliest deadline first, round robin, the ACN's
  adaptive scheduler; :mod:`evopt.station.value`: the value-of-prediction table on real days;
- :mod:`evopt.station.queue`: the rule-based queue; :mod:`evopt.station.scenarios`: the thesis day.
"""

from .model import Day, PortGroup, Station, Storage, check_vehicles, prepare_day
from .policies import MPC, IntervalMPC, Offline, Policy, ScenarioMPC, ThesisPolicy, get_policy
from .peers import AdaptiveChargingACN, EarliestDeadlineFirst, LeastLaxityFirst, RoundRobin
from .unfolding import with_known
from .schedule import ScheduleResult, schedule_day, uncontrolled_day
from .queue import QueueResult, run_queue

__all__ = ["Station", "Storage", "PortGroup", "Day", "prepare_day", "check_vehicles",
           "Policy", "Offline", "MPC", "IntervalMPC", "ScenarioMPC", "ThesisPolicy", "get_policy",
           "LeastLaxityFirst", "EarliestDeadlineFirst", "RoundRobin", "AdaptiveChargingACN", "with_known",
           "schedule_day", "uncontrolled_day", "ScheduleResult", "run_queue", "QueueResult"]
