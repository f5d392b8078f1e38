"""The ``evopt`` command line.

    evopt simulate VEHICLE CYCLE [--json] [--out steps.csv] [--plot fig.png]
    evopt validate [--json] [--brake-blending regen_first]
    evopt vehicles | evopt cycles
    evopt zoo list | evopt zoo run [NAME ...] [--json]
    evopt synthesize VEHICLE CYCLE --seed N --out trip.csv [--gross-error]
    evopt estimate TRIP.csv --vehicle VEHICLE [--stage A|B] [--loss huber] [--json]
    evopt predict --range-km 100 [--vehicle V] [--station-trips CYCLE ...] [--history TRIP.csv ...]
    evopt day [--policy thesis|mpc|single] [--plots DIR] [--json]       (thesis Table 4.3)
    evopt schedule VEHICLES.csv SERIES.csv --slots N --slot-kw KW [--storage-kwh E --storage-kw P] [--v2g]
    evopt queue thesis|VEHICLES.csv [--capacity-kw 700] [--order energy] [--aging 0.1] [--compare-lp] [--plot F]
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any, Sequence

import pandas as pd

from .checks import check_output_dir, check_output_file, read_csv, strict_json, write_table
from .errors import EvoptError, InputError


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2), like every other input error of evopt."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


#: the command being run (set by main), named in every --json envelope
_COMMAND: list[str] = []


def _json(obj, notes: Sequence[str] | None = None) -> None:
    """Print the one JSON envelope every ``--json`` output has: command, version, result, notes.

    Strict JSON (null, never NaN). A ``notes`` key of a dict result moves into the envelope's notes.
    """
    from . import __version__

    collected = list(notes or [])
    if isinstance(obj, dict) and isinstance(obj.get("notes"), list):
        obj = dict(obj)
        collected = [str(n) for n in obj.pop("notes")] + collected
    print(strict_json({"command": " ".join(_COMMAND), "version": __version__, "result": obj, "notes": collected},
                      indent=2))


def _need_matplotlib(*paths) -> None:
    """Before any work: plotting needs matplotlib, say so in one line rather than after the solve."""
    if any(p for p in paths):
        import importlib.util

        if importlib.util.find_spec("matplotlib") is None:
            raise InputError("plotting needs matplotlib: pip install matplotlib (or pip install 'evopt[plot]')")


def _read_series(path: str, args: argparse.Namespace) -> pd.DataFrame:
    from .checks import parse_times

    frame = read_csv(path, "series file")
    if len(frame.columns) < 2:
        raise InputError(f"series file {path}: expected a time column and price_per_kwh, load_kw, pv_kw")
    times = parse_times(frame.iloc[:, 0], f"series file {path}: column {frame.columns[0]!r}",
                        dayfirst=getattr(args, "dayfirst", False), date_format=getattr(args, "date_format", None))
    if times.isna().any():
        raise InputError(f"series file {path}: column {frame.columns[0]!r} is empty at row "
                         f"{int(times.isna().to_numpy().argmax())}")
    return frame.iloc[:, 1:].set_axis(pd.DatetimeIndex(times))


def _print_frame(frame: pd.DataFrame, floatfmt: str = "{:.4f}") -> None:
    with pd.option_context("display.max_rows", None, "display.max_columns", None, "display.width", 200,
                           "display.float_format", floatfmt.format):
        print(frame.to_string(index=False))


def _json_flag(p: argparse.ArgumentParser) -> None:
    """--json: the command's result as the one JSON envelope every command prints."""
    p.add_argument("--json", action="store_true",
                   help="print one JSON envelope {command, version, result, notes} instead of tables")


#: the subcommands: each registers its parser beside its handler (the order is ``evopt --help``'s)
_COMMANDS: list[tuple[int, Any]] = []


def _command(order: int):
    """Register a function that adds one subcommand's parser."""
    def register(fn):
        _COMMANDS.append((order, fn))
        return fn
    return register


@_command(0)
def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="simulate a vehicle on a cycle or trip CSV")
    p.add_argument("vehicle", help="bundled vehicle name (evopt vehicles) or a .toml/.json/.yaml file")
    p.add_argument("cycle", nargs="?", default="wltc_3b", help="bundled cycle name (evopt cycles) or a trip CSV (default wltc_3b)")
    p.add_argument("--json", action="store_true", help="print the totals as one JSON envelope")
    p.add_argument("--out", help="write the per-step table to this CSV")
    p.add_argument("--plot", help="save speed, battery power and motor operating points to this PNG")
    p.add_argument("--brake-blending", choices=["axle_load", "regen_first"], help="braking split (default: the vehicle's, regen_first)")
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .vehicles.drivetrain import simulate
    from .vehicles.vehicle import load_vehicle

    check_output_file(args.out, "--out", [args.cycle, args.vehicle])
    check_output_file(args.plot, "--plot", [args.cycle, args.vehicle])
    _need_matplotlib(args.plot)
    vehicle = load_vehicle(args.vehicle)
    if args.brake_blending:
        vehicle = vehicle.replace(brake_blending=args.brake_blending)
    result = simulate(vehicle, args.cycle)
    if args.out:
        write_table(result.steps, args.out, index=False)
    totals = result.totals()
    if args.json:
        _json(totals)
    else:
        for key, value in totals.items():
            if isinstance(value, float) and value != value:
                print(f"{key:>20}: n/a (the trip covers no distance)")
            else:
                print(f"{key:>20}: {value:.6g}" if isinstance(value, float) else f"{key:>20}: {value}")
        if args.out:
            print(f"{'steps written to':>20}: {args.out}")
    if args.plot:
        result.plot(args.plot)
    return 0


@_command(1)
def _add_validate(sub) -> None:
    p = sub.add_parser("validate", help="thesis Table 3.2, the US EPA dynamometer results and population, and "
                                        "(--real-trips) 60 real drives")
    _json_flag(p)
    p.add_argument("--real-trips", action="store_true",
                   help="also predict the 60 bundled real BMW i3 drives over 10 seeded two-fold splits, whole "
                        "trip and drive alone (about 2.5 min)")
    p.add_argument("--brake-blending", choices=["axle_load", "regen_first"], help="braking split for every car (default: each vehicle's, regen_first)")
    p.set_defaults(func=_cmd_validate)


