"""`hil`: the rig's command line (sim, sweep, run, run-all, report, replay, view, fault)."""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Sequence
from pathlib import Path

from hil.record.outputs import check_out_dir
from hil.cli.common import (EXIT_INVALID, EXIT_OK, OneLineParser, add_controller_args, add_dbc_args,
                            add_plant_args, add_plugin_arg, format_metrics, number, print_json, run_main)


def _cmd_sim(args: argparse.Namespace) -> int:
    from hil.analysis.metrics import compute_metrics
    from hil.config import gain_set, load_plant_config, load_scenario
    from hil.control import has_observer
    from hil.record.signals import save

    has_observer(args.controller)  # an unknown name fails here, listing the known ones
    scenario = load_scenario(args.scenario)
    plant_cfg = load_plant_config(Path(args.config) if args.config else None)
    gains_name, gains = gain_set(args.gains, Path(args.gains_file) if args.gains_file else None)
    from hil.canbus.codec import dbc_path

    if args.out:
        check_out_dir(Path(args.out))
    signals, why_nodes, react, model = _sim_signals(scenario, args.controller, gains, plant_cfg,
                                                    dbc_path(args.dbc, args.fd, args.secoc_key is not None),
                                                    args.secoc_key)
    metrics = compute_metrics(signals, scenario, has_observer=has_observer(args.controller))
    if args.out:
        out = Path(args.out)
        save(out / "signals.npz", signals, scenario=scenario.name, controller=args.controller,
             gains=gains_name)
    result = {"scenario": scenario.name, "controller": args.controller, "gains": gains_name, "metrics": metrics,
              "sim_path": "compiled" if why_nodes is None else "nodes",
              **({} if why_nodes is None else {"sim_path_reason": why_nodes})}
    if scenario.cycle is not None:
        from hil.cycles import scenario_cycle_metrics

        result["cycle"] = scenario_cycle_metrics(scenario, plant_cfg, signals)
        from hil.app.energy import cycle_energy

        energy = cycle_energy(model, result["cycle"]["distance_km"])
        result["energy"] = energy["energy"]
        result["ledger"] = energy["ledger"]  # the check: battery = losses + wheels + stored, and what it misses
        if args.out:
            from hil.app.energy import write_energy_outputs

            write_energy_outputs(Path(args.out), scenario, plant_cfg, signals, model, energy)
    if args.json:
        print_json({**result, **({"reactions": react} if react else {})})
    else:
        how = "compiled" if why_nodes is None else f"Python nodes: {why_nodes}"
        print(f"{scenario.name} / {args.controller} (gains: {gains_name}), in-process lock-step ({how})")
        print(format_metrics(metrics))
        for key, cycles in react.items():
            print(f"  {key.replace('_', ' '):24} {', '.join(map(str, cycles)) or '-'}")
        if "cycle" in result:
            print("  cycle: " + ", ".join(f"{k} {v}" for k, v in result["cycle"].items()))
            from hil.app.energy import format_energy

            print(format_energy(energy))
        if args.out:
            print(f"signals: {Path(args.out) / 'signals.npz'}")
    return EXIT_OK


def _sim_signals(scenario, controller, gains, plant_cfg, dbc, secoc_key=None):  # noqa: ANN001, ANN202
    """The run on the compiled path (:mod:`hil.compiled`, bit-identical to the nodes, no protocol reactions in
    a run it applies to), or on the Python nodes where it does not: (signals, why the nodes ran or None, the
    nodes' reactions, the plant model at the end: what a cycle's energy ledger reads). With ``secoc_key`` (the
    authenticated profile) always the nodes: they seal and verify every frame with that key."""
    from hil.app.sim import default_codec, reactions, simulate_nodes
    from hil.canbus.codec import open_codec
    from hil.compiled import compiled_run

    if secoc_key is not None:
        run, why = None, "the authenticated profile (--secoc-key): the nodes seal and verify every frame"
        codec = open_codec(dbc, secoc_key)
    else:
        run, why = compiled_run(scenario, controller, gains, plant_cfg, dbc=dbc)
        codec = None
    if run is not None:
        return run[0], None, {}, run[1]
    signals, plant, ctrl = simulate_nodes(scenario, controller, gains, plant_cfg,
                                          codec=codec if codec is not None else default_codec(dbc))
    return signals, why, reactions(plant, ctrl), plant.model


