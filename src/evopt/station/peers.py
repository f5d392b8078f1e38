"""The policies evopt's are compared with, in the same simulation and with the same information.

- [`LeastLaxityFirst`][evopt.station.peers.LeastLaxityFirst],
[`EarliestDeadlineFirst`][evopt.station.peers.EarliestDeadlineFirst]: at every step the station's capacity
  goes to the plugged-in vehicles in order of priority (laxity: the time left before the
  departure less the time still needed at full power; deadline: the departure), each up to its
  power and what it still needs (the sorting algorithms of ACN-Sim, Lee et al. 2021, sec. V-A);
- [`RoundRobin`][evopt.station.peers.RoundRobin]: every step an equal share of the capacity, water-filled (a vehicle
that
  needs less than its share frees the rest for the others), the limit of ACN-Sim's round robin as
  its increment goes to zero;
- [`AdaptiveChargingACN`][evopt.station.peers.AdaptiveChargingACN]: the ACN's own adaptive scheduling algorithm (Lee,
Lee, Low,
  "Adaptive Charging Networks: A Framework for Smart Electric Vehicle Charging", IEEE Trans.
  Smart Grid 12(5), 2021, sec. IV and VI): at each restart, over the rest of the plugged-in
  vehicles' stays, maximise the quick-charge utility sum_t sum_i (T - t)/T r_i(t) with the
  equal-share regulariser -1e-12 sum r_i(t)^2, subject to each vehicle's power and remaining
  energy (at most, not exactly) and the station's capacity; the first step is applied. Written
  from the paper (its code is not on PyPI): a QP in cvxpy, solved by Clarabel.

They know what evopt's policies know: the departure and energy a vehicle's ``known_*`` columns
give ([`evopt.station.unfolding`][evopt.station.unfolding]), or the truth where the table gives only that. None of
them
uses the price: they deliver energy, and the comparison says at what cost.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import pandas as pd
import scipy.sparse as sp

from .model import Day, cell_fractions
from .policies import Policy, State, duration_steps


def _rates(day: Day, fleet: pd.DataFrame, w0: int) -> tuple[np.ndarray, np.ndarray]:
    """Each vehicle's power limit at step w0 [kW] (its share of a partial step) and remaining need [kWh]."""
    rows = np.arange(len(fleet))
    frac = cell_fractions(fleet, rows, np.full(len(fleet), w0))
    present = (fleet["first_step"].to_numpy(int) <= w0) & (fleet["end_step"].to_numpy(int) > w0)
    limit = np.where(present, fleet["max_kw"].to_numpy(float) * frac, 0.0)
    return limit, np.clip(fleet["need_kwh"].to_numpy(float), 0.0, None)


class _StepRule(Policy):
    """A rule applied at every step (one step per window, no LP)."""

    def restarts(self, day: Day) -> np.ndarray:
        return np.arange(day.steps)

    def horizon_steps(self, day: Day) -> int:
        return 1

    def priority(self, day: Day, fleet: pd.DataFrame, w0: int, limit: np.ndarray, need: np.ndarray) -> np.ndarray:
        """Smaller goes first; the base rule is first come, first served (the plug-in step)."""
        first = fleet["plug_step"] if "plug_step" in fleet else fleet["first_step"]
        return first.to_numpy(float)

    def plan(self, day: Day, state: State, fleet: pd.DataFrame, w0: int, w1: int) -> np.ndarray:
        limit, need = _rates(day, fleet, w0)
        ask = np.minimum(limit, need / day.dt_h)
        order = np.lexsort((np.arange(len(fleet)), self.priority(day, fleet, w0, limit, need)))
        cap = day.station.capacity_kw
        a = ask[order]
        take = np.clip(np.minimum(a, cap - (np.cumsum(a) - a)), 0.0, None)
        out = np.zeros((len(fleet), w1 - w0))
        out[order, 0] = take
        return out


@dataclass
class LeastLaxityFirst(_StepRule):
    """Least laxity first (module docstring): the least slack before the known departure goes first."""

    name: str = "llf"

    def priority(self, day, fleet, w0, limit, need):
        left = (fleet["end_step"].to_numpy(int) - w0) * day.dt_h
        full_kw = fleet["max_kw"].to_numpy(float)
        return left - need / np.maximum(full_kw, 1e-9)


@dataclass
class EarliestDeadlineFirst(_StepRule):
    """Earliest deadline first (module docstring): the earliest known departure goes first."""

    name: str = "edf"

    def priority(self, day, fleet, w0, limit, need):
        return fleet["end_step"].to_numpy(float)