def _cmd_validate(args: argparse.Namespace) -> int:
    from .validation import (TABLE_3_2_TOLERANCE_PCT, cycle_consumption_table, epa_dyno_table,
                             real_trip_hvac_floor, real_trip_splits, thesis_table_3_2_gap, validate_table)
    from .vehicles import population

    overrides = {"brake_blending": args.brake_blending} if args.brake_blending else {}
    table = validate_table(**overrides)
    gap = thesis_table_3_2_gap()
    cycles = cycle_consumption_table(**overrides)
    dyno = epa_dyno_table(**overrides)
    pop_defaults = population.population_summary(population.epa_population_table(**overrides))
    pop_unseen = population.population_summary(population.leave_one_make_out(), error="rel_error")
    splits = real_trip_splits() if args.real_trips else None
    drive = real_trip_splits(drive_only=True) if args.real_trips else None
    floor = real_trip_hvac_floor() if args.real_trips else None
    if args.json:
        out = {"table_3_2": table, "table_3_2_thesis_gap": gap, "cycles": cycles, "epa_dyno": dyno,
               "epa_population_defaults": pop_defaults, "epa_population_unseen_makes": pop_unseen,
               "unfitted_spread": population.UNFITTED_SPREAD}
        if splits is not None:
            out["real_trips_splits"] = splits
            out["real_trips_drive_only_splits"] = drive
            out["real_trips_hvac_floor"] = floor
        _json(out)
        return 0
    from .vehicles import Vehicle

    blending = args.brake_blending or Vehicle.__dataclass_fields__["brake_blending"].default
    print(f"Thesis Table 3.2: WLTC class 3b battery kWh/km x WLTP range vs usable battery "
          f"(test-bench mode, brake blending: {blending}; bar {TABLE_3_2_TOLERANCE_PCT:g} %)")
    _print_frame(table)
    inside = int(table["within_5pct"].sum())
    print(f"{inside} of {len(table)} cars within {TABLE_3_2_TOLERANCE_PCT:g} %; "
          f"worst {table['difference_pct'].abs().max():.2f} % (thesis worst 4.44 %)")
    _print_misses("table_3_2_")
    print("What the thesis's stated model would need to print its Table 3.2, car by car (no one setting serves all):")
    _print_frame(gap, "{:.4g}")
    print("\nUS EPA dynamometer: UDDS and HWFET with the EPA's own road load and test mass, at the wall, "
          "against the EPA's unadjusted results (bar 5 %)")
    _print_frame(dyno, "{:.2f}")
    _print_misses("epa_dyno_")
    cols = ["by", "group", "cycle", "rows", "mae_pct", "median_pct", "within_5pct"]
    keep = ["all", "era", "motor rating"]
    print("\nUS EPA population (bundled, 25 makes): every car with its own road load, at the defaults (in sample)")
    _print_frame(pop_defaults[pop_defaults.by == "all"][cols], "{:.2f}")
    print("each make predicted by defaults fitted without it (bars: 80 % within 5 %, mean |error| <= 4 %)")
    _print_frame(pop_unseen[pop_unseen.by.isin(keep)][cols], "{:.2f}")
    spread = population.UNFITTED_SPREAD
    print(f"a car with no logs: 95 % of unseen cars within {100 * spread['q025']:+.1f} % / {100 * spread['q975']:+.1f} % "
          "of the prediction (the interval evopt predict gives it)")
    _print_misses("epa_population_")
    print()
    print("kWh/100 km on UDDS and HWFET (battery side) beside US EPA label figures (wall, derated)")
    _print_frame(cycles.pivot(index="vehicle", columns="cycle").reset_index(), "{:.2f}")
    if splits is not None:
        print("\n60 real BMW i3 drives: battery energy from speed, altitude and ambient temperature only, over 10 "
              "seeded two-fold splits (bars: mean |error| <= 6 % on every split, coverage 90-98 %, no implausible flag)")
        _print_frame(splits, "{:.2f}")
        _print_frame(splits.drop(columns="seed").agg(["mean", "min", "max"]).reset_index(), "{:.2f}")
        print("the drive alone (logged HVAC taken out; bar 4 %):")
        _print_frame(drive.drop(columns="seed").agg(["mean", "min", "max"]).reset_index(), "{:.2f}")
        print(f"HVAC floor: the logged HVAC energy predicted from the ambient temperature alone misses by "
              f"{100 * floor['mae']:.1f} % of the trip energy on average ({100 * floor['mae_winter']:.1f} % below "
              f"10 C, {100 * floor['mae_summer']:.1f} % above; {floor['trips']} trips, {floor['excluded']} with a "
              "broken HVAC channel left out)")
        _print_misses("real_trips_")
    return 0


def _print_misses(prefix: str) -> None:
    """The zoo's known misses of a table, under it: each is held in a band (a change outside it fails
    the zoo), and why it misses (from the instance's reference file)."""
    from . import zoo

    lines = zoo.known_miss_notes(prefix)
    if lines:
        print("\n".join(lines) + "\n(each held in its band by `evopt zoo run`, so a change outside it fails)\n")
    else:
        print()


@_command(8)
def _add_serve(sub) -> None:
    p = sub.add_parser("serve", help="an HTTP API for station management systems (OpenAPI docs at /docs)",
                       epilog="example: evopt serve --port 8000, then POST a scenario to /schedule")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    p.add_argument("--state", default="evopt-state.sqlite",
                   help="the live station's SQLite file (default evopt-state.sqlite; ':memory:' keeps nothing)")
    p.add_argument("--token", default=None,
                   help="API token clients must send (default the EVOPT_TOKEN environment variable); required "
                        "unless --host is 127.0.0.1")
    p.add_argument("--clock", choices=("wall", "events"), default="wall",
                   help="wall (default): the live station's clock ticks every minute; events: it moves only with "
                        "the times sent (replays)")
    p.set_defaults(func=_cmd_serve)


def _cmd_serve(args: argparse.Namespace) -> int:
    import importlib.util

    missing = [m for m in ("fastapi", "uvicorn") if importlib.util.find_spec(m) is None]
    if missing:
        raise InputError(f"evopt serve needs {' and '.join(missing)}: pip install 'evopt-charge[service]'")
    from .service import serve

    token = args.token or os.environ.get("EVOPT_TOKEN") or None
    serve(args.host, args.port, state=None if args.state == ":memory:" else args.state, token=token, clock=args.clock)
    return 0


@_command(9)
def _add_ocpp(sub) -> None:
    p = sub.add_parser("ocpp", help="an OCPP 2.0.1 central system (CSMS) that runs the chargers, with the REST API",
                       epilog="example: evopt ocpp --chargers chargers.toml; chargers connect to "
                              "ws://HOST:9000/ocpp/<id> with their id and password")
    p.add_argument("--chargers", required=True,
                   help="TOML or JSON: {chargers: {<id>: {password, port, max_kw, evses}}}")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=9000, help="the websocket port (default 9000)")
    p.add_argument("--http-port", type=int, default=8000, help="the REST API's port (default 8000)")
    p.add_argument("--state", default="evopt-state.sqlite",
                   help="the live station's SQLite file (default evopt-state.sqlite; ':memory:' keeps nothing)")
    p.add_argument("--token", default=None, help="REST API token (default the EVOPT_TOKEN environment variable)")
    p.add_argument("--clock", choices=("wall", "events"), default="wall",
                   help="wall (default): the server's clock; events: the messages' timestamps, re-plans on "
                        "POST /tick (replays)")
    p.set_defaults(func=_cmd_ocpp)


