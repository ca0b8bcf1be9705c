"""`hil replay` (timed replay onto a bus, or an offline controller re-run) and `hil view`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hil.cli.common import EXIT_FAIL, EXIT_INTERRUPTED, EXIT_OK, add_dbc_args, number, print_json

REPLAY_EPILOG = """\
examples:
  hil replay out/run/bus.log --bus vcan0 --sender PLANT,VCU     the plant's side, to drive a live hil-ctrl
  hil replay bus.log --bus virtual:x --speed 2 --only 0x60,0x100 two IDs at twice the speed
  hil replay bus.log --bus vcan0 --loop                          forever, until Ctrl-C
  hil replay bus.log --rerun-controller smc-smdo                 offline: same commands as logged? (exit 0/1)

Timed replay sends in file order at the logged spacing (divided by --speed), from absolute deadlines;
after a stall the schedule slips instead of bursting (frames more than one cycle late are counted).
The plant's side is PLANT and VCU: hil-plant also plays the VCU (VCU_SpeedRequest).
"""


#: SCHED_FIFO priority of `hil replay --rt`: below the daemons' (50), so the device under test goes first
RT_PRIORITY = 40


def add_replay_parser(sub: Any) -> argparse.ArgumentParser:
    from hil.cli.common import add_plant_args, add_plugin_arg

    p = sub.add_parser(
        "replay", help="put a CAN log back on a bus with its timing, or re-run a controller against it",
        description="Replay a CAN log (.log candump, .asc, .blf, .csv): either onto a bus with the original "
                    "timing, like canplayer (--bus), or offline into a fresh controller, comparing each of its "
                    "MCU_CurrentCmd frames with the logged one (--rerun-controller; exit 1 on a difference).",
        epilog=REPLAY_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="LOG", help="CAN log file")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--bus", metavar="SPEC", help="replay onto this bus (vcan0, virtual:NAME, "
                                                    "udp_multicast:GROUP inside a private netns, ...)")
    mode.add_argument("--rerun-controller", metavar="NAME",
                      help="offline regression: feed the log into a fresh controller NAME and compare commands")
    timed = p.add_argument_group("timed replay (--bus)")
    timed.add_argument("--speed", type=number(gt=0), default=1.0, metavar="F",
                       help="time scale: the logged spacing is divided by F (default 1)")
    timed.add_argument("--loop", action="store_true", help="repeat the log (forever unless --count)")
    timed.add_argument("--count", type=number(ge=1, integer=True), default=None, metavar="N",
                       help="number of passes (default 1; with --loop and no --count: until SIGINT)")
    timed.add_argument("--rt", action="store_true",
                       help="real-time set-up for the sender (SCHED_FIFO 40, below the daemons' 50; mlockall; "
                            "1 ns timer slack; gc frozen): on a loaded host p99 timing error ~0.1-0.2 ms "
                            "instead of several ms")
    which = timed.add_mutually_exclusive_group()
    which.add_argument("--only", metavar="IDS",
                       help="only these IDs, comma-separated: 0x60,0x100 (or message names: INV_Feedback)")
    which.add_argument("--sender", metavar="NODES",
                       help="only frames the DBC says these nodes send, comma-separated (the plant's side: "
                            "PLANT,VCU)")
    add_dbc_args(p)
    rerun = p.add_argument_group("controller re-run (--rerun-controller)")
    rerun.add_argument("--gains", default=None, metavar="SET",
                       help="gain set from config/controllers.yaml (default: the file's default)")
    rerun.add_argument("--gains-file", default=None, metavar="FILE",
                       help="gain sets YAML (default: config/controllers.yaml)")
    add_plant_args(rerun)
    add_plugin_arg(rerun)
    p.add_argument("--json", action="store_true", help="print one JSON object with the result")
    p.set_defaults(func=cmd_replay)
    return p


def add_view_parser(sub: Any) -> argparse.ArgumentParser:
    p = sub.add_parser("view", help="open a run's Rerun recording in the viewer",
                       description="Open DIR/run.rrd (a `hil run` output directory) or an .rrd file in the "
                                   "Rerun viewer; without a display, print how to open it.")
    p.add_argument("path", metavar="DIR|FILE", help="run directory (holding run.rrd) or .rrd file")
    p.set_defaults(func=cmd_view)
    return p


def _say(text: str) -> None:
    print(f"hil replay: {text}", file=sys.stderr, flush=True)


def cmd_replay(args: argparse.Namespace) -> int:
    from hil.errors import ConfigError

    timed_opts = [name for name, given in (("--speed", args.speed != 1.0), ("--loop", args.loop),
                                           ("--count", args.count is not None), ("--only", args.only),
                                           ("--sender", args.sender)) if given]
    if args.rerun_controller is not None:
        if timed_opts:
            raise ConfigError(f"{', '.join(timed_opts)}: only for a timed replay (--bus), not with "
                              f"--rerun-controller")
        return _rerun(args)
    ctrl_opts = [name for name, given in (("--gains", args.gains), ("--gains-file", args.gains_file),
                                          ("--config", args.config)) if given]
    if ctrl_opts:
        raise ConfigError(f"{', '.join(ctrl_opts)}: only with --rerun-controller")
    return _timed(args)


def _codec(args: argparse.Namespace) -> Any:
    from hil.canbus.codec import Codec, dbc_path

    return Codec(dbc_path(args.dbc, args.fd))


def _timed(args: argparse.Namespace) -> int:
    from hil.canbus.bus import open_bus
    from hil.errors import ConfigError
    from hil.app.replay import Replayer, load_frames, parse_ids, select_frames, sender_ids, stop_signals

    passes = args.count if args.count is not None else (None if args.loop else 1)
    frames = load_frames(args.log)
    ids = None
    what = "all frames"
    if args.only or args.sender:
        codec = _codec(args)
        if args.only:
            ids = parse_ids(args.only, codec)
            what = f"IDs {', '.join(f'0x{i:X}' for i in sorted(ids))}"
        else:
            ids = sender_ids(args.sender, codec)
            what = f"sent by {args.sender}"
            nodes = {n.strip() for n in args.sender.split(",")}
            if "PLANT" in nodes and "VCU" not in nodes:
                _say("note: VCU_SpeedRequest (DBC sender VCU) is not replayed, although hil-plant sends it; "
                     "use --sender PLANT,VCU for the plant's whole side")
    chosen = select_frames(frames, ids)
    if not chosen:
        raise ConfigError(f"{args.log}: no frame matches ({what}); {len(frames)} frames in the log")
    bus = open_bus(args.bus, fd=any(m.is_fd for m in chosen))  # CAN FD frames need an FD bus
    try:
        replayer = Replayer(chosen, bus, speed=args.speed, passes=passes)
    except BaseException:
        bus.shutdown()
        raise
    times = "until SIGINT" if passes is None else f"{passes} pass{'es' if passes != 1 else ''}"
    if not args.json:
        _say(f"{args.log} -> {args.bus}: {len(chosen)} of {len(frames)} frames ({what}), "
             f"{replayer.span_s:.3f} s per pass at speed {args.speed:g}, {times}")
    rt_report = None
    undo = None
    try:
        if args.rt:
            from hil.realtime.rt import RtOptions, apply_rt

            undo = _sched_state()
            rt_report = apply_rt(RtOptions(fifo_priority=RT_PRIORITY, cpu=None, keep_awake="none"))
            if not args.json:
                _say(rt_report.summary())
        with stop_signals():
            stats = replayer.run()
    finally:
        if rt_report is not None:
            rt_report.release()
        if undo is not None:
            undo()
        replayer.bus.shutdown()
    if args.json:
        print_json({"log": str(args.log), "bus": args.bus, "selected": len(chosen), **stats.to_dict()})
    else:
        print(f"hil replay: {stats.summary()}")
    if stats.stopped_by and passes is not None:
        return EXIT_INTERRUPTED
    return EXIT_OK


def _sched_state() -> Any:
    """What `--rt` changes that RtReport.release() leaves (policy, affinity, memory lock): a function that
    puts it back, so that an in-process caller (tests) is not left SCHED_FIFO."""
    import ctypes
    import os

    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    cpus = os.sched_getaffinity(0)

    def undo() -> None:
        try:
            os.sched_setscheduler(0, policy, param)
            os.sched_setaffinity(0, cpus)
        except OSError:
            pass
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).munlockall()
        except OSError:
            pass

    return undo


def _rerun(args: argparse.Namespace) -> int:
    from hil.app.replay import load_frames, rerun_controller
    from hil.config import gain_set, load_plant_config
    from hil.control import has_observer, make_controller, nominal_model

    name = args.rerun_controller
    has_observer(name)  # an unknown name fails here, listing the known ones
    cfg = load_plant_config(Path(args.config) if args.config else None)
    gains_name, gains = gain_set(args.gains, Path(args.gains_file) if args.gains_file else None)
    codec = _codec(args)
    frames = load_frames(args.log)
    controller = make_controller(name, gains, nominal_model(cfg))
    res = rerun_controller(args.log, controller, codec=codec, cycle_s=1.0 / cfg.simulation.cycle_hz,
                           frames=frames)
    res.controller = f"{name} (gains {gains_name})"
    if args.json:
        out = {k: v for k, v in vars(res).items() if k != "first"}
        out["ok"] = res.ok
        out["first_divergence"] = res.first.text() if res.first else None
        print_json(out)
    else:
        print(f"hil replay: {args.log}: {res.summary()}")
        if res.first is not None:
            print(f"hil replay: {res.first.text()}")
    return EXIT_OK if res.ok else EXIT_FAIL


def cmd_view(args: argparse.Namespace) -> int:
    from hil.record.telemetry import view

    p = Path(args.path)
    target = p / "run.rrd" if p.is_dir() else p
    check_recording(target)
    print(view(target))
    return EXIT_OK


def check_recording(path: Path) -> None:
    """Refuse (one line) anything but a whole Rerun recording: missing, not ``.rrd``, another format's
    bytes, or truncated/corrupt (``rerun rrd verify`` fails, e.g. no footer)."""
    from hil.errors import RecordingError
    from hil.record.telemetry import verify_recording

    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such recording") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror}") from None
    if path.suffix != ".rrd":
        raise RecordingError(f"{path}: not a Rerun recording (expected a .rrd file)")
    if head != b"RRF2":
        raise RecordingError(f"{path}: not a Rerun recording (no RRF2 header: {head!r})")
    ok, _why = verify_recording(path)
    if not ok:
        raise RecordingError(f"{path}: truncated or corrupt Rerun recording (`rerun rrd verify` fails)")
