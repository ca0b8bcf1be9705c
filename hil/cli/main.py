"""`hil`: the rig's command line (sim, sweep, run, run-all, report, replay, view, fault)."""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Sequence
from pathlib import Path

from hil.cli.common import (EXIT_INVALID, EXIT_OK, add_controller_args, add_dbc_args, add_plant_args,
                            format_metrics, print_json, run_main)


def _cmd_sim(args: argparse.Namespace) -> int:
    from hil.config import gain_set, load_plant_config, load_scenario
    from hil.control import CONTROLLERS, has_observer
    from hil.errors import ConfigError
    from hil.analysis.metrics import compute_metrics
    from hil.record.signals import save
    from hil.app.sim import reactions, simulate_nodes

    if args.controller not in CONTROLLERS:
        raise ConfigError(f"unknown controller {args.controller!r} (known: {', '.join(CONTROLLERS)})")
    scenario = load_scenario(args.scenario)
    plant_cfg = load_plant_config(Path(args.config) if args.config else None)
    gains_name, gains = gain_set(args.gains, Path(args.gains_file) if args.gains_file else None)
    from hil.app.sim import default_codec
    from hil.canbus.codec import dbc_path

    signals, plant, ctrl = simulate_nodes(scenario, args.controller, gains, plant_cfg,
                                          codec=default_codec(dbc_path(args.dbc, args.fd)))
    react = reactions(plant, ctrl)
    metrics = compute_metrics(signals, scenario, has_observer=has_observer(args.controller))
    if args.out:
        out = Path(args.out)
        save(out / "signals.npz", signals, scenario=scenario.name, controller=args.controller,
             gains=gains_name)
    if args.json:
        print_json({"scenario": scenario.name, "controller": args.controller, "gains": gains_name,
                    "metrics": metrics, **({"reactions": react} if react else {})})
    else:
        print(f"{scenario.name} / {args.controller} (gains: {gains_name}), in-process lock-step")
        print(format_metrics(metrics))
        for key, cycles in react.items():
            print(f"  {key.replace('_', ' '):24} {', '.join(map(str, cycles)) or '-'}")
        if args.out:
            print(f"signals: {Path(args.out) / 'signals.npz'}")
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    import sys as _sys

    from hil.config import gain_set, load_scenario
    from hil.control import CONTROLLERS
    from hil.errors import ConfigError
    from hil.app.runner import RunOptions, run

    if args.controller not in CONTROLLERS:
        raise ConfigError(f"unknown controller {args.controller!r} (known: {', '.join(CONTROLLERS)})")
    scenario = load_scenario(args.scenario)
    gain_set(args.gains)  # validate the name before starting processes
    opts = RunOptions(scenario=scenario, scenario_arg=args.scenario, controller=args.controller,
                      gains=args.gains, bus=args.bus, lockstep=args.lockstep, out=Path(args.out),
                      config=Path(args.config) if args.config else None, rt=args.rt,
                      rrd=not args.no_rrd, rerun_connect=args.rerun_connect,
                      kill_ctrl_at_s=args.kill_ctrl_at, restart_after_s=args.restart_after, twin=args.twin,
                      dbc=args.dbc, fd=args.fd)
    say = (lambda s: print(f"hil run: {s}", file=_sys.stderr, flush=True)) if not args.json else None
    result = run(opts, progress=say)
    if args.json:
        print_json(result)
    else:
        print(f"{result['scenario']} / {result['controller']} over {result['bus']} ({result['mode']})")
        print(format_metrics(result["metrics"]))
        t = result["timing"]
        print(f"  loop lateness p50/p99/max  {t['loop_lateness_us']['p50']}/{t['loop_lateness_us']['p99']}/"
              f"{t['loop_lateness_us']['max']} us")
        print(f"  round trip p50/p99/max     {t['round_trip_us']['p50']}/{t['round_trip_us']['p99']}/"
              f"{t['round_trip_us']['max']} us")
        load = "n/a (lock-step)" if t["bus_load_pct"] is None else f"{t['bus_load_pct']} %"
        print(f"  deadline misses {t['deadline_misses']}, frames lost {t['frames_lost']}, bus load {load} "
              f"({result['can']['profile']}; worst case of the DBC {result['can']['worst_case_load_pct']} %)")
        for key, path in result["outputs"].items():
            print(f"  {key}: {path}")
        v = result["verdict"]
        print("  verdict: valid" if v["valid"] else "  verdict: NOT VALID\n" + "\n".join(
            f"    - {r}" for r in v["reasons"]))
    return EXIT_OK if result["verdict"]["valid"] else EXIT_INVALID


