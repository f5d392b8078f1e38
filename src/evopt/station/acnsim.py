"""ACN-Sim (``acnportal``, the Caltech ACN's simulator) as an independent simulator of a session day.

`acnsim_day` runs one day's sessions through ACN-Sim with an algorithm (acnportal's own, or
`EvoptAlgorithm`, evopt's LP inside it) and returns what each car received. The information
is the same as evopt's unfolding engine gives its policies ([`evopt.station.unfolding`][evopt.station.unfolding]):
ACN-Sim's
``requested_energy`` and ``estimated_departure`` are the ``known_*`` values, its battery holds the true
energy (a car stops drawing when full) and its unplug event is the true departure. The network is
one EVSE per session (the port groups never run short on these days) at 208 V, single phase, with the
station's capacity as one aggregate current limit.

``acnportal`` is optional (``pip install "evopt[acn]"``); `available` says whether it imports.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..errors import InputError

#: the ACN's EVSE voltage [V] (208 V three-phase service, each EVSE on two legs)
VOLTAGE_V = 208.0


def available() -> bool:
    """Whether acnportal imports here."""
    try:
        import acnportal.acnsim  # noqa: F401
    except ImportError:
        return False
    return True


def _need() -> None:
    if not available():
        raise InputError("ACN-Sim needs acnportal: pip install acnportal (or evopt[acn])")


def acnsim_day(vehicles: pd.DataFrame, capacity_kw: float, start: pd.Timestamp, algorithm, *,
               period_min: float = 5.0, hours: float = 36.0, max_recompute: int | None = 1) -> pd.DataFrame:
    """One day of sessions in ACN-Sim (module docstring).

    Parameters
    ----------
    vehicles
        vehicle_id, arrival, departure, energy_kwh (the truth), max_kw, and optionally
        known_energy_kwh and known_departure (what the algorithm sees; default the truth).
    capacity_kw
        The station's capacity [kW], an aggregate current limit at `VOLTAGE_V`.
    start
        The day's first period (local midnight).
    algorithm
        An acnportal algorithm (``acnportal.algorithms.SortedSchedulingAlgo(...)``, ``RoundRobin``,
        ``UncontrolledCharging``) or `EvoptAlgorithm`.
    period_min, hours
        ACN-Sim's period [min] and the day's length [h]; a stay beyond it is cut there.
    max_recompute
        Periods between schedule calls when no event occurs (default 1: every period).

    Returns
    -------
    pandas.DataFrame
        vehicle_id, delivered_kwh (what ACN-Sim's battery took), requested_kwh, true_kwh.
    """
    _need()
    from acnportal import acnsim

    v = vehicles.reset_index(drop=True)
    dt = pd.Timedelta(minutes=period_min)
    last = int(round(pd.Timedelta(hours=hours) / dt))

    def period(t: pd.Series, up: bool) -> np.ndarray:
        x = ((t - start) / dt).to_numpy(float)
        return (np.ceil(x - 1e-9) if up else np.floor(x + 1e-9)).astype(int)

    arr = np.clip(period(v.arrival, False), 0, last - 1)
    dep = np.clip(np.maximum(period(v.departure, True), arr + 1), 1, last)
    known_dep = v["known_departure"] if "known_departure" in v else v.departure
    est = np.clip(np.maximum(period(known_dep, True), arr + 1), 1, None)
    known_e = v["known_energy_kwh"].to_numpy(float) if "known_energy_kwh" in v else v.energy_kwh.to_numpy(float)
    max_kw = v["max_kw"].to_numpy(float)
    network = acnsim.ChargingNetwork()
    ids = [f"evse-{k}" for k in range(len(v))]
    for k, sid in enumerate(ids):
        network.register_evse(acnsim.EVSE(sid, max_rate=max_kw[k] * 1000 / VOLTAGE_V), VOLTAGE_V, 0)
    network.add_constraint(acnsim.Current(ids), capacity_kw * 1000 / VOLTAGE_V, name="station capacity")
    events = []
    for k in range(len(v)):
        true_kwh = float(v.energy_kwh.iat[k])
        # the battery holds the true energy: it stops drawing when full, whatever was requested
        battery = acnsim.Battery(capacity=max(true_kwh, 1e-9), init_charge=0.0, max_power=max_kw[k])
        ev = acnsim.EV(int(arr[k]), int(dep[k]), float(known_e[k]), ids[k], str(v.vehicle_id.iat[k]), battery,
                       estimated_departure=int(est[k]))
        events.append(acnsim.PluginEvent(int(arr[k]), ev))
    queue = acnsim.EventQueue(events)
    if max_recompute is not None:
        algorithm.max_recompute = max_recompute
    sim = acnsim.Simulator(network, algorithm, queue, start.to_pydatetime(), period=period_min, verbose=False)
    if isinstance(algorithm, EvoptAlgorithm):
        algorithm.bind(start, period_min)
    sim.run()
    got = {ev.session_id: ev.energy_delivered for ev in sim.ev_history.values()}
    return pd.DataFrame({"vehicle_id": v.vehicle_id.astype(str), "delivered_kwh": [got.get(str(i), 0.0)
                                                                                   for i in v.vehicle_id],
                         "requested_kwh": known_e, "true_kwh": v.energy_kwh.to_numpy(float)})


def _base():
    _need()
    from acnportal.algorithms import BaseAlgorithm

    return BaseAlgorithm


class EvoptAlgorithm:
    """evopt's station LP as an ACN-Sim algorithm: at each call, the sessions plugged in (their
    remaining requested energy by their estimated departure, at their EVSE's rate) are scheduled
    by ``evopt.schedule_day`` from now to the last estimated departure with ``policy`` (default
    offline over what is known: one LP), and ACN-Sim applies the plan until its next call. ``series``
    is the day's price series. Built by `evopt_algorithm`."""


def evopt_algorithm(series: pd.DataFrame, capacity_kw: float, *, policy="offline"):
    """An `EvoptAlgorithm` instance (a subclass of acnportal's BaseAlgorithm) for ``series``."""
    base = _base()
    from .model import Station
    from .schedule import schedule_day

    class _Algo(base, EvoptAlgorithm):
        def __init__(self):
            super().__init__()
            self.series, self.capacity_kw, self.policy = series, capacity_kw, policy
            self.start, self.period_min = None, 5.0

        def bind(self, start, period_min):
            self.start, self.period_min = pd.Timestamp(start), float(period_min)

        def schedule(self, active_sessions):
            if not active_sessions:
                return {}
            dt = pd.Timedelta(minutes=self.period_min)
            now = self.start + self.interface.current_time * dt
            rows = []
            for s in active_sessions:
                amps = float(self.interface.max_pilot_signal(s.station_id))
                est = max(int(s.estimated_departure), int(self.interface.current_time) + 1)
                rows.append({"vehicle_id": s.station_id, "arrival": now, "departure": self.start + est * dt,
                             "energy_kwh": max(float(s.remaining_demand), 0.0),
                             "max_kw": amps * VOLTAGE_V / 1000})
            veh = pd.DataFrame(rows)
            # what is known may run past the price series: the plan stops where the prices do
            last = self.series.index[-1] + (self.series.index[-1] - self.series.index[-2])
            end = min(veh.departure.max(), last)
            station = Station(slots=len(veh), slot_kw=float(veh.max_kw.max()), capacity_kw=self.capacity_kw)
            res = schedule_day(station, veh, self.series, policy=self.policy, resolution=dt, start=now,
                               end=end, past_end="cut", progress=False)
            # the whole plan: ACN-Sim applies it period by period until the next call
            plan = res.ev_power.clip(lower=0.0) * 1000 / VOLTAGE_V
            return {sid: plan[sid].tolist() for sid in veh.vehicle_id}

    return _Algo()


def acnportal_algorithms() -> dict:
    """acnportal's own algorithms by name: llf, edf, round-robin, uncontrolled."""
    _need()
    from acnportal import algorithms as alg

    return {"llf": alg.SortedSchedulingAlgo(alg.least_laxity_first),
            "edf": alg.SortedSchedulingAlgo(alg.earliest_deadline_first),
            "round-robin": alg.RoundRobin(alg.first_come_first_served),
            "uncontrolled": alg.UncontrolledCharging()}