@dataclass
class RoundRobin(_StepRule):
    """Equal shares of the capacity every step, water-filled (module docstring)."""

    name: str = "round-robin"

    def plan(self, day: Day, state: State, fleet: pd.DataFrame, w0: int, w1: int) -> np.ndarray:
        limit, need = _rates(day, fleet, w0)
        ask = np.minimum(limit, need / day.dt_h)
        out = np.zeros((len(fleet), w1 - w0))
        out[:, 0] = _water_fill(ask, day.station.capacity_kw)
        return out


def _water_fill(ask: np.ndarray, cap: float) -> np.ndarray:
    """Equal shares of ``cap`` capped at each ``ask``: the level L with sum(min(ask, L)) = cap."""
    if ask.sum() <= cap:
        return ask.copy()
    a = np.sort(ask)
    n = len(a)
    used = np.cumsum(a) - a  # what the smaller asks take before each level
    level = (cap - used) / (n - np.arange(n))
    k = int(np.argmax(level <= a))
    return np.minimum(ask, level[k])


@dataclass
class AdaptiveChargingACN(Policy):
    """The ACN's adaptive scheduling algorithm (module docstring).

    Attributes
    ----------
    restart
        The period between regular restarts (default 5 min, the ACN's); it also restarts at every
        arrival and whenever the plan meets the truth.
    regulariser
        Weight of the equal-share term (default 1e-12, the paper's).
    solver
        The QP solver (default Clarabel).
    """

    restart: str | pd.Timedelta = "5min"
    regulariser: float = 1e-12
    solver: str = "CLARABEL"
    name: str = "acn-adaptive"
    replans = True

    def restarts(self, day: Day) -> np.ndarray:
        grid = np.arange(0, day.steps, duration_steps(self.restart, day, "restart"))
        v = day.vehicles
        arrivals = v["first_step"].to_numpy(int)[(v["status"] != "rejected").to_numpy()]
        return np.union1d(grid, arrivals[arrivals < day.steps])

    def horizon_steps(self, day: Day) -> int:
        return day.steps

    def plan(self, day: Day, state: State, fleet: pd.DataFrame, w0: int, w1: int) -> np.ndarray:
        out = np.zeros((len(fleet), w1 - w0))
        need = np.clip(fleet["need_kwh"].to_numpy(float), 0.0, None)
        end = np.clip(fleet["end_step"].to_numpy(int), w0 + 1, w1)
        live = np.flatnonzero(need > 1e-9)
        if not len(live):
            return out
        T = int(end[live].max()) - w0
        n_i = end[live] - np.maximum(fleet["first_step"].to_numpy(int)[live], w0)
        n_i = np.maximum(n_i, 0)
        veh = np.repeat(np.arange(len(live)), n_i)
        start = np.maximum(fleet["first_step"].to_numpy(int)[live], w0) - w0
        offsets = np.concatenate([[0], np.cumsum(n_i)[:-1]])
        step = start[veh] + (np.arange(len(veh)) - offsets[veh])
        frac = cell_fractions(fleet, live[veh], step + w0)
        upper = fleet["max_kw"].to_numpy(float)[live][veh] * frac
        dt = day.dt_h
        r = cp.Variable(len(veh), bounds=[np.zeros(len(veh)), upper], name="acn_rate_kw")
        S = sp.csr_matrix((np.ones(len(veh)), (step, np.arange(len(veh)))), shape=(T, len(veh)))
        V = sp.csr_matrix((np.full(len(veh), dt), (veh, np.arange(len(veh)))), shape=(len(live), len(veh)))
        weight = (T - step) / T
        utility = weight @ r - self.regulariser * cp.sum_squares(r)
        cons = [V @ r <= need[live], S @ r <= day.station.capacity_kw]
        prob = cp.Problem(cp.Maximize(utility), cons)
        t = time.perf_counter()
        prob.solve(solver=self.solver)
        self.seconds = getattr(self, "seconds", 0.0) + time.perf_counter() - t
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or r.value is None:
            from ..errors import SolverError

            raise SolverError(f"{self.name}: the QP at step {w0} ended {prob.status}")
        val = np.clip(r.value, 0.0, upper)
        # the plan's cells within the engine's window
        keep = step < w1 - w0
        out[live[veh[keep]], step[keep]] = val[keep]
        # the solver's tolerance must not exceed the station's capacity
        total = out.sum(axis=0)
        over = total > day.station.capacity_kw
        if over.any():
            out[:, over] *= day.station.capacity_kw / total[over]
        return out
