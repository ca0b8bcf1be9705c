"""`hil-ctrl --bus SPEC --controller NAME`: the speed-controller daemon (the device under test)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from hil.canbus.codec import dbc_path
from hil.cli.common import add_controller_args, check_outputs, daemon_main, number, run_daemon
from hil.daemon.args import daemon_parser, outputs_from_args, rt_from_args
from hil.daemon.common import Say


def build_parser() -> argparse.ArgumentParser:
    p = daemon_parser(
        "hil-ctrl",
        "The motor control unit's speed loop on a CAN bus: answers every INV_Feedback frame with an "
        "MCU_CurrentCmd, publishes its status and timing. Runs until SIGINT/SIGTERM (or --duration).",
        fifo_priority=51)  # the device under test answers first, like its ISR
    add_controller_args(p)
    p.add_argument("--fb-timeout-ms", type=number(gt=0, le=60_000), default=5.0, metavar="MS",
                   help="no valid feedback for this long -> FAULT, zero command (default: 5 ms)")
    p.add_argument("--duration", type=number(gt=0, le=86_400), default=None, metavar="S", help="exit after S seconds")
    p.add_argument("--scenario", default=None, metavar="NAME",
                   help="apply this scenario's faults that target the controller (node: ctrl)")
    return p


def _body(args: argparse.Namespace) -> int:
    from hil.config import gain_set, load_plant_config, load_scenario
    from hil.control import make_controller, nominal_model
    from hil.daemon.ctrl import CtrlDaemon, CtrlSettings
    from hil.errors import ConfigError

    if args.fb_timeout_ms <= 0:
        raise ConfigError("--fb-timeout-ms must be > 0")
    cfg = load_plant_config(Path(args.config) if args.config else None)
    _, gains = gain_set(args.gains, Path(args.gains_file) if args.gains_file else None)
    scenario = load_scenario(args.scenario) if args.scenario else None
    load = scenario.load if scenario is not None else "bench"
    controller = make_controller(args.controller, gains, nominal_model(cfg, load))
    faults = scenario.faults if scenario is not None else ()
    check_outputs(args)
    settings = CtrlSettings(bus=args.bus, faults=faults, lockstep=args.lockstep, fb_timeout_s=args.fb_timeout_ms / 1e3,
                            duration_s=args.duration, cycle_s=1.0 / cfg.simulation.cycle_hz, dbc=str(dbc_path(args.dbc, args.fd, args.secoc_key is not None)),
                            secoc_key=args.secoc_key,
                            rt=rt_from_args(args), outputs=outputs_from_args(args))
    return run_daemon(CtrlDaemon(controller, settings, Say("hil-ctrl", args.quiet)), "hil-ctrl")


def main(argv: Sequence[str] | None = None) -> int:
    return daemon_main(_body, build_parser, argv)


if __name__ == "__main__":
    sys.exit(main())
