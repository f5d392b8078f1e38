"""The ``evopt`` command line.

    evopt simulate VEHICLE CYCLE [--json] [--out steps.csv] [--plot fig.png]
    evopt validate [--json] [--brake-blending regen_first]
    evopt vehicles | evopt cycles
    evopt zoo list | evopt zoo run [NAME ...] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

import pandas as pd

from .errors import EvoptError


def _print_frame(frame: pd.DataFrame, floatfmt: str = "{:.4f}") -> None:
    with pd.option_context("display.max_rows", None, "display.max_columns", None, "display.width", 200,
                           "display.float_format", floatfmt.format):
        print(frame.to_string(index=False))


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .drivetrain import simulate
    from .vehicle import load_vehicle

    vehicle = load_vehicle(args.vehicle)
    if args.brake_blending:
        vehicle = vehicle.replace(brake_blending=args.brake_blending)
    result = simulate(vehicle, args.cycle)
    if args.out:
        result.steps.to_csv(args.out, index=False)
    if args.plot:
        result.plot(args.plot)
    totals = result.totals()
    if args.json:
        print(json.dumps(totals, indent=2))
    else:
        for key, value in totals.items():
            print(f"{key:>20}: {value:.6g}" if isinstance(value, float) else f"{key:>20}: {value}")
        if args.out:
            print(f"{'steps written to':>20}: {args.out}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from .validation import TABLE_3_2_TOLERANCE_PCT, cycle_consumption_table, validate_table

    overrides = {"brake_blending": args.brake_blending} if args.brake_blending else {}
    table = validate_table(**overrides)
    cycles = cycle_consumption_table(**overrides)
    if args.json:
        print(json.dumps({"table_3_2": table.to_dict(orient="records"),
                          "cycles": cycles.to_dict(orient="records")}, indent=2))
        return 0
    blending = args.brake_blending or "axle_load"
    print(f"Thesis Table 3.2: WLTC class 3b battery kWh/km x WLTP range vs usable battery "
          f"(brake blending: {blending}; bar {TABLE_3_2_TOLERANCE_PCT:g} %)")
    _print_frame(table)
    inside = int(table["within_5pct"].sum())
    print(f"{inside} of {len(table)} cars within {TABLE_3_2_TOLERANCE_PCT:g} %; "
          f"worst {table['difference_pct'].abs().max():.2f} % (thesis worst 4.44 %)\n")
    print("kWh/100 km on UDDS and HWFET (battery side) beside US EPA label figures (wall, derated)")
    _print_frame(cycles.pivot(index="vehicle", columns="cycle").reset_index(), "{:.2f}")
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from .cycles import list_cycles
    from .vehicle import list_vehicles

    for name in (list_vehicles() if args.command == "vehicles" else list_cycles()):
        print(name)
    return 0


def _cmd_zoo(args: argparse.Namespace) -> int:
    from . import zoo

    if args.zoo_command == "list":
        for inst in zoo.discover(args.root):
            print(f"{inst.name:40s} {inst.kind:14s} {inst.reference.get('how', '')}")
        return 0
    table = zoo.run(args.names or None, args.root)
    statuses = table.groupby("instance", sort=False)["status"].first()
    failed = [name for name, status in statuses.items() if not zoo.status_ok(status)]
    if args.json:
        print(json.dumps({"results": table.to_dict(orient="records"), "failed": failed}, indent=2))
    else:
        _print_frame(table[["instance", "kind", "status", "metric", "value", "reference", "error", "time_s"]], "{:.6g}")
        counts = statuses.value_counts().to_dict()
        print("\n" + ", ".join(f"{n} {s}" for s, n in counts.items()) + f" ({len(statuses)} instances)")
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="evopt", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="simulate a vehicle on a cycle or trip CSV")
    p.add_argument("vehicle", help="bundled vehicle name (evopt vehicles) or a .toml/.json/.yaml file")
    p.add_argument("cycle", nargs="?", default="wltc_3b", help="bundled cycle name (evopt cycles) or a trip CSV")
    p.add_argument("--json", action="store_true", help="print totals as JSON")
    p.add_argument("--out", help="write the per-step table to this CSV")
    p.add_argument("--plot", help="save speed, battery power and motor operating points to this PNG")
    p.add_argument("--brake-blending", choices=["axle_load", "regen_first"])
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("validate", help="reproduce thesis Table 3.2 and UDDS/HWFET consumption")
    p.add_argument("--json", action="store_true")
    p.add_argument("--brake-blending", choices=["axle_load", "regen_first"])
    p.set_defaults(func=_cmd_validate)

    for name in ("vehicles", "cycles"):
        sub.add_parser(name, help=f"list bundled {name}").set_defaults(func=_cmd_list)

    p = sub.add_parser("zoo", help="the problem zoo")
    zsub = p.add_subparsers(dest="zoo_command", required=True)
    zl = zsub.add_parser("list", help="list instances")
    zl.add_argument("--root", help="zoo folder (default: problems/)")
    zr = zsub.add_parser("run", help="run instances, exit 1 if any leaves its tolerance")
    zr.add_argument("names", nargs="*")
    zr.add_argument("--json", action="store_true")
    zr.add_argument("--root", help="zoo folder (default: problems/)")
    p.set_defaults(func=_cmd_zoo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``evopt`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except EvoptError as exc:
        print(f"evopt: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
