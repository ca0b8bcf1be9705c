#!/usr/bin/env python3
"""Where a daemon's real-time cycle spends its CPU: one node in this process, instrumented, the other as usual.

Usage::

    python tools/profile_rt.py [--node plant|ctrl] [--seconds 20] [--mode sections|cprofile]
                               [--controller smc-smdo] [--no-rrd] [--no-can-log] [--top 30]

The run is a ``hil run`` in real time (the full RT set-up, recording and CAN log on unless switched off) of
``tools/bench_rt.py``'s stretched load-step scenario, on ``--bus auto`` (udp_multicast in a private network
namespace here). The profiled node (``--node``, default the plant) runs in this process with the very
command line ``hil run`` gives it; its peer is the usual daemon process.

- ``--mode sections`` (default) wraps the methods of the real-time path (table below) and prints, for each,
  the calls per cycle and its CPU time (``time.thread_time_ns``: this thread only, without the peer's
  preemption) per cycle and per call (p50/p99), measured only while the real-time loop runs. Sections nest
  (``encode`` is inside ``tick``); each wrapper costs about ``wrapper_ns`` (printed), which every enclosing
  section also carries.
- ``--mode cprofile``: cProfile of the real-time loop, the ``--top`` functions by own time, as µs per cycle.

The loop's own compute figures (wake -> done, wall and CPU, p50/p99) are printed from the node's stats.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from bench_rt import write_scenario  # noqa: E402

#: (module, class, method, label) of the real-time path of each node, outermost first
SECTIONS: dict[str, tuple[tuple[str, str, str, str], ...]] = {
    "plant": (
        ("hil.daemon.plant", "PlantDaemon", "_drain", "drain (pre-tick receive)"),
        ("hil.daemon.plant", "PlantDaemon", "_cycle", "cycle (tick .. record)"),
        ("hil.daemon.plant", "PlantDaemon", "_handle", "handle one frame"),
        ("hil.node.plant", "PlantNode", "on_frame", "  node.on_frame"),
        ("hil.canbus.codec", "Codec", "decode", "    codec.decode"),
        ("hil.node.intrusion", "IntrusionMonitor", "on_checked", "    intrusion.on_checked"),
        ("hil.canbus.e2e", "E2EChecker", "check", "    e2e check"),
        ("hil.node.plant", "PlantNode", "tick", "node.tick"),
        ("hil.node.plant", "PlantNode", "_payload", "  payload"),
        ("hil.node.tx", "TxPath", "frame", "  tx.frame"),
        ("hil.canbus.codec", "Codec", "clamp", "    codec.clamp"),
        ("hil.canbus.codec", "Encoder", "encode", "    encoder.encode"),
        ("hil.daemon.base", "DaemonBase", "send_frames", "send_frames"),
        ("hil.canbus.bus", "FilteredBus", "send", "  bus.send"),
        ("hil.record.canlog.writer", "CanLogWriter", "write", "canlog.write (tx and rx)"),
        ("hil.canbus.bus", "FilteredBus", "recv", "bus.recv (CPU; wall includes waiting)"),
        ("hil.node.plant", "PlantNode", "advance", "node.advance"),
        ("hil.plant.system", "Plant", "step_cycle", "  kernel step_cycle"),
        ("hil.record.spool", "RowSpool", "put", "  spool.put"),
        ("hil.daemon.plant", "PlantDaemon", "_record", "_record"),
        ("hil.record.recorder_proc", "RecorderProcess", "log", "  recorder.log"),
        ("hil.daemon.base", "DaemonBase", "forward_events", "forward_events"),
        ("hil.node.plant", "PlantNode", "skip", "node.skip"),
        ("hil.realtime.stats", "LatencyStats", "add", "LatencyStats.add"),
    ),
    "ctrl": (
        ("hil.daemon.ctrl", "CtrlDaemon", "_handle", "handle one frame"),
        ("hil.node.ctrl", "CtrlNode", "on_frame", "  node.on_frame"),
        ("hil.canbus.codec", "Codec", "decode", "    codec.decode"),
        ("hil.canbus.e2e", "E2EChecker", "check", "    e2e check"),
        ("hil.canbus.codec", "Codec", "clamp", "    codec.clamp"),
        ("hil.canbus.codec", "Encoder", "encode", "    encoder.encode"),
        ("hil.daemon.ctrl", "CtrlDaemon", "_tick", "tick"),
        ("hil.daemon.base", "DaemonBase", "send_frames", "send_frames"),
        ("hil.canbus.bus", "FilteredBus", "send", "  bus.send"),
        ("hil.record.canlog.writer", "CanLogWriter", "write", "canlog.write"),
        ("hil.canbus.bus", "FilteredBus", "recv", "bus.recv (CPU; wall includes waiting)"),
        ("hil.record.recorder_proc", "RecorderProcess", "log", "recorder.log"),
        ("hil.realtime.stats", "LatencyStats", "add", "LatencyStats.add"),
    ),
}
DAEMON = {"plant": ("hil.daemon.plant", "PlantDaemon"), "ctrl": ("hil.daemon.ctrl", "CtrlDaemon")}
CLI = {"plant": "hil.cli.plant", "ctrl": "hil.cli.ctrl"}


class Probe:
    """Per-call CPU and wall times of wrapped methods, kept only while ``active``."""

    def __init__(self) -> None:
        self.active = False
        self.cpu: dict[str, list[int]] = {}
        self.wall: dict[str, list[int]] = {}
        self.cycle_by_phase: dict[int, list[int]] = {}
        self._undo: list[Callable[[], None]] = []

    def wrap(self, owner: Any, name: str, label: str) -> None:
        orig = owner.__dict__[name]
        cpu, wall = self.cpu.setdefault(label, []), self.wall.setdefault(label, [])
        by_phase = self.cycle_by_phase if name == "_cycle" else None  # _cycle(self, k, t): CPU by k mod 10
        probe, tt, pc = self, time.thread_time_ns, time.perf_counter_ns

        def timed(*args: Any, **kwargs: Any) -> Any:
            if not probe.active:
                return orig(*args, **kwargs)
            c0, w0 = tt(), pc()
            try:
                return orig(*args, **kwargs)
            finally:
                cpu.append(tt() - c0)
                wall.append(pc() - w0)
                if by_phase is not None:
                    by_phase.setdefault(args[1] % 10, []).append(cpu[-1])

        timed.__wrapped__ = orig  # type: ignore[attr-defined]
        setattr(owner, name, timed)
        self._undo.append(lambda: setattr(owner, name, orig))

    def unwrap(self) -> None:
        for undo in reversed(self._undo):
            undo()
        self._undo.clear()


def wrapper_cost_ns(n: int = 20000) -> float:
    """The median CPU cost of one wrapped call to a no-op, in ns (what each section's figure carries)."""
    class Dummy:
        def noop(self) -> None:
            return None

    probe = Probe()
    probe.wrap(Dummy, "noop", "noop")
    probe.active = True
    d = Dummy()
    t0 = time.thread_time_ns()
    for _ in range(n):
        d.noop()
    total = time.thread_time_ns() - t0
    probe.active = False
    return total / n - 0.0


def _thread_user_sys_s() -> tuple[float, float]:
    """(user, system) CPU seconds of the calling thread (/proc/thread-self/stat)."""
    with open("/proc/thread-self/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    tick = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tick, int(fields[12]) / tick


LOOP_CPU: dict[str, float] = {}


def _during_loop(cls: Any, on: Callable[[], None], off: Callable[[], None]) -> Callable[[], None]:
    """Make ``cls._run_realtime`` call ``on()`` before and ``off()`` after itself (and note the loop thread's
    user and system CPU time over it); returns the undo."""
    orig = cls.__dict__["_run_realtime"]

    def run(self: Any) -> None:
        u0, s0 = _thread_user_sys_s()
        on()
        try:
            orig(self)
        finally:
            off()
            u1, s1 = _thread_user_sys_s()
            LOOP_CPU.update(user=u1 - u0, sys=s1 - s0)

    cls._run_realtime = run
    return lambda: setattr(cls, "_run_realtime", orig)


def _pct(values: list[int], q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=np.float64), q)) / 1e3 if values else float("nan")