def _cmd_ocpp(args: argparse.Namespace) -> int:
    import importlib.util

    missing = [m for m in ("fastapi", "uvicorn", "ocpp", "websockets") if importlib.util.find_spec(m) is None]
    if missing:
        raise InputError(f"evopt ocpp needs {' and '.join(missing)}: pip install 'evopt-charge[service]'")
    from .service.live import LiveStation
    from .service.ocpp import read_chargers, run_csms
    from .service.store import MemoryStore, SQLiteStore

    token = args.token or os.environ.get("EVOPT_TOKEN") or None
    if args.host not in ("127.0.0.1", "localhost", "::1") and not token:
        raise InputError(f"evopt ocpp --host {args.host}: a service reachable from other machines needs an API token "
                         "(--token or the EVOPT_TOKEN environment variable)")
    chargers = read_chargers(args.chargers)
    live = LiveStation(MemoryStore() if args.state == ":memory:" else SQLiteStore(args.state))
    run_csms(live, chargers, host=args.host, port=args.port, http_port=args.http_port, token=token, clock=args.clock)
    return 0


@_command(10)
def _add_example(sub) -> None:
    p = sub.add_parser("example", help="write a complete, runnable example scenario (a real charging day) to DIR",
                       epilog="example: evopt example demo && evopt schedule demo/scenario.toml")
    p.add_argument("dir", help="the folder to write scenario.toml, vehicles.csv and load.csv to")
    p.set_defaults(func=_cmd_example)


def _cmd_example(args: argparse.Namespace) -> int:
    from .station.scenario_file import write_example

    for path in write_example(args.dir):
        print(path)
    print(f"run it: evopt schedule {os.path.join(args.dir, 'scenario.toml')}")
    return 0


@_command(11)
def _add_sessions(sub) -> None:
    p = sub.add_parser("sessions", help="read a real charging-session log (ACN-Data JSON, Dundee CSV) into a "
                                        "vehicles table, with a per-row report of what was refused")
    p.add_argument("log", help="the session log (.json, .csv, or gzipped)")
    p.add_argument("--format", choices=["acn", "dundee"], required=True, help="acn (ACN-Data JSON) or dundee (CSV)")
    p.add_argument("--site", help="dundee: keep one site's rows (the Site column)")
    p.add_argument("--energy", choices=["delivered", "requested"], default="delivered",
                   help="acn: the energy each vehicle needs: kWhDelivered (default) or the driver's kWhRequested")
    p.add_argument("--out", help="write the vehicles table (CSV) here, for evopt schedule")
    p.add_argument("--report", help="write the per-row report (CSV) here")
    p.add_argument("--predict", choices=["stated", "site", "user", "range", "blend"],
                   help="predict every day's sessions (after a 14-day warm-up) from the sessions that ended before "
                        "it, and print the predictor's errors and interval coverage by month")
    p.add_argument("--predictions", help="with --predict: write each session's truth and prediction (CSV) here")
    _json_flag(p)
    p.set_defaults(func=_cmd_sessions)


def _cmd_sessions(args: argparse.Namespace) -> int:
    from .io.sessions import read_acn, read_dundee

    out = check_output_file(args.out, "--out", [args.log])
    rep = check_output_file(args.report, "--report", [args.log])
    pred_out = check_output_file(args.predictions, "--predictions", [args.log])
    if pred_out is not None and not args.predict:
        raise InputError("--predictions needs --predict NAME (the predictor whose output to write)")
    if args.format == "acn":
        if args.site:
            raise InputError("--site is for the dundee format (ACN-Data files hold one site)")
        log = read_acn(args.log, energy=args.energy)
    else:
        log = read_dundee(args.log, site=args.site)
    if out is not None:
        write_table(log.vehicles, out, index=False)
    if rep is not None:
        write_table(log.report, rep, index=False)
    refused = log.refused
    # refusals grouped by their reason with each number, date and time as "#"; shown by one example
    kinds = refused.reason.str.replace(r"\d+(?:[-.:/+]\d+)*", "#", regex=True)
    reasons = kinds.value_counts()
    example = refused.reason.groupby(kinds.to_numpy()).first()
    errors = None
    if args.predict:
        from .demand.sessions import prediction_errors, rolling_predictions

        rolled = rolling_predictions(log.vehicles, args.predict)
        errors = prediction_errors(rolled, "month")
        if pred_out is not None:
            write_table(rolled, pred_out, index=False)
    if args.json:
        _json({"summary": log.summary(), "zone": log.zone, "notes": log.notes,
               "refused_by_reason": reasons.to_dict(),
               "ports": [{"name": g.name, "count": g.count, "kw": g.kw} for g in log.port_groups()],
               **({"prediction_errors": errors.reset_index()} if errors is not None else {})})
        return 0
    for key, value in log.summary().items():
        print(f"{key:>8}: {value}")
    print(f"    zone: {log.zone}")
    for note in log.notes:
        print(f"note: {note}")
    for g in log.port_groups():
        print(f"ports {g.name}: {g.count} in use at most, {g.kw:g} kW")
    for kind, count in reasons.head(12).items():
        print(f"refused {count:5d} x {example[kind]}" + (" (and the like)" if count > 1 else ""))
    if errors is not None:
        print(f"predictor {args.predict!r}, each day fitted on the sessions that ended before it:")
        _print_frame(errors.reset_index(), "{:.3f}")
    return 0


@_command(2)
def _add_list(sub) -> None:
    for name in ("vehicles", "cycles"):
        lp = sub.add_parser(name, help=f"list bundled {name}")
        lp.add_argument("--json", action="store_true", help="the names as a JSON list in the envelope")
        lp.set_defaults(func=_cmd_list)


def _cmd_list(args: argparse.Namespace) -> int:
    from .vehicles.cycles import list_cycles
    from .vehicles.vehicle import list_vehicles

    names = list_vehicles() if args.command == "vehicles" else list_cycles()
    if getattr(args, "json", False):
        _json(names)
        return 0
    for name in names:
        print(name)
    return 0