def _cmd_run(args: argparse.Namespace) -> int:
    import sys as _sys

    from hil.app.runner import RunOptions, run
    from hil.config import gain_set, load_scenario
    from hil.control import has_observer

    has_observer(args.controller)  # an unknown name fails here, listing the known ones
    scenario = load_scenario(args.scenario)
    gains_file = Path(args.gains_file) if args.gains_file else None
    gain_set(args.gains, gains_file)[1].of(args.controller)  # validate the file, the set and its gains first
    from hil.config import load_plant_config

    plant_cfg = load_plant_config(Path(args.config) if args.config else None)
    if scenario.cycle is not None:  # a cycle excerpt outside its cycle fails here, before any process starts
        from hil.cycles import scenario_cycle

        scenario_cycle(scenario, plant_cfg)
    check_out_dir(Path(args.out))
    if args.secoc_key is not None:  # a missing or bad key, or another profile's --dbc: one line, before any process
        from hil.canbus.codec import dbc_path, open_codec

        open_codec(dbc_path(args.dbc, args.fd, True), args.secoc_key)
    opts = RunOptions(scenario=scenario, scenario_arg=args.scenario, controller=args.controller,
                      gains=args.gains, gains_file=gains_file, bus=args.bus, lockstep=args.lockstep,
                      out=Path(args.out),
                      config=Path(args.config) if args.config else None, rt=args.rt,
                      rrd=not args.no_rrd, rerun_connect=args.rerun_connect,
                      kill_ctrl_at_s=args.kill_ctrl_at, restart_after_s=args.restart_after, twin=args.twin,
                      dbc=args.dbc, fd=args.fd, secoc_key=args.secoc_key, stop=_EARLY_STOP)
    say = (lambda s: print(f"hil run: {s}", file=_sys.stderr, flush=True)) if not args.json else None
    result = run(opts, progress=say)
    if args.json:
        print_json(result)
    else:
        _print_run(result)
    return _run_exit_code(result)


def _print_run(result: dict) -> None:
    print(f"{result['scenario']} / {result['controller']} over {result['bus']} ({result['mode']})")
    if result["metrics"] is not None:
        print(format_metrics(result["metrics"]))
    t = result["timing"]
    print(f"  loop lateness p50/p99/max  {t['loop_lateness_us']['p50']}/{t['loop_lateness_us']['p99']}/"
          f"{t['loop_lateness_us']['max']} us")
    print(f"  round trip p50/p99/max     {t['round_trip_us']['p50']}/{t['round_trip_us']['p99']}/"
          f"{t['round_trip_us']['max']} us")
    load = "n/a (lock-step)" if t["bus_load_pct"] is None else f"{t['bus_load_pct']} %"
    print(f"  deadline misses {t['deadline_misses']}, frames lost {t['frames_lost']}, bus load {load} "
          f"({result['can']['profile']}; worst case of the DBC {result['can']['worst_case_load_pct']} %)")
    if "cycle" in result:
        print("  cycle: " + ", ".join(f"{k} {v}" for k, v in result["cycle"].items()))
    for key, path in result["outputs"].items():
        print(f"  {key}: {path}")
    v = result["verdict"]
    print("  verdict: valid" if v["valid"] else "  verdict: NOT VALID\n" + "\n".join(
        f"    - {r}" for r in v["reasons"]))


def _run_exit_code(result: dict) -> int:
    """130/143 when a signal stopped the run (outputs written all the same), 2 when an output could not be
    written (one line naming the file), 3 when the verdict says not valid (e.g. a daemon died), else 0."""
    from hil.cli.common import EXIT_USAGE

    if result["output_errors"]:
        print(f"hil run: error: {' '.join(result['output_errors'][0].split())}"
              + (f" (+{len(result['output_errors']) - 1} more in result.json)"
                 if len(result["output_errors"]) > 1 else ""), file=sys.stderr)
    if result["interrupted"]:
        print(f"hil run: {result['interrupted']}: stopped both daemons; outputs written "
              f"({', '.join(result['outputs'])})", file=sys.stderr)
        return 130 if result["interrupted"] == "SIGINT" else 143
    if result["output_errors"]:
        return EXIT_USAGE
    for fault in result["run_faults"]:
        print(f"hil run: fault of the run: {fault}", file=sys.stderr)
    return EXIT_OK if result["verdict"]["valid"] else EXIT_INVALID


def _cmd_run_all(args: argparse.Namespace) -> int:
    from hil.app.runall import run_all
    from hil.control import controller_names
    from hil.errors import ConfigError

    known = controller_names()
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()] if args.controllers else known
    bad = [c for c in controllers if c not in known]
    if bad or not controllers:
        raise ConfigError(f"--controllers: unknown {bad} (known: {', '.join(known)})")
    check_out_dir(Path(args.out))
    report = run_all(Path(args.out), controllers=controllers, bus=args.bus, lockstep=args.lockstep,
                     rt=args.rt, offline_report=not args.no_offline,
                     progress=lambda s: print(f"hil run-all: {s}", file=sys.stderr, flush=True))
    print(f"report: {report}")
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    from hil.app.report import write_report

    check_out_dir(Path(args.out))
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()] if args.controllers else None
    path = write_report(Path(args.out), progress=not args.quiet, controllers=controllers,
                        gains_file=Path(args.gains_file) if args.gains_file else None,
                        vehicle=[] if args.no_vehicle else None, full_cycles=not args.cycle_excerpts)
    print(f"report: {path}")
    return EXIT_OK