def report_sections(probe: Probe, cycles: int, wrap_ns: float) -> list[str]:
    lines = [f"per cycle over {cycles} cycles; wrapper_ns {wrap_ns:.0f} (carried once per nested call)", "",
             "| section | calls/cycle | CPU µs/cycle | CPU µs/call p50/p99 | wall µs/call p50/p99 |",
             "|---|---|---|---|---|"]
    for label, cpu in probe.cpu.items():
        if not cpu:
            continue
        wall = probe.wall[label]
        lines.append(f"| {label} | {len(cpu) / cycles:.2f} | {sum(cpu) / cycles / 1e3:.1f} | "
                     f"{_pct(cpu, 50):.1f}/{_pct(cpu, 99):.1f} | {_pct(wall, 50):.1f}/{_pct(wall, 99):.1f} |")
    if probe.cycle_by_phase:
        lines += ["", "| cycle k mod 10 | cycles | cycle CPU µs p50/p99 |", "|---|---|---|"]
        for phase, vals in sorted(probe.cycle_by_phase.items()):
            lines.append(f"| {phase} | {len(vals)} | {_pct(vals, 50):.1f}/{_pct(vals, 99):.1f} |")
    return lines


def report_cprofile(prof: cProfile.Profile, cycles: int, top: int) -> list[str]:
    st = pstats.Stats(prof)
    rows = sorted(st.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:top]  # type: ignore[attr-defined]
    lines = [f"cProfile of the real-time loop, {cycles} cycles (cProfile's own cost inflates every figure)", "",
             "| function | calls/cycle | own µs/cycle | cumulative µs/cycle |", "|---|---|---|---|"]
    for (path, line, fn), (_cc, nc, tt, ct, _callers) in rows:
        where = f"{Path(path).name}:{line}" if line else path
        lines.append(f"| {fn} ({where}) | {nc / cycles:.2f} | {tt / cycles * 1e6:.1f} | {ct / cycles * 1e6:.1f} |")
    return lines