@_command(13)
def _add_fleet(sub) -> None:
    p = sub.add_parser("fleet", help="scale-out on Dask: characterise a fleet's vehicles, schedule many station-days")
    fsub = p.add_subparsers(dest="fleet_command", required=True)
    cluster_help = {"workers": "Dask worker processes of a LocalCluster (default: one per core; 0: serial, in "
                               "this process)",
                    "scheduler": "address of a running Dask scheduler, e.g. tcp://10.0.0.5:8786, instead of a "
                                 "LocalCluster"}
    fc = fsub.add_parser("characterise", help="one row per vehicle: battery-side estimates, standard errors, flags",
                         epilog="example: evopt fleet characterise logs/ --workers 2 --out fleet.csv  "
                                "(logs/<vehicle_id>/<trip>.parquet|.csv, optional logs/vehicles.csv: vehicle_id,vehicle)")
    fc.add_argument("dir", help="the fleet folder: one sub-folder of trip logs per vehicle")
    fc.add_argument("--vehicle", default="generic-compact-ev",
                    help="prior of vehicles vehicles.csv does not name (default generic-compact-ev)")
    fc.add_argument("--workers", type=int, help=cluster_help["workers"])
    fc.add_argument("--scheduler", help=cluster_help["scheduler"])
    fc.add_argument("--regen-cap-kw", type=float, help="largest recuperated battery power [kW] (default: from the logs)")
    fc.add_argument("--friction-decel-mps2", type=float,
                    help="steps braking harder than this [m/s^2] are left out (default 1.3)")
    fc.add_argument("--out", help="write the table here (.csv, or .parquet)")
    _json_flag(fc)
    fs = fsub.add_parser("schedule", help="schedule every station-day scenario of a folder, one row per day",
                         epilog="example: evopt fleet schedule days/ --workers 2 --out results/  "
                                "(days/*.toml or days/*/scenario.toml)")
    fs.add_argument("dir", help="a folder of scenario files (*.toml or */scenario.toml)")
    fs.add_argument("--workers", type=int, help=cluster_help["workers"])
    fs.add_argument("--scheduler", help=cluster_help["scheduler"])
    fs.add_argument("--out", help="folder for days.parquet and the per-vehicle tables (vehicles/station_day=NAME/)")
    _json_flag(fs)
    p.set_defaults(func=_cmd_fleet)


def _cmd_fleet(args: argparse.Namespace) -> int:
    from . import fleet

    workers = args.workers
    if args.fleet_command == "characterise":
        out = check_output_file(args.out, "--out", [args.dir])
        options = {}
        if args.regen_cap_kw is not None:
            options["regen_cap_w"] = 1e3 * args.regen_cap_kw
        if args.friction_decel_mps2 is not None:
            options["friction_decel_mps2"] = args.friction_decel_mps2
        table = fleet.characterise(args.dir, args.vehicle, workers=workers, scheduler=args.scheduler, **options)
        if out is not None:
            write_table(table, out, index=False)
        ok = int((table.status == "ok").sum())
        notes = [f"{len(table) - ok} vehicles refused, each with its reason"] if ok < len(table) else []
        if args.json:
            _json({"vehicles": table, "ok": ok, "refused": len(table) - ok}, notes)
            return 0
        cols = ["vehicle_id", "status", "trips", "sigma", "sigma_se", "road_load_a_n", "road_load_c_n_per_mps2",
                "base_w", "trip_rel_sd"]
        print(table[cols].to_string(index=False, float_format=lambda x: f"{x:.4g}"))
        for row in table[table.status != "ok"].itertuples():
            print(f"refused {row.vehicle_id}: {row.reason}")
        return 0
    out = check_output_dir(args.out, "--out") if args.out else None
    res = fleet.schedule_days(args.dir, out=out, workers=workers, scheduler=args.scheduler)
    days = res.days
    if args.json:
        _json({"days": days, "out": None if res.out is None else str(res.out)})
        return 0
    cols = [c for c in ("station_day", "status", "vehicles", "energy_delivered_kwh", "shortfall_kwh", "cost_ev",
                        "cost", "seconds") if c in days]
    print(days[cols].to_string(index=False, float_format=lambda x: f"{x:.2f}"))
    for row in days[days.status != "ok"].itertuples():
        print(f"{row.status} {row.station_day}: {row.reason}")
    if res.out is not None:
        print(f"wrote {res.out / 'days.parquet'} and {res.out / 'vehicles'}/station_day=*/")
    return 0


@_command(14)
def _add_zoo(sub) -> None:
    p = sub.add_parser("zoo", help="the problem zoo")
    zsub = p.add_subparsers(dest="zoo_command", required=True)
    zl = zsub.add_parser("list", help="list instances")
    zl.add_argument("--root", help="zoo folder (default: problems/)")
    zl.add_argument("--json", action="store_true", help="print one JSON envelope {command, version, result, notes} instead of a table")
    zr = zsub.add_parser("run", help="run instances, exit 1 if any leaves its tolerance")
    zr.add_argument("names", nargs="*", help="instances to run (default: all)")
    _json_flag(zr)
    zr.add_argument("--root", help="zoo folder (default: problems/)")
    p.set_defaults(func=_cmd_zoo)


def _cmd_zoo(args: argparse.Namespace) -> int:
    from . import zoo

    if args.zoo_command == "list":
        found = zoo.discover(args.root)
        if args.json:
            _json({"instances": [{"name": i.name, "kind": i.kind, "how": i.reference.get("how", ""),
                                  "known_misses": [c["metric"] for c in i.reference.get("check", []) if c.get("expect") == "miss"]}
                                 for i in found]})
            return 0
        for inst in found:
            print(f"{inst.name:40s} {inst.kind:14s} {inst.reference.get('how', '')}")
        return 0
    table = zoo.run(args.names or None, args.root)
    statuses = table.groupby("instance", sort=False)["status"].first()
    failed = [name for name, status in statuses.items() if not zoo.status_ok(status)]
    if args.json:
        _json({"results": table, "failed": failed})
    else:
        _print_frame(table[["instance", "kind", "status", "metric", "value", "reference", "error", "time_s"]], "{:.6g}")
        counts = statuses.value_counts().to_dict()
        print("\n" + ", ".join(f"{n} {s}" for s, n in counts.items()) + f" ({len(statuses)} instances)")
    return 1 if failed else 0


def _noise(args: argparse.Namespace):
    from .estimation.measurements import SensorNoise

    return SensorNoise(speed_sd_mps=args.speed_sd_mps, wheel_speed_rel_sd=args.wheel_speed_rel_sd,
                       power_rel_sd=args.power_rel_sd, power_abs_sd_w=args.power_abs_sd_w)


