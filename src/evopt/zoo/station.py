"""Zoo kinds of the station: the LP, the queue, rolling and real days, sessions, the live station, windows."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..demand.sessions import get_predictor, prediction_errors, rolling_predictions
from ..service.live import LiveConfig, LiveStation
from ..service.replay import DayReplay
from ..service.store import SQLiteStore
from ..station import flow
from ..station.builders import Context, EVFleet
from ..station.model import prepare_day
from ..station.policies import MPC
from ..station.queue import run_queue
from ..station.real_days import bundled_sessions, real_day, real_day_figures
from ..station.scenarios import cost_analysis, load_peak_sensitivity, thesis_day
from ..station.schedule import State, schedule_day, solve_window, uncontrolled_day
from ..station.unfolding import with_known
from ..station.value import default_policies, session_day, session_day_inputs
from ..errors import InputError
from .inputs import Metrics, station_inputs


def run_station_lp(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``station_lp``: [`evopt.schedule_day`][evopt.schedule_day] (or ``uncontrolled = true``) on a small day.

    Metrics: ``cost``, ``cost.<part>``, ``delivered_kwh``, ``shortfall_kwh``, ``served``,
    ``partly_served``, ``rejected``, ``delivered.<id>``, ``shortfall.<id>``, ``ess_final_kwh``, ``peak_ev_kw``.
    """

    inputs = scenario["inputs"]
    station, vehicles, series = station_inputs(inputs, folder)
    opts = dict(inputs.get("options", {}))
    if opts.pop("uncontrolled", False):
        res = uncontrolled_day(station, vehicles, series, **opts)
    else:
        res = schedule_day(station, vehicles, series, progress=False, **opts)
    summary = res.summary
    out: Metrics = {"cost": res.cost, "delivered_kwh": summary["energy_delivered_kwh"],
                    "shortfall_kwh": summary["shortfall_kwh"], "served": float(summary["served"]),
                    "partly_served": float(summary["partly_served"]), "rejected": float(summary["rejected"]),
                    "peak_ev_kw": summary["peak_ev_kw"], "ess_final_kwh": float(res.power.ess_energy_kwh.iloc[-1])}
    for part, value in res.costs.items():
        out[f"cost.{part}"] = float(value)
    for row in res.vehicles.itertuples():
        out[f"delivered.{row.vehicle_id}"] = float(row.delivered_kwh)
        out[f"shortfall.{row.vehicle_id}"] = float(row.shortfall_kwh)
    return out