def _add_run_parser(sub: argparse._SubParsersAction) -> None:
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
    add_dbc_args(p, secoc=True)
    p.add_argument("--no-rt", dest="rt", action="store_false", default=True,
                   help="skip the daemons' real-time set-up")
    p.add_argument("--out", metavar="DIR", default="out/run",
                   help="output directory: run.rrd, bus.log, signals.npz, result.json (default: out/run)")
    p.add_argument("--no-rrd", action="store_true", help="do not record to Rerun")
    p.add_argument("--rerun-connect", metavar="ADDR", default=None, help="stream live to a Rerun viewer")
    p.add_argument("--json", action="store_true", help="print one JSON object: metrics and timing")
    p.add_argument("--no-twin", dest="twin", action="store_false", default=True,
                   help="do not run hil sim of the same scenario to check the result against (verdict)")
    p.add_argument("--kill-ctrl-at", type=number(ge=0, le=3600), default=None, metavar="S",
                   help="drill: SIGKILL hil-ctrl S seconds after the scenario started")
    p.add_argument("--restart-after", type=number(ge=0, le=3600), default=None, metavar="S",
                   help="drill: start a new hil-ctrl S seconds after killing it")
    p.set_defaults(func=_cmd_run)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="hil", description="hil-ev: software HIL rig for an EV PMSM traction drive.")
    add_plugin_arg(parser)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("sim", help="run a scenario in-process, lock-step, no bus",
                       description="Run a scenario in-process in lock-step (same plant, controller and "
                                   "frame quantisation as the daemons, no sockets) and print its metrics.")
    p.add_argument("scenario", help="scenario name (config/scenarios/NAME.yaml) or path to a YAML file")
    add_controller_args(p)
    add_plant_args(p)
    add_dbc_args(p, secoc=True)
    p.add_argument("--out", metavar="DIR", help="write DIR/signals.npz")
    p.add_argument("--json", action="store_true", help="print one JSON object with the metrics")
    p.set_defaults(func=_cmd_sim)

    _add_run_parser(sub)

    p = sub.add_parser("run-all", help="the main job: every paper scenario x controller over the bus + report",
                       description="Run every paper scenario with every controller as a full HIL run over "
                                   "the best available bus, next to hil sim, and write OUT/report.md plus the "
                                   "offline comparison report (OUT/offline/report.md).")
    p.add_argument("--out", metavar="DIR", default="out/run", help="output directory (default: out/run)")
    p.add_argument("--controllers", default=None, metavar="LIST",
                   help="comma-separated controllers (default: every registered one)")
    add_plugin_arg(p)
    p.add_argument("--bus", default="auto", metavar="auto|SPEC", help="as for hil run (default: auto)")
    p.add_argument("--lockstep", action="store_true", help="lock-step instead of real time")
    p.add_argument("--no-rt", dest="rt", action="store_false", default=True, help="skip the real-time set-up")
    p.add_argument("--no-offline", action="store_true", help="skip the offline comparison report")
    p.set_defaults(func=_cmd_run_all)

    p = sub.add_parser("report", help="every paper scenario x every controller, both gain sets -> report.md",
                       description="Run every paper scenario with every controller in both gain sets "
                                   "(paper-style and fair), and every vehicle scenario and drive cycle with "
                                   "every controller (fair gains), and write report.md with Table 2, the "
                                   "vehicle section and figures.")
    p.add_argument("--out", metavar="DIR", default="out/report", help="output directory (default: out/report)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--controllers", default=None, metavar="LIST",
                   help="comma-separated controllers (default: every registered one)")
    p.add_argument("--gains-file", default=None, metavar="FILE",
                   help="gain sets YAML with the sets 'paper' and 'fair' (default: config/controllers.yaml)")
    p.add_argument("--cycle-excerpts", action="store_true",
                   help="vehicle section: one demanding excerpt of each drive cycle instead of the whole cycles "
                        "(hil.cycles.DEMANDING_EXCERPTS; for the node path, where whole cycles take minutes)")
    p.add_argument("--no-vehicle", action="store_true",
                   help="skip the vehicle section (vehicle-* scenarios and drive cycles)")
    add_plugin_arg(p)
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


def _parser() -> argparse.ArgumentParser:
    """One parser per process and set of registered controllers (building it costs ~1 ms, a third of a
    compiled `hil sim` run; a plugin loaded later registers more choices, hence the key)."""
    from hil.control import controller_names

    return _parser_for(controller_names())


@functools.lru_cache(maxsize=4)
def _parser_for(_controllers: tuple[str, ...]) -> argparse.ArgumentParser:
    return build_parser()


def _fault_main(rest: list[str]) -> int:
    from hil.cli.fault import main as fault_main

    return fault_main(rest)


#: ``hil run`` notes SIGINT/SIGTERM from its first moment on (see hil.app.runner.run)
_EARLY_STOP = None


def main(argv: Sequence[str] | None = None) -> int:
    global _EARLY_STOP
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["fault"]:  # its own parser, options and all
        return _fault_main(args[1:])
    if args[:1] == ["run"] and argv is None:
        from hil.app.lifecycle import StopSignals

        with StopSignals() as _EARLY_STOP:
            return run_main(lambda a: a.func(a), build_parser, args, prog="hil")
    return run_main(lambda a: a.func(a), _parser, args, prog="hil")


if __name__ == "__main__":
    sys.exit(main())