def _add_noise_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("sensor noise (standard deviations; defaults: a real logger's)")
    g.add_argument("--speed-sd-mps", type=float, default=0.1, help="speed [m/s] (default 0.1)")
    g.add_argument("--wheel-speed-rel-sd", type=float, default=0.005, help="wheel speed, relative (default 0.005)")
    g.add_argument("--power-rel-sd", type=float, default=0.02, help="power, relative (default 0.02)")
    g.add_argument("--power-abs-sd-w", type=float, default=200.0, help="power, absolute [W] (default 200)")


@_command(3)
def _add_synthesize(sub) -> None:
    p = sub.add_parser("synthesize", help="write a synthetic trip-measurement CSV with known truth")
    p.add_argument("vehicle", help="a bundled vehicle name (evopt vehicles) or a vehicle TOML file")
    p.add_argument("cycle", nargs="?", default="wltc_3b", help="a bundled cycle (evopt cycles) or a trip CSV (default wltc_3b)")
    p.add_argument("--seed", type=_whole, default=0, help="random seed of the sensor noise (default 0)")
    p.add_argument("--out", required=True, help="the measurements CSV to write")
    p.add_argument("--gross-error", action="store_true", help="+500 N m on power between 44 and 50 s (thesis Fig. 3.15)")
    _add_noise_options(p)
    p.set_defaults(func=_cmd_synthesize)


def _cmd_synthesize(args: argparse.Namespace) -> int:
    from .estimation.measurements import GrossError, synthesize_measurements

    check_output_file(args.out, "--out", [args.cycle, args.vehicle])
    errors = [GrossError()] if args.gross_error else None
    m = synthesize_measurements(args.vehicle, args.cycle, seed=args.seed, noise=_noise(args), gross_errors=errors)
    write_table(m.table, args.out, index=False)
    print(f"{len(m.table)} samples of {m.vehicle.name} on {args.cycle} written to {args.out}")
    return 0


@_command(4)
def _add_estimate(sub) -> None:
    p = sub.add_parser("estimate", help="estimate states and parameters (with intervals) from a trip CSV")
    p.add_argument("trip", help="CSV: time_s, speed_mps|speed_kph, wheel_speed_radps, power_w|power_kw, [grade]")
    p.add_argument("--vehicle", required=True, help="the vehicle; its mass (stage A) or sigma, f_aero (stage B) are known")
    p.add_argument("--stage", choices=["A", "B"], default="A",
                   help="A (default): sigma, f_rc, f_aero with mass known; B: mass, f_rc with sigma, f_aero known")
    p.add_argument("--loss", choices=["squared", "huber"], default="squared", help="least-squares loss (default squared; huber resists gross errors)")
    p.add_argument("--no-bad-data", action="store_true", help="skip the chi-square / normalised-residual loop")
    p.add_argument("--solver", help="cvxpy solver (default CLARABEL)")
    p.add_argument("--confidence", type=float, default=0.95, help="level of the intervals (default 0.95)")
    _json_flag(p)
    _add_noise_options(p)
    p.set_defaults(func=_cmd_estimate)


def _cmd_estimate(args: argparse.Namespace) -> int:
    from .estimation.measurements import read_measurements
    from .estimation.parameters import estimate_mass, estimate_road_load
    from .estimation.state_estimation import estimate_states

    if args.solver:
        from .checks import check_solver

        args.solver = check_solver(args.solver)
    m = read_measurements(args.trip, _noise(args))
    try:
        states = estimate_states(m)
    except InputError as exc:
        raise InputError(f"{args.trip}: {exc}") from None
    options = dict(states=states, bad_data=not args.no_bad_data, solver=args.solver, confidence=args.confidence)
    if args.stage == "A":
        result = estimate_road_load(m, args.vehicle, loss=args.loss, **options)
    else:
        result = estimate_mass(m, args.vehicle, **options)
    if args.json:
        _json({"states": {"iterations": states.iterations, "converged": states.converged,
                          "J": states.J, "dof": states.dof, "flagged": states.flagged,
                          "wheel_radius_m": states.wheel_radius_m, "flags": states.flags},
               "parameters": result.to_dict()})
        return 0
    print(f"state estimate: {states.status} in {states.iterations} iterations, J/dof = {states.J:.0f}/"
          f"{states.dof:.0f}, r_d = {states.wheel_radius_m:.4f} m, {len(states.flagged)} measurements removed")
    print(result)
    if len(result.removed):
        print("rows removed as bad data:")
        _print_frame(result.removed, "{:.1f}")
    return 0


@_command(5)
def _add_predict(sub) -> None:
    p = sub.add_parser("predict", help="energy demand [kWh] from range demand [km]: a vehicles table")
    p.add_argument("--range-km", type=float, nargs="+", help="range demand(s) [km], one vehicle each")
    p.add_argument("--demand", help="CSV with vehicle_id, range_km [, vehicle]")
    p.add_argument("--vehicle", help="vehicle or generic parameters (default generic-compact-ev)")
    p.add_argument("--kwh-per-km", type=float, help="a known consumption [kWh/km] instead of simulating")
    p.add_argument("--figure", metavar="CYCLE=KWH_PER_100KM",
                   help="the car's own published consumption on one cycle at the wall (e.g. hwfet=14.8, "
                        "wltc_3b=16.1): calibrates its drivetrain efficiency and narrows the interval")
    p.add_argument("--station-trips", nargs="+",
                   help="trips recorded near the station (cycle names or CSVs; default, with no --history: wltc_3b)")
    p.add_argument("--history", nargs="+", help="the vehicle's own measured trips (CSV)")
    p.add_argument("--method", choices=["per_trip", "profile"], default="per_trip",
                   help="per_trip (default: mean kWh/km over the trips) or profile (one mean trip)")
    p.add_argument("--uncertainty", action="store_true", help="add the parameters' standard deviation [kWh]")
    _json_flag(p)
    p.add_argument("--out", help="write the vehicles table to this CSV")
    _add_noise_options(p)
    p.set_defaults(func=_cmd_predict)


