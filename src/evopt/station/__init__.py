"""The charging station: its model, the LP builders, the scheduling policies and the queue.

- [`evopt.station.model`][evopt.station.model]: [`Station`][evopt.station.model.Station],
[`Storage`][evopt.station.model.Storage], [`PortGroup`][evopt.station.model.PortGroup] and
  [`prepare_day`][evopt.station.model.prepare_day] (the checked inputs on the step grid);
- [`evopt.station.builders`][evopt.station.builders]: the constraint builders the LP of a window is assembled from;
- [`evopt.station.policies`][evopt.station.policies]: what enters a window, what is frozen and what ties a window's
  end to the rest of the day ([`Offline`][evopt.station.policies.Offline], [`MPC`][evopt.station.policies.MPC],
  [`ThesisPolicy`][evopt.station.policies.ThesisPolicy]);
- [`evopt.station.schedule`][evopt.station.schedule]: the rolling engine
[`schedule_day`][evopt.station.schedule.schedule_day], the uncontrolled
  baseline and [`ScheduleResult`][evopt.station.schedule.ScheduleResult];
- [`evopt.station.unfolding`][evopt.station.unfolding]: sessions as they unfold (plans on what is known, a day on what
is true);
- [`evopt.station.peers`][evopt.station.peers]: least laxity first, earliest deadline first, round robin, the ACN's
  adaptive scheduler; [`evopt.station.value`][evopt.station.value]: the value-of-prediction table on real days;
- `evopt.station.queue`: the rule-based queue; `evopt.station.scenarios`: the thesis day.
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