def run_queue_kind(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``queue``: [`evopt.run_queue`][evopt.run_queue] on ``vehicles`` (inline or CSV) at ``capacity_kw``.

    Metrics: the summary's numbers, ``queue_length@K`` for every step K, and per vehicle
    ``start.ID``/``finish.ID`` (minutes from the first step, -1 if never), ``waiting.ID``, ``delivered.ID``.
    """

    inputs = scenario["inputs"]
    veh = inputs["vehicles"]
    vehicles = pd.read_csv(folder / veh) if isinstance(veh, str) else pd.DataFrame(veh)
    if "max_kw" in inputs:  # every vehicle's charger, when the table does not say
        vehicles["max_kw"] = vehicles["max_kw"].fillna(inputs["max_kw"]) if "max_kw" in vehicles else inputs["max_kw"]
    res = run_queue(float(inputs["capacity_kw"]), vehicles, **inputs.get("options", {}))
    t0 = res.steps.time.iloc[0]
    out: Metrics = {k: float(v) for k, v in res.summary.items()}
    for k, q in enumerate(res.steps.queue_length):
        out[f"queue_length@{k}"] = float(q)
    for row in res.vehicles.itertuples():
        out[f"start.{row.vehicle_id}"] = (row.start - t0) / pd.Timedelta("1min") if pd.notna(row.start) else -1.0
        out[f"finish.{row.vehicle_id}"] = (row.finish - t0) / pd.Timedelta("1min") if pd.notna(row.finish) else -1.0
        out[f"waiting.{row.vehicle_id}"] = float(row.waiting_min)
        out[f"delivered.{row.vehicle_id}"] = float(row.delivered_kwh)
    return out


#: the thesis day's rolling results, computed once per process (several instances read them)
_ROLLING_CACHE: dict[str, pd.DataFrame] = {}


def run_rolling_day(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``rolling_day``: the thesis's four tests (`evopt.cost_analysis`) on `evopt.thesis_day`.

    Metrics ``cost.T``, ``ratio.T`` (T = 1.1, 1.2, 2.1, 3.1), ``delivered.T``, ``shortfall.T``, and
    ``v2g_saving`` (ratio 1.2 less ratio 2.1: what V2G saves).
    """

    inputs = scenario.get("inputs", {})
    key = repr(sorted(inputs.get("scenario", {}).items())) + inputs.get("policy", "thesis")
    if key not in _ROLLING_CACHE:  # several instances check the same day: solve it once per process
        _ROLLING_CACHE[key] = cost_analysis(thesis_day(**inputs.get("scenario", {})),
                                            policy=inputs.get("policy", "thesis"), progress=False)
    table = _ROLLING_CACHE[key]
    out: Metrics = {}
    for row in table.itertuples():
        out[f"cost.{row.test}"] = float(row.cost)
        out[f"ratio.{row.test}"] = float(row.ratio)
        out[f"delivered.{row.test}"] = float(row.delivered_kwh)
        out[f"shortfall.{row.test}"] = float(row.shortfall_kwh)
    if "ratio.1.2" in out and "ratio.2.1" in out:
        # what V2G saves on the optimised day (1.2 without it, 2.1 with it), as a share of test 1.1
        out["v2g_saving"] = out["ratio.1.2"] - out["ratio.2.1"]
    return out


def run_load_sensitivity(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``load_sensitivity``: `evopt.station.scenarios.load_peak_sensitivity` over ``peaks_kw``.

    Metrics per peak P: ``ratio@P`` (test 1.2 / 1.1, site costs), ``ev_ratio@P`` (EV costs only);
    ``ratio_min``, ``ratio_max``, ``ratio_increases`` (1 if the ratio rises with every step of the
    peak), ``ev_ratio_spread`` (max - min of the EV ratio over the peaks).
    """

    inputs = scenario.get("inputs", {})
    table = load_peak_sensitivity(inputs.get("peaks_kw", [400.0, 800.0, 1200.0]), seed=int(inputs.get("seed", 2024)))
    out: Metrics = {}
    for row in table.itertuples():
        out[f"ratio@{row.load_peak_kw:g}"] = float(row.ratio)
        out[f"ev_ratio@{row.load_peak_kw:g}"] = float(row.ev_ratio)
    out["ratio_min"], out["ratio_max"] = float(table.ratio.min()), float(table.ratio.max())
    out["ratio_increases"] = float(bool((np.diff(table.ratio.to_numpy()) > 0).all()))
    out["ev_ratio_spread"] = float(table.ev_ratio.max() - table.ev_ratio.min())
    return out


def run_real_day(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``real_day``: one bundled real charging day (`evopt.station.real_days.real_day`).

    inputs: source (``acn`` or ``dundee``), date (local), site (Dundee), resolution, capacity_share.
    Metrics: vehicles; offline_ev_cost, offline_delivered_kwh; energy_ratio, cost_ratio,
    cost_per_kwh_ratio (the default rolling policy against the offline optimum);
    worse_than_uncontrolled (1 if the policy delivers less and costs more than uncontrolled
    charging, else 0); energy_over_uncontrolled_kwh; policy_seconds.
    """


    inputs = scenario["inputs"]
    log = bundled_sessions(inputs["source"])
    date = pd.Timestamp(inputs["date"]).tz_localize(log.zone)
    run = real_day(log, date, site=inputs.get("site"), resolution=inputs.get("resolution", "5min"),
                   capacity_share=float(inputs.get("capacity_share", 0.5)))
    f = real_day_figures(run)
    keys = ("offline_delivered_kwh", "energy_ratio", "cost_ratio", "cost_per_kwh_ratio", "worse_than_uncontrolled",
            "energy_over_uncontrolled_kwh", "policy_seconds")
    return {"vehicles": float(len(run["vehicles"])), "offline_ev_cost": f["offline_cost"], **{k: f[k] for k in keys}}


def run_session_predictors(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``session_predictors``: the session predictors ([`evopt.demand.sessions`][evopt.demand.sessions]) rolled
    day
    by day over a bundled log (inputs: source, predictors, warmup_days). Metrics per predictor P:
    ``energy_mae_kwh.P``, ``departure_mae_h.P``, ``energy_coverage.P``, ``departure_coverage.P`` (all
    sessions predicted), ``sessions.P``; and ``energy_mae_ratio`` / ``departure_mae_ratio`` of the
    second predictor listed to the first, and the first's errors on the sessions with driver inputs
    (``stated_only_energy_mae_kwh``, ``stated_only_departure_mae_h``)."""

    inputs = scenario["inputs"]
    v = bundled_sessions(inputs["source"]).vehicles
    names = list(inputs["predictors"])
    out: Metrics = {}
    errs = {}
    for name in names:
        rolled = rolling_predictions(v, name, warmup_days=int(inputs.get("warmup_days", 14)))
        e = prediction_errors(rolled, "all").iloc[0]
        errs[name] = e
        for k in ("energy_mae_kwh", "departure_mae_h", "energy_coverage", "departure_coverage", "sessions"):
            out[f"{k}.{name}"] = float(e[k])
        if name == "stated" and "requested_kwh" in v:
            said = v.set_index("vehicle_id").requested_kwh.notna()
            only = prediction_errors(rolled[rolled.vehicle_id.map(said).to_numpy()], "all").iloc[0]
            out["stated_only_energy_mae_kwh"] = float(only.energy_mae_kwh)
            out["stated_only_departure_mae_h"] = float(only.departure_mae_h)
    if len(names) >= 2:
        a, b = errs[names[0]], errs[names[1]]
        out["energy_mae_ratio"] = float(b.energy_mae_kwh / a.energy_mae_kwh)
        out["departure_mae_ratio"] = float(b.departure_mae_h / a.departure_mae_h)
    return out


def run_session_day(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``session_day``: one real day of the value-of-prediction table
    ([`evopt.station.value.session_day`][evopt.station.value.session_day]; inputs: source, date, site, resolution,
    predictors,
    policies, capacity_share). Metrics: ``offline_delivered_kwh``, ``energy_ratio.I.P`` and
    ``cost_per_kwh_ratio.I.P`` for information I and policy P, ``max_online_energy_ratio`` (the
    most any row but the offline one delivers, against it) and ``margin.I.P.J.Q`` (energy_ratio of
    I.P less that of J.Q) for the pairs listed in ``margins`` ([I, P, J, Q] each)."""


    inputs = scenario["inputs"]
    log = bundled_sessions(inputs["source"])
    every = default_policies()
    policies = {k: every[k] for k in inputs.get("policies", list(every))}
    date = pd.Timestamp(inputs["date"]).tz_localize(log.zone)
    t = session_day(log, date, site=inputs.get("site"), predictors=tuple(inputs.get("predictors", ("stated", "user"))),
                    policies=policies, capacity_share=float(inputs.get("capacity_share", 0.5)),
                    resolution=inputs.get("resolution", "5min"))
    out: Metrics = {"offline_delivered_kwh": float(t.delivered_kwh.iat[0]), "sessions": float(t.sessions.iat[0])}
    for r in t.itertuples():
        out[f"energy_ratio.{r.information}.{r.policy}"] = float(r.energy_ratio)
        out[f"cost_per_kwh_ratio.{r.information}.{r.policy}"] = float(r.cost_per_kwh_ratio)
    out["max_online_energy_ratio"] = float(t.energy_ratio.iloc[1:].max())
    for i, p, j, q in inputs.get("margins", []):
        out[f"margin.{i}.{p}.{j}.{q}"] = out[f"energy_ratio.{i}.{p}"] - out[f"energy_ratio.{j}.{q}"]
    return out


def run_live_day(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``live_day``: a real day replayed through the live station
    ([`evopt.service.live.LiveStation`][evopt.service.live.LiveStation] on an SQLite file, restarted from it at step
    ``restart_at_step``; [`evopt.service.replay.replay_day`][evopt.service.replay.replay_day]'s simulated chargers) on
    the
    drivers' stated inputs (inputs: source, date, resolution, hours, restart, restart_at_step).
    Metrics: ``delivered_kwh``, ``cost`` (the EV charging's), ``sessions``, ``events_kept`` (events in
    the store over events acknowledged, ticks aside)."""



    inputs = scenario["inputs"]
    log = bundled_sessions(inputs["source"])
    date = pd.Timestamp(inputs["date"]).tz_localize(log.zone)
    resolution = inputs.get("resolution", "5min")
    station, vehicles, series = session_day_inputs(log, date, resolution=resolution,
                                                   hours=float(inputs.get("hours", 24)))
    hist = log.vehicles[log.vehicles.departure <= date]
    known = with_known(vehicles, get_predictor("stated").fit(hist).predict(vehicles))
    config = LiveConfig(station=station, zone=log.zone, resolution=resolution, restart=inputs.get("restart", "30min"))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "state.sqlite"
        live = LiveStation(SQLiteStore(path))
        live.configure(config)
        rp = DayReplay(live.handle_many, station, known, series, resolution=resolution)
        rp.run(int(inputs.get("restart_at_step", rp.day.steps // 2)))
        live.store.close()
        live = LiveStation(SQLiteStore(path))  # the service restarted from its file
        rp.send = live.handle_many
        out = rp.run()
        kept = len(live.store.events())
        live.store.close()
    return {"delivered_kwh": out.delivered_kwh, "cost": out.cost, "sessions": float(len(known)),
            "events_kept": kept / (out.events - rp.day.steps)}


def rolling_window_case(inputs: dict[str, Any], folder: Path | None = None, *, frozen: bool = True):
    """The window of kind ``rolling_window``: a bundled real day (inputs: source, date, resolution,
    hours, site, capacity_share; ``v2g_kwh``: with V2G, every vehicle may discharge that far below its
    arrival energy), MPC (``horizon``, 30-minute restarts, every arrival planned) run by its windows up
    to the first restart at or after ``at`` (a local clock time), each solved as a flow and committed.
    With ``state`` (a CSV in ``folder``: vehicle_id, step, kw) and ``frozen``, the power committed
    before the window is read from it instead: the earlier windows' optima are not unique, so the state
    they leave moves whenever the flow's path to an optimum does, and the instance checks the window,
    not them (`write_window_state` writes the file). Returns (day, state, policy, w0, w1)."""


    log = bundled_sessions(inputs["source"])
    date = pd.Timestamp(inputs["date"]).tz_localize(log.zone)
    resolution = inputs.get("resolution", "1min")
    station, vehicles, series = session_day_inputs(log, date, resolution=resolution, hours=float(inputs.get("hours", 24)),
                                                   site=inputs.get("site"),
                                                   capacity_share=float(inputs.get("capacity_share", 0.5)))
    v2g = "v2g_kwh" in inputs
    if v2g:
        vehicles = vehicles.assign(v2g_kwh=float(inputs["v2g_kwh"]))
    day = prepare_day(station, vehicles, series, resolution=resolution, past_end="cut")
    v = day.vehicles
    day.vehicles = v = v.assign(v2g=v2g, need_kwh=v["energy_kwh"].to_numpy(float), delivered_kwh=0.0)
    state = State(ev=np.zeros((len(v), day.steps)), scheduled=np.zeros(len(v), bool),
                  considered_from=v["first_step"].to_numpy(int).copy(), active=(v["status"] != "rejected").to_numpy(),
                  v2g=v2g)
    pol = MPC(horizon=inputs.get("horizon", "3h"), restart="30min", admit="arrival")
    restarts = [int(r) for r in pol.restarts(day)]
    at = (date + pd.Timedelta(inputs["at"]) - day.times[0]) / pd.Timedelta(resolution)
    w0 = min(r for r in restarts if r >= at)
    H = pol.horizon_steps(day)
    if frozen and "state" in inputs:
        path = Path(folder) / inputs["state"]
        got = pd.read_csv(path)
        row = pd.Index(v["vehicle_id"].astype(str)).get_indexer(got["vehicle_id"].astype(str))
        if (row < 0).any():
            bad = int(np.flatnonzero(row < 0)[0])
            raise InputError(f"{path}: row {bad + 2}, vehicle_id {got.vehicle_id[bad]!r} is not a vehicle of the day")
        if (got["step"] >= w0).any():
            bad = int(np.flatnonzero(got["step"].to_numpy() >= w0)[0])
            raise InputError(f"{path}: row {bad + 2}, step {got.step[bad]} is not before the window's start {w0}")
        state.ev[row, got["step"].to_numpy(int)] = got["kw"].to_numpy(float)
        return day, state, pol, w0, min(w0 + H, day.steps)
    seen = np.zeros(len(v), bool)
    starts = [r for r in restarts if r < w0] + [w0]
    for a, b in zip(starts[:-1], starts[1:]):
        win = solve_window(day, state, pol, a, min(a + H, day.steps), seen=seen, use_flow=True, v2g=v2g)
        pol.commit(day, state, win.rows, win.ev, a, min(a + H, day.steps), b)
    return day, state, pol, w0, min(w0 + H, day.steps)


def write_window_state(inputs: dict[str, Any], path: Path) -> int:
    """Run the earlier windows of a ``rolling_window`` instance (`rolling_window_case`, not frozen) and
    write the power they committed (vehicle_id, step, kw; the non-zero cells, exact to the bit) to
    ``path``. Returns the number of rows."""
    day, state, _, w0, _ = rolling_window_case(inputs, frozen=False)
    veh, step = np.nonzero(state.ev[:, :w0])
    out = pd.DataFrame({"vehicle_id": day.vehicles["vehicle_id"].to_numpy()[veh], "step": step,
                        "kw": state.ev[veh, step]})
    out.to_csv(path, index=False, float_format="%.17g")
    return len(out)


def window_objective(day, fleet_vehicles, lay, cells, short, terms, w0: int, w1: int) -> float:
    """A window's objective without the site's fixed flows [$]: EV energy at the step prices, the
    early-charging tie-break, the deferred energy at each vehicle's rate and, with V2G, the tie-break
    on discharged energy (the LP's cost terms)."""
    from ..station.builders import THROUGHPUT_COST

    cell_cost, deferred = terms
    dt = day.dt_h
    kwh = cells * dt
    out = float(day.price[w0:w1][lay["step"]] @ kwh) + THROUGHPUT_COST * float(np.maximum(-kwh, 0.0).sum())
    if cell_cost is not None:
        out += float(cell_cost @ kwh)
    if deferred is not None and len(deferred["rows"]):
        energy = np.bincount(lay["veh"], weights=kwh, minlength=len(lay["need"]))
        rows = deferred["rows"]
        out += float(deferred["cost"] @ (lay["need"] - energy - short)[rows])
    return out


def run_rolling_window(scenario: dict[str, Any], folder: Path) -> Metrics:
    """Kind ``rolling_window``: one MPC window of a real day from its state mid-day
    (`rolling_window_case`) solved as evopt solves it, a minimum-cost flow. Metrics:
    ``vehicles`` (in the window), ``shortfall_kwh`` (owed energy neither delivered nor left to the rest
    of a stay), ``objective`` (`window_objective`), ``seconds``; with V2G (``v2g_kwh``) the V2G flow, and
    ``discharged_kwh``."""


    day, state, pol, w0, w1 = rolling_window_case(scenario["inputs"], folder)
    t0 = time.perf_counter()
    rows = pol.select(day, state, w0)
    sub = pol.window_fleet(day, state, rows, w0, w1)
    ctx = Context(day=day, start=w0, stop=w1)
    v2g = bool(state.v2g)
    fleet = EVFleet(sub, v2g=v2g)
    lay = fleet.layout(ctx)
    terms = flow.window_terms(pol.builders(day, state, fleet, w0, w1), ctx, lay)
    if v2g:
        floor, head = flow.v2g_limits(sub, lay)
        cells, short, _ = flow.solve_v2g_flow(lay, floor, head, day.price[w0:w1], day.station.capacity_kw, day.dt_h,
                                              w1 - w0, cell_cost=terms[0], deferred=terms[1])
    else:
        cells, short, _ = flow.solve_flow(lay, day.price[w0:w1], day.station.capacity_kw, day.dt_h, w1 - w0,
                                          cell_cost=terms[0], deferred=terms[1])
    seconds = time.perf_counter() - t0
    out = {"vehicles": float(len(rows)), "shortfall_kwh": float(short.sum()),
           "objective": window_objective(day, sub, lay, cells, short, terms, w0, w1), "seconds": seconds}
    if v2g:
        out["discharged_kwh"] = float(np.maximum(-cells, 0.0).sum() * day.dt_h)
    return out