def _cmd_predict(args: argparse.Namespace) -> int:
    from .estimation.measurements import read_measurements
    from .demand.prediction import predict_demand

    check_output_file(args.out, "--out", [args.demand] + list(args.history or []))
    if args.demand:
        ranges = read_csv(args.demand, "demand table")
    elif args.range_km:
        ranges = args.range_km
    else:
        raise InputError("give --range-km or --demand")
    history = [read_measurements(p, _noise(args)) for p in args.history] if args.history else None
    trips = args.station_trips
    notes = []
    if not (history or trips or args.kwh_per_km is not None):
        # with nothing known about the driving, the typical trip is the type-approval cycle
        trips = ["wltc_3b"]
        notes.append("typical trip: the WLTC class 3b cycle (give --station-trips or --history for your own)")
    vehicle = args.vehicle
    if args.figure:
        from .vehicles.population import calibrate_to_figure

        cycle, _, value = args.figure.partition("=")
        try:
            figure = float(value)
        except ValueError:
            raise InputError(f"--figure {args.figure!r}: give CYCLE=KWH_PER_100KM, e.g. hwfet=14.8") from None
        vehicle = calibrate_to_figure(vehicle or "generic-compact-ev", cycle, figure, origin="--figure")
        notes.append(f"eta_traction {vehicle.eta_traction:.4f}: calibrated to {figure:g} kWh/100 km on {cycle}")
    table = predict_demand(ranges, vehicle, history=history, station_trips=trips,
                           kwh_per_km=args.kwh_per_km, method=args.method, uncertainty=args.uncertainty)
    if not (isinstance(ranges, pd.DataFrame) and "vehicle" in ranges.columns):
        name = getattr(vehicle, "name", vehicle) or "generic-compact-ev"
        notes.insert(0, f"vehicle: {name}" + ("" if args.vehicle or args.figure else
                                              " (the default: the median of the bundled compact cars)"))
    notes.insert(1 if notes and notes[0].startswith("vehicle:") else 0,
                 "energy_kwh is battery side: what the battery must take in; the charger draws more from the "
                 "grid by its losses")
    if "energy_low_kwh" in table and table.source.eq("station_trips").any():
        from .vehicles.population import CALIBRATED_SPREAD, UNFITTED_SPREAD

        spread = CALIBRATED_SPREAD if args.figure else UNFITTED_SPREAD
        which = "cars calibrated to one published figure" if args.figure else "cars of makes the defaults never saw"
        notes.append(f"interval (95 %): {100 * spread['q025']:+.1f} % / {100 * spread['q975']:+.1f} %, the spread of "
                     f"the US EPA population's {which}")
    if args.out:
        write_table(table, args.out, index=False)
    if args.json:
        _json(table, notes)
    else:
        _print_frame(table)
        for note in notes:
            print(f"note: {note}")
    return 0


@_command(6)
def _add_day(sub) -> None:
    p = sub.add_parser("day", help="the thesis's four cost tests (Table 4.3) on the bundled Table 4.1 day")
    p.add_argument("--policy", choices=["thesis", "mpc", "single"], default="thesis", help="scheduling policy of the optimised tests (default thesis, as in Table 4.3)")
    p.add_argument("--seed", type=_whole, default=2024, help="seed of the day's fleet (default 2024)")
    p.add_argument("--vehicles", type=_whole, default=1000, help="arrivals over the day (default 1000, Table 4.1)")
    p.add_argument("--v2g-kwh", type=float, default=0.0, help="how far below arrival energy V2G may discharge [kWh] (default 0)")
    p.add_argument("--solver", default="HIGHS", help="cvxpy LP solver (default HIGHS; Clarabel is the fallback)")
    p.add_argument("--plots", help="write thesis Figs. 4.11-4.14 (EV power per test) to this folder")
    p.add_argument("--out", help="write the cost table to this CSV")
    _json_flag(p)
    p.set_defaults(func=_cmd_day)


def _cmd_day(args: argparse.Namespace) -> int:
    from .station.scenarios import cost_analysis, thesis_day

    check_output_file(args.out, "--out")
    out = check_output_dir(args.plots, "--plots")
    _need_matplotlib(args.plots)
    sc = thesis_day(seed=args.seed, v2g_kwh=args.v2g_kwh, vehicles=args.vehicles)
    table = cost_analysis(sc, policy=args.policy, solver=args.solver,
                          progress=False if (args.json or args.quiet) else None)
    if args.out:
        write_table(table, args.out, index=False)
    fallbacks = _fallbacks(table.attrs["results"].values())
    currency = next(iter(table.attrs["results"].values())).currency
    if args.json:
        _json({"scenario": sc.notes, "policy": args.policy, "currency": currency, "table": table,
               "solver_fallbacks": fallbacks})
    else:
        print(f"Thesis Table 4.3 on the documented Table 4.1 scenario (policy {args.policy!r}, seed {args.seed}):")
        for note in sc.notes:
            print(f"  - {note}")
        _print_frame(table, "{:.3f}")
        order = " > ".join(table.sort_values("cost", ascending=False)["test"])
        print(f"order of costs: {order} (thesis: 1.1 > 1.2 > 3.1 > 2.1)")
        print(f"Costs are in {currency} (AEMO NSW1 prices of 2025-01-31) for the whole site (mall load less PV plus EV), "
              "the thesis's in its own day's market and currency: the two days differ, so compare the ratios to "
              "test 1.1, not the costs.")
        for line in fallbacks:
            print(f"note: solver fallback: {line}")
    if out is not None:
        # drawn after the table is out: a failed plot never costs the user the computation
        figures = {"1.1": "4.11", "1.2": "4.12", "2.1": "4.13", "3.1": "4.14"}
        for test, res in table.attrs["results"].items():
            res.plot(str(out / f"fig_{figures[test]}_test_{test}.png"),
                     title=f"test {test}: {table.set_index('test').loc[test, 'description']} (thesis Fig. {figures[test]})")
        if not args.json:
            print(f"figures 4.11-4.14 written to {out}{os.sep}")
    return 0


def _fallbacks(results) -> list[str]:
    """One line per LP that needed a solver other than the first (the CLI reports them)."""
    lines = []
    for res in results:
        solves = getattr(res, "solves", None)
        if solves is None or not len(solves) or "fallback_from" not in solves:
            continue
        for _, row in solves[solves.fallback_from.notna()].iterrows():
            lines.append(f"{res.policy}: window at {row.get('window_start')}: solved by {row['solver']} after "
                         f"{row['fallback_from']}")
    return lines


