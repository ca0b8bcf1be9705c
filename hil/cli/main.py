"""`hil`: the rig's command line (sim, run, run-all, report, replay, view, fault)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from hil.cli.common import (EXIT_OK, add_controller_args, add_plant_args, format_metrics, print_json,
                            run_main)


def _cmd_sim(args: argparse.Namespace) -> int:
    from hil.config import gain_set, load_plant_config, load_scenario
    from hil.control import CONTROLLERS
    from hil.errors import ConfigError
    from hil.metrics import compute_metrics
    from hil.signals import save
    from hil.sim import simulate

    if args.controller not in CONTROLLERS:
        raise ConfigError(f"unknown controller {args.controller!r} (known: {', '.join(CONTROLLERS)})")
    scenario = load_scenario(args.scenario)
    plant_cfg = load_plant_config(Path(args.config) if args.config else None)
    gains_name, gains = gain_set(args.gains, Path(args.gains_file) if args.gains_file else None)
    signals = simulate(scenario, args.controller, gains, plant_cfg)
    metrics = compute_metrics(signals, scenario, has_observer=args.controller == "smc-smdo")
    if args.out:
        out = Path(args.out)
        save(out / "signals.npz", signals, scenario=scenario.name, controller=args.controller,
             gains=gains_name)
    if args.json:
        print_json({"scenario": scenario.name, "controller": args.controller, "gains": gains_name,
                    "metrics": metrics})
    else:
        print(f"{scenario.name} / {args.controller} (gains: {gains_name}), in-process lock-step")
        print(format_metrics(metrics))
        if args.out:
            print(f"signals: {Path(args.out) / 'signals.npz'}")
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    from hil.report import write_report

    path = write_report(Path(args.out), progress=not args.quiet)
    print(f"report: {path}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil", description="hil-ev: software HIL rig for an EV PMSM traction drive.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("sim", help="run a scenario in-process, lock-step, no bus",
                       description="Run a scenario in-process in lock-step (same plant, controller and "
                                   "frame quantisation as the daemons, no sockets) and print its metrics.")
    p.add_argument("scenario", help="scenario name (config/scenarios/NAME.yaml) or path to a YAML file")
    add_controller_args(p)
    add_plant_args(p)
    p.add_argument("--out", metavar="DIR", help="write DIR/signals.npz")
    p.add_argument("--json", action="store_true", help="print one JSON object with the metrics")
    p.set_defaults(func=_cmd_sim)

    p = sub.add_parser("report", help="every paper scenario x every controller, both gain sets -> report.md",
                       description="Run every paper scenario with every controller in both gain sets "
                                   "(paper-style and fair) and write report.md with Table 2 and figures.")
    p.add_argument("--out", metavar="DIR", default="out/report", help="output directory (default: out/report)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=_cmd_report)

    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    return run_main(lambda a: a.func(a), parser, argv)


if __name__ == "__main__":
    sys.exit(main())