def _cmd_run_all(args: argparse.Namespace) -> int:
    from hil.control import CONTROLLERS
    from hil.errors import ConfigError
    from hil.app.runall import run_all

    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers:
        raise ConfigError(f"--controllers: unknown {bad} (known: {', '.join(CONTROLLERS)})")
    report = run_all(Path(args.out), controllers=controllers, bus=args.bus, lockstep=args.lockstep,
                     rt=args.rt, offline_report=not args.no_offline,
                     progress=lambda s: print(f"hil run-all: {s}", file=sys.stderr, flush=True))
    print(f"report: {report}")
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    from hil.app.report import write_report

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
    add_dbc_args(p)
    p.add_argument("--out", metavar="DIR", help="write DIR/signals.npz")
    p.add_argument("--json", action="store_true", help="print one JSON object with the metrics")
    p.set_defaults(func=_cmd_sim)

    p = sub.add_parser("run", help="run a scenario with hil-plant and hil-ctrl as two processes over a bus",
                       epilog="Exit status: 0 a valid run; 3 the run finished and wrote every output but its "
                              "verdict is not valid (reasons in the output and result.json); 2 bad input or "
                              "a failed run.",
                       description="Start hil-plant and hil-ctrl as two processes on one CAN bus, run the "
                                   "scenario, stop both cleanly, and print its metrics and timing.")
    p.add_argument("scenario", help="scenario name or YAML path")
    add_controller_args(p)
    add_plant_args(p)
    p.add_argument("--bus", default="auto", metavar="auto|SPEC",
                   help="auto (default): vcan0 if it exists, else udp_multicast in a private network "
                        "namespace; or any --bus spec of hil-plant")
    p.add_argument("--lockstep", action="store_true", help="deterministic lock-step instead of real time")
    add_dbc_args(p)
    p.add_argument("--no-rt", dest="rt", action="store_false", default=True,
                   help="skip the daemons' real-time set-up")
    p.add_argument("--out", metavar="DIR", default="out/run",
                   help="output directory: run.rrd, bus.log, signals.npz, result.json (default: out/run)")
    p.add_argument("--no-rrd", action="store_true", help="do not record to Rerun")
    p.add_argument("--rerun-connect", metavar="ADDR", default=None, help="stream live to a Rerun viewer")
    p.add_argument("--json", action="store_true", help="print one JSON object: metrics and timing")
    p.add_argument("--no-twin", dest="twin", action="store_false", default=True,
                   help="do not run hil sim of the same scenario to check the result against (verdict)")
    p.add_argument("--kill-ctrl-at", type=float, default=None, metavar="S",
                   help="drill: SIGKILL hil-ctrl S seconds after the scenario started")
    p.add_argument("--restart-after", type=float, default=None, metavar="S",
                   help="drill: start a new hil-ctrl S seconds after killing it")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("run-all", help="the main job: every paper scenario x controller over the bus + report",
                       description="Run every paper scenario with every controller as a full HIL run over "
                                   "the best available bus, next to hil sim, and write OUT/report.md plus the "
                                   "offline comparison report (OUT/offline/report.md).")
    p.add_argument("--out", metavar="DIR", default="out/run", help="output directory (default: out/run)")
    p.add_argument("--controllers", default=",".join(("pi", "smc-sign", "smc-sat", "smc-smdo")),
                   metavar="LIST", help="comma-separated controllers (default: all four)")
    p.add_argument("--bus", default="auto", metavar="auto|SPEC", help="as for hil run (default: auto)")
    p.add_argument("--lockstep", action="store_true", help="lock-step instead of real time")
    p.add_argument("--no-rt", dest="rt", action="store_false", default=True, help="skip the real-time set-up")
    p.add_argument("--no-offline", action="store_true", help="skip the offline comparison report")
    p.set_defaults(func=_cmd_run_all)

    p = sub.add_parser("report", help="every paper scenario x every controller, both gain sets -> report.md",
                       description="Run every paper scenario with every controller in both gain sets "
                                   "(paper-style and fair) and write report.md with Table 2 and figures.")
    p.add_argument("--out", metavar="DIR", default="out/report", help="output directory (default: out/report)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=_cmd_report)

    from hil.cli.replay import add_replay_parser, add_view_parser
    from hil.cli.sweep import add_sweep_parser

    add_sweep_parser(sub)

    add_replay_parser(sub)
    add_view_parser(sub)

    p = sub.add_parser("fault", help="a rogue node on a live bus: flood, fuzz, spoof, stale",
                       add_help=False, description="see `hil fault --help`")
    p.add_argument("fault_args", nargs=argparse.REMAINDER)
    p.set_defaults(func=lambda a: _fault_main(a.fault_args))

    return parser


@functools.lru_cache(maxsize=1)
def _parser() -> argparse.ArgumentParser:
    """One parser per process (building it costs ~1 ms, a third of a compiled `hil sim` run); parsing does
    not change it."""
    return build_parser()


def _fault_main(rest: list[str]) -> int:
    from hil.cli.fault import main as fault_main

    return fault_main(rest)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["fault"]:  # its own parser, options and all
        return _fault_main(args[1:])
    return run_main(lambda a: a.func(a), _parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