@_command(7)
def _add_schedule(sub) -> None:
    p = sub.add_parser("schedule", help="schedule a station day from a vehicles CSV and a time-series CSV")
    p.add_argument("vehicles", help="a scenario TOML file (see evopt example), or a vehicles CSV: vehicle_id, "
                                    "arrival, departure, energy_kwh [, max_kw, port, v2g_kwh, label, deadline]")
    p.add_argument("series", nargs="?", help="with a vehicles CSV: the series CSV (time, price_per_kwh, load_kw, pv_kw)")
    p.add_argument("--slots", type=int, help="with a vehicles CSV: number of chargers")
    p.add_argument("--slot-kw", type=float, help="with a vehicles CSV: power of each charger [kW]")
    p.add_argument("--capacity-kw", type=float, help="station capacity P_CS [kW] (default slots x slot-kw)")
    p.add_argument("--storage-kwh", type=float, help="stationary battery capacity [kWh] (with --storage-kw; default none)")
    p.add_argument("--storage-kw", type=float, help="stationary battery power [kW] (with --storage-kwh)")
    p.add_argument("--v2g", action="store_true", help="let vehicles discharge (within v2g_kwh of their arrival energy)")
    p.add_argument("--policy", choices=["mpc", "offline", "single", "thesis", "uncontrolled"], default=None,
                   dest="policy_given",
                   help="mpc (default: rolling, admission on arrival), offline (alias single: every arrival "
                        "known), thesis (the thesis's rolling policy) or uncontrolled")
    p.add_argument("--horizon", default="3h", help="rolling window length (default 3h)")
    p.add_argument("--restart", default="30min", help="period between restarts (default 30min)")
    p.add_argument("--admit", choices=["auto", "arrival", "immediate", "restart"], default="auto",
                   help="mpc: a vehicle arriving between restarts gets a window at once (arrival; auto, the default, "
                        "does so unless arrivals outnumber restarts 4 to 1), "
                        "charges at once at full power (immediate) or waits (restart)")
    p.add_argument("--resolution", default="1min", help="step of the schedule (default 1min)")
    p.add_argument("--grid-import-kw", type=float, help="limit on the site's net grid import [kW] (default: none)")
    p.add_argument("--solver", help="MCF (the min-cost flow of a plain offline day), HIGHS or CLARABEL (default: "
                                    "MCF where the day allows it, else HIGHS; Clarabel is the fallback)")
    p.add_argument("--currency", help="the tariff's currency, ISO 4217 (e.g. USD, EUR, AUD), shown with every cost "
                                      "(default: the scenario file's [tariff] currency, else none)")
    p.add_argument("--past-end", choices=["error", "cut", "carry"], default="error",
                   help="a vehicle departing after the series' end: error (default), cut its stay at the end, "
                        "or carry what it still needs over to the next day")
    p.add_argument("--before-start", choices=["error", "carry"], default="error",
                   help="a vehicle plugged in before the series' start: error (default) or carried over "
                        "(its energy_kwh is what it still needs)")
    p.add_argument("--parquet", action="store_true", help="with --out-dir: Parquet files (needs pyarrow), not CSV")
    p.add_argument("--plot", help="draw the day (power, energy owed, storage, price) to this PNG, after the table")
    p.add_argument("--dayfirst", action="store_true", help="times are day-first (31/01/2025 09:00), not ISO 8601")
    p.add_argument("--date-format", help="strftime format of the times, e.g. '%%d/%%m/%%Y %%H:%%M' (default ISO 8601)")
    p.add_argument("--out-dir", help="write vehicles.csv, power.csv and ev_power_kw.csv here")
    _json_flag(p)
    p.set_defaults(func=_cmd_schedule)


def _cmd_schedule(args: argparse.Namespace) -> int:
    from .station.model import Station, Storage

    out = check_output_dir(args.out_dir, "--out-dir")
    check_output_file(args.plot, "--plot", [args.vehicles, args.series])
    _need_matplotlib(args.plot)
    for p in (args.vehicles, args.series):
        if p and out is not None and os.path.abspath(os.path.dirname(p) or ".") == os.path.abspath(out) and \
                os.path.basename(p) in ("vehicles.csv", "power.csv", "ev_power_kw.csv"):
            raise InputError(f"--out-dir {out} would overwrite the input {p}")
    if args.parquet:
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise InputError("--parquet needs pyarrow: pip install pyarrow") from None
    if args.vehicles.endswith(".toml"):
        from .station.scenario_file import load_scenario, run_scenario

        if args.series or args.slots is not None or args.slot_kw is not None:
            raise InputError("a scenario file describes the station, series and fleet: give it alone "
                             "(no SERIES, --slots or --slot-kw)")
        spec = load_scenario(args.vehicles)
        if args.currency:
            from .checks import check_currency

            spec.series.attrs["currency"] = check_currency(args.currency, "--currency")
        overrides = {k: v for k, v in (("name", args.policy_given), ("v2g", True if args.v2g else None)) if v}
        res = run_scenario(spec, progress=False if (args.json or args.quiet) else None, **overrides)
        return _schedule_output(args, res, out)
    if not args.series:
        raise InputError("give a vehicles CSV and a series CSV, or a scenario TOML file")
    if args.slots is None or args.slot_kw is None:
        raise InputError("--slots and --slot-kw are needed with a vehicles CSV (or use a scenario TOML file)")
    from .station.scenario_file import ScenarioSpec, run_scenario

    series = _read_series(args.series, args)
    if args.currency:
        from .checks import check_currency

        series.attrs["currency"] = check_currency(args.currency, "--currency")
    if (args.storage_kwh is None) != (args.storage_kw is None):
        raise InputError("--storage-kwh and --storage-kw go together: give both, or neither")
    storage = Storage(args.storage_kwh, args.storage_kw) if args.storage_kwh else None
    station = Station(slots=args.slots, slot_kw=args.slot_kw, capacity_kw=args.capacity_kw, storage=storage,
                      grid_import_kw=args.grid_import_kw)
    # the same day a scenario file describes, run the same way
    policy = {"name": args.policy_given or "mpc", "horizon": args.horizon, "restart": args.restart,
              "admit": args.admit, "v2g": bool(args.v2g), "past_end": args.past_end,
              "before_start": args.before_start, "solver": args.solver}
    spec = ScenarioSpec(path=None, station=station, vehicles=read_csv(args.vehicles, "vehicles file"), series=series,
                        start=None, end=None, resolution=args.resolution, policy=policy, dayfirst=args.dayfirst,
                        date_format=args.date_format)
    res = run_scenario(spec, progress=False if (args.json or args.quiet) else None)
    return _schedule_output(args, res, out)


def _schedule_output(args: argparse.Namespace, res, out) -> int:
    if out is not None and args.parquet:
        res.export(out, fmt="parquet")
    elif out is not None:
        write_table(res.vehicles, out / "vehicles.csv", index=False)
        write_table(res.power, out / "power.csv", index_label="time")
        write_table(res.ev_power, out / "ev_power_kw.csv", index_label="time")
    fallbacks = _fallbacks([res])
    if args.json:
        _json({"summary": res.summary, "costs": res.costs.to_dict(), "vehicles": res.vehicles,
               "notes": res.notes, "solver_fallbacks": fallbacks})
    else:
        cur = f" {res.currency}" if res.currency else ""
        for key, value in res.summary.items():
            if key == "currency":
                continue
            unit = cur if key.startswith("cost") else ""
            print(f"{key:>22}: {value:.6g}{unit}" if isinstance(value, float) else f"{key:>22}: {value}")
        for note in res.notes:
            print(f"note: {note}")
        for line in fallbacks:
            print(f"note: solver fallback: {line}")
    if args.plot:
        # after the table: a failed plot never costs the user the computation
        import matplotlib

        matplotlib.use("Agg")
        res.plot(args.plot)
        if not args.json:
            print(f"figure written to {args.plot}")
    return 0


