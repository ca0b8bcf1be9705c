"""`hil-plant --bus SPEC`: the plant daemon (inverter, current loop, motor, shaft, load, rest-of-bus VCU)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from hil.canbus.codec import dbc_path
from hil.cli.common import add_plugin_arg, check_outputs, daemon_main, number, run_daemon
from hil.daemon.args import daemon_parser, outputs_from_args, rt_from_args
from hil.daemon.common import Say


def build_parser() -> argparse.ArgumentParser:
    p = daemon_parser(
        "hil-plant",
        "Emulate the power world of an EV traction drive on a CAN bus: the inverter with its 10 kHz current "
        "loop, the PMSM, the shaft and the load (test bench or vehicle), plus the VCU's speed request. Runs "
        "one scenario, then exits. Waits for hil-ctrl on the bus first.")
    add_plugin_arg(p)
    p.add_argument("--scenario", default="paper-load-step", metavar="NAME",
                   help="scenario name or YAML path (default: paper-load-step)")
    p.add_argument("--cmd-timeout-ms", type=number(gt=0, le=60_000), default=5.0, metavar="MS",
                   help="no valid command for this long -> safe state (default: 5 ms = 5 cycles)")
    p.add_argument("--resync-frames", type=number(ge=1, le=1_000_000, integer=True), default=3, metavar="N",
                   help="valid commands needed to leave the safe state (default: 3)")
    p.add_argument("--wait-peer", type=number(ge=0, le=3600), default=15.0, metavar="S",
                   help="how long to wait for the controller's first frame before the scenario starts "
                        "(default: 15 s; 0: start at once, alone if no controller is there)")
    p.add_argument("--started-file", metavar="FILE", type=Path, default=None,
                   help="write the wall time to FILE when the scenario clock starts (drills, scripts)")
    return p


def _body(args: argparse.Namespace) -> int:
    from hil.config import load_plant_config, load_scenario
    from hil.daemon.plant import PlantDaemon, PlantSettings
    from hil.errors import ConfigError

    if args.cmd_timeout_ms <= 0 or args.resync_frames < 1:
        raise ConfigError("--cmd-timeout-ms must be > 0 and --resync-frames >= 1")
    cfg = load_plant_config(Path(args.config) if args.config else None)
    scenario = load_scenario(args.scenario)
    check_outputs(args, ("rrd", "can_log", "signals", "stats", "started_file"))
    settings = PlantSettings(bus=args.bus, lockstep=args.lockstep, cmd_timeout_s=args.cmd_timeout_ms / 1e3,
                             resync_frames=args.resync_frames, wait_peer_s=args.wait_peer, dbc=str(dbc_path(args.dbc, args.fd, args.secoc_key is not None)),
                             secoc_key=args.secoc_key,
                             started_file=args.started_file, rt=rt_from_args(args),
                             outputs=outputs_from_args(args))
    return run_daemon(PlantDaemon(cfg, scenario, settings, Say("hil-plant", args.quiet)), "hil-plant")


def main(argv: Sequence[str] | None = None) -> int:
    return daemon_main(_body, build_parser, argv)


if __name__ == "__main__":
    sys.exit(main())