def _stop_when_done(proc: Any, limit_s: float) -> None:
    try:
        proc.wait(limit_s)
    finally:
        os.kill(os.getpid(), signal.SIGTERM)


def _daemon_stats(path: Path) -> dict[str, Any]:
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def run(args: argparse.Namespace, out: Path) -> list[str]:
    import importlib

    from hil.app import runner
    from hil.canbus.codec import dbc_path
    from hil.config import load_scenario

    bus = runner.choose_bus("auto")
    scen = write_scenario(out / "scenario.yaml", args.seconds, 3.0, 40.0)
    opts = runner.RunOptions(scenario=load_scenario(scen), scenario_arg=str(scen), controller=args.controller,
                             bus=bus, out=out, rrd=args.rrd, quiet=True)
    plant_cmd, ctrl_cmd = runner._commands(opts, bus, out, "profile-rt", dbc_path(None, None))
    if not args.can_log:
        i = plant_cmd.index("--can-log")
        del plant_cmd[i:i + 2]
    mine, peer = (plant_cmd, ctrl_cmd) if args.node == "plant" else (ctrl_cmd, plant_cmd)
    module, cls_name = DAEMON[args.node]
    cls = getattr(importlib.import_module(module), cls_name)
    probe, prof = Probe(), cProfile.Profile()
    if args.mode == "sections":
        for mod, owner, name, label in SECTIONS[args.node]:
            probe.wrap(getattr(importlib.import_module(mod), owner), name, label)

        def on() -> None:
            probe.active = True

        def off() -> None:
            probe.active = False
    else:
        on, off = prof.enable, prof.disable
    undo = _during_loop(cls, on, off)
    peer_proc = runner._start(peer, out / f"{'ctrl' if args.node == 'plant' else 'plant'}.stderr.txt")
    if args.node == "ctrl":  # as `hil run` does: the controller is stopped (SIGTERM) when the plant is done
        threading.Thread(target=_stop_when_done, args=(peer_proc, args.seconds + 120), daemon=True).start()
    try:
        rc = importlib.import_module(CLI[args.node]).main(mine[3:])  # [python, -m, module, args...]
    finally:
        undo()
        probe.unwrap()
        if args.node == "plant":
            runner._stop(peer_proc)
        else:
            peer_proc.wait(60)
            peer_proc._hil_err.close()  # type: ignore[attr-defined]
    stats = _daemon_stats(out / f"{args.node}.json")
    cycles = int(stats.get("cycles") or stats.get("feedback_frames") or 1)
    comp, cpu = stats.get("compute_us") or {}, stats.get("compute_cpu_us") or {}
    head = [f"profile_rt: {args.node} in-process ({args.mode}), {args.seconds:g} s, exit {rc}, "
            f"recording {'on' if args.rrd else 'off'}, CAN log {'on' if args.can_log else 'off'}, "
            f"load {' '.join(f'{x:.2f}' for x in os.getloadavg())}",
            f"loop compute wall p50/p99 {comp.get('p50', float('nan')):.0f}/{comp.get('p99', float('nan')):.0f} µs"
            + (f", CPU p50/p99 {cpu.get('p50', float('nan')):.0f}/{cpu.get('p99', float('nan')):.0f} µs"
               if cpu else "")
            + f", deadline misses {stats.get('deadline_misses', '-')}, stale cycles "
              f"{stats.get('stale_command_cycles', '-')}",
            f"loop thread CPU per cycle (whole loop, waits included): user {LOOP_CPU.get('user', 0) / cycles * 1e6:.0f} µs, "
            f"system {LOOP_CPU.get('sys', 0) / cycles * 1e6:.0f} µs", ""]
    body = report_sections(probe, cycles, wrapper_cost_ns()) if args.mode == "sections" \
        else report_cprofile(prof, cycles, args.top)
    return head + body


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--node", choices=tuple(DAEMON), default="plant")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--mode", choices=("sections", "cprofile"), default="sections")
    ap.add_argument("--controller", default="smc-smdo")
    ap.add_argument("--rrd", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--can-log", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the run's outputs in DIR")
    args = ap.parse_args(argv)
    if not 0 < args.seconds <= 3600:
        ap.error("--seconds must be in (0, 3600]")
    out = args.keep or Path(tempfile.mkdtemp(prefix="profile_rt-"))
    out.mkdir(parents=True, exist_ok=True)
    try:
        lines = run(args, out)
    finally:
        if args.keep is None:
            shutil.rmtree(out, ignore_errors=True)
    buf = io.StringIO()
    print("\n".join(lines), file=buf)
    sys.stdout.write(buf.getvalue())
    return 0


if __name__ == "__main__":
    sys.exit(main())