@_command(12)
def _add_queue(sub) -> None:
    p = sub.add_parser("queue", help="the rule-based charging queue over a day (thesis 4.4, Fig. 4.15)")
    p.add_argument("scenario", help="'thesis' (the bundled Table 4.1 day) or a vehicles CSV")
    p.add_argument("--capacity-kw", type=float, default=700.0, help="P_CS [kW] (default 700: binds on the thesis day)")
    p.add_argument("--slots", type=int, default=600, help="chargers (default 600, thesis Table 4.1)")
    p.add_argument("--slot-kw", type=float, default=7.0, help="power of each charger [kW] (default 7)")
    p.add_argument("--order", choices=["energy", "fifo", "deadline"], default="energy", help="priority rule (default energy: least energy first, with waiting-time aging)")
    p.add_argument("--aging", type=float, default=0.1, help="priority gained per minute waited (kWh/min for energy order; default 0.1)")
    p.add_argument("--backfill", action="store_true", help="admit later vehicles that fit when the next does not")
    p.add_argument("--seed", type=_whole, default=2024, help="seed of the thesis day's fleet (default 2024)")
    p.add_argument("--compare-lp", action="store_true", help="beside the LP optimum at the same P_CS (about 10 s)")
    p.add_argument("--plot", help="save queue length over the day and the waiting-time histogram to this PNG")
    p.add_argument("--out", help="write the per-vehicle record to this CSV")
    _json_flag(p)
    p.set_defaults(func=_cmd_queue)


def _cmd_queue(args: argparse.Namespace) -> int:
    from .station.queue import run_queue
    from .station.scenarios import compare_queue_with_lp, thesis_day
    from .station.model import Station

    inputs = [] if args.scenario == "thesis" else [args.scenario]
    check_output_file(args.out, "--out", inputs)
    check_output_file(args.plot, "--plot", inputs)
    _need_matplotlib(args.plot)
    if args.compare_lp and args.scenario != "thesis":
        raise InputError("--compare-lp needs the thesis scenario (prices, load and PV)")
    if args.scenario == "thesis":
        sc = thesis_day(seed=args.seed)
        vehicles = sc.vehicles
    else:
        sc = None
        vehicles = read_csv(args.scenario, "vehicles file")
    station = Station(slots=args.slots, slot_kw=args.slot_kw, capacity_kw=args.capacity_kw)
    res = run_queue(station, vehicles, order=args.order, aging=args.aging, backfill=args.backfill)
    if args.out:
        write_table(res.vehicles, args.out, index=False)
    comparison = None
    if args.compare_lp:
        comparison = compare_queue_with_lp(sc, capacity_kw=args.capacity_kw, order=args.order, aging=args.aging)
    if args.json:
        out = {"summary": res.summary, "notes": res.notes}
        if comparison is not None:
            out["comparison"] = comparison
        _json(out)
        if args.plot:
            res.plot(args.plot)
        return 0
    print(f"queue at P_CS = {args.capacity_kw:g} kW, order {args.order!r}, aging {args.aging:g}:")
    for key, value in res.summary.items():
        print(f"{key:>22}: {value:.4g}" if isinstance(value, float) else f"{key:>22}: {value}")
    for note in res.notes:
        print(f"note: {note}")
    if comparison is not None:
        print()
        _print_frame(comparison, "{:.3f}")
    if args.plot:
        res.plot(args.plot)
    return 0


def _whole(text: str) -> int:
    """A whole number >= 0 (seeds, counts): argparse's one-line refusal otherwise."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return n


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="evopt", description=__doc__.split("\n")[0])
    parser.add_argument("--version", action="version", version=f"evopt {_version()}")
    # -v, -q and --debug go before or after the command; a subcommand's value wins
    def common(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
        p.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                       help="diagnostics on stderr: -v progress and timings, -vv debugging (default: warnings only)")
        p.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                       help="errors only: no progress bars, no warnings")
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show Python tracebacks (for bug reports)")
        return p

    common(parser)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_parser = sub.add_parser

    def add_parser(name, **kwargs):
        return common(_add_parser(name, **kwargs))

    sub.add_parser = add_parser
    for _, register in sorted(_COMMANDS, key=lambda item: item[0]):
        register(sub)
    return parser


def _version() -> str:
    from . import __version__

    return __version__


def _configure_logging(verbose: int, quiet: bool) -> None:
    """Diagnostics go to stderr through the logging module: warnings by default, -v info, -vv debug."""
    import logging

    level = logging.ERROR if quiet else (logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING)
    logger = logging.getLogger("evopt")
    logger.setLevel(level)
    for h in [h for h in logger.handlers if getattr(h, "_evopt", False)]:
        logger.removeHandler(h)  # a handler of an earlier call may hold a closed stream
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("evopt: %(message)s"))
    handler._evopt = True  # type: ignore[attr-defined]
    logger.addHandler(handler)
    logger.propagate = False


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``evopt`` console script.

    Exit codes: 0 done, 2 bad input (one line on stderr naming the culprit), 1 an internal
    failure (one line; ``--debug`` shows the traceback), 130 interrupted (Ctrl-C).
    """
    try:
        args = build_parser().parse_args(argv)
        _COMMAND[:] = [args.command] + [c for c in (getattr(args, "zoo_command", None),
                                                     getattr(args, "fleet_command", None)) if c]
        debug = bool(getattr(args, "debug", False))
        args.verbose, args.quiet = int(getattr(args, "verbose", 0)), bool(getattr(args, "quiet", False))
        _configure_logging(args.verbose, args.quiet)
    except KeyboardInterrupt:  # Ctrl-C before the command runs: the same one line as during it
        print("evopt: interrupted", file=sys.stderr)
        return 130
    try:
        return _run(args, debug)
    finally:
        import logging

        logger = logging.getLogger("evopt")
        for h in [h for h in logger.handlers if getattr(h, "_evopt", False)]:
            logger.removeHandler(h)


def _run(args: argparse.Namespace, debug: bool) -> int:
    try:
        return int(args.func(args))
    except EvoptError as exc:
        if debug:
            raise
        print(f"evopt: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("evopt: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (evopt ... | head): stop quietly; stdout is closed for the exit flush
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 0
    except Exception as exc:  # a bug, not bad input: one line, the traceback only with --debug
        if debug:
            raise
        print(f"evopt: internal error: {type(exc).__name__}: {' '.join(str(exc).split())[:500]} "
              "(run with --debug for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
