"""The command-line options both daemons share, and what they become (outputs, real-time set-up)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hil.cli.common import OneLineParser, add_dbc_args, add_plant_args
from hil.daemon.common import DaemonOutputs, RtChoice


def daemon_parser(prog: str, description: str, *, fifo_priority: int = 50) -> OneLineParser:
    """A daemon's parser with the options both daemons share (bus, outputs, RT set-up, plant config)."""
    p = OneLineParser(prog=prog, description=description)
    add_common_daemon_args(p, fifo_priority=fifo_priority)
    add_plant_args(p)
    return p


def add_common_daemon_args(p: Any, *, fifo_priority: int = 50) -> None:
    p.add_argument("--bus", required=True, metavar="SPEC",
                   help="CAN bus: vcan0 (socketcan), socketcan:can0, udp_multicast:239.74.163.2 (inside a "
                        "private netns), virtual:NAME, pcan:PCAN_USBBUS1, ... ('' = python-can's own config)")
    add_dbc_args(p, secoc=True)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--realtime", dest="lockstep", action="store_false", default=False,
                      help="run on the wall clock, 1 kHz absolute deadlines (default)")
    mode.add_argument("--lockstep", dest="lockstep", action="store_true",
                      help="deterministic: the plant advances cycle k only once command k has arrived")
    p.add_argument("--no-rt", dest="rt", action="store_false", default=True,
                   help="skip the real-time set-up (SCHED_FIFO, affinity, mlockall, keep-awake)")
    p.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="CPU to pin the loop to (default: the highest allowed CPU; both daemons share it)")
    p.add_argument("--fifo-priority", type=int, default=fifo_priority, metavar="N",
                   help=f"SCHED_FIFO priority of the loop (default: {fifo_priority}; hil-ctrl sits one above "
                        "hil-plant so that its answer preempts the plant's remaining cycle work on a shared CPU)")
    p.add_argument("--keep-awake", choices=("idle-spinner", "none"), default="idle-spinner",
                   help="keep the vCPU out of idle between cycles with a SCHED_IDLE spinner (default) or not")
    p.add_argument("--no-mlock", dest="mlock", action="store_false", default=True,
                   help="do not lock the process's memory (mlockall)")
    p.add_argument("--dma-latency", action="store_true",
                   help="hold /dev/cpu_dma_latency at 0 while running")
    p.add_argument("--rrd", metavar="FILE", type=Path, default=None, help="record to this Rerun .rrd file")
    p.add_argument("--rerun-connect", metavar="ADDR", default=None,
                   help="also stream live to a Rerun viewer at ADDR (host:port, or 'serve[:PORT]' to serve "
                        "on 127.0.0.1)")
    p.add_argument("--recording-id", metavar="ID", default=None,
                   help="Rerun recording id shared by both daemons of a run (default: a new one)")
    p.add_argument("--can-log", metavar="FILE", type=Path, default=None,
                   help="log the bus traffic this daemon sees (.log candump, .asc, .blf, .csv, .mf4)")
    p.add_argument("--signals", metavar="FILE", type=Path, default=None,
                   help="write this daemon's per-cycle record (.npz) on exit")
    p.add_argument("--stats", metavar="FILE", type=Path, default=None,
                   help="write timing and health statistics (.json) on exit")
    p.add_argument("--quiet", "-q", action="store_true", help="only errors on stderr")


def outputs_from_args(args: Any) -> DaemonOutputs:
    return DaemonOutputs(rrd=args.rrd, rerun_connect=args.rerun_connect, recording_id=args.recording_id,
                         can_log=args.can_log, signals=args.signals, stats=args.stats)


def rt_from_args(args: Any) -> RtChoice:
    return RtChoice(enabled=args.rt, cpu=args.cpu, keep_awake=args.keep_awake, dma_latency=args.dma_latency,
                    mlock=args.mlock, fifo_priority=args.fifo_priority)
