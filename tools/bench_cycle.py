#!/usr/bin/env python3
"""CPU time per 1 ms cycle of hil-plant and hil-ctrl, measured so that a busy machine distorts it little.

Usage::

    python tools/bench_cycle.py [--short 2] [--long 12] [--repeat 3] [--controller smc-smdo] [--fd]
                                [--no-can-log] [--rrd]

Both daemons run as processes in lock-step on the bus (udp_multicast in a private network namespace, vcan0
where it exists), exactly as ``hil run --lockstep`` starts them (the plant with ``--can-log``), once with a
``--short`` and once with a ``--long`` scenario (paper-load-step-like: 3000 rpm, 40 N*m load steps). The
CPU time each daemon process used (user + system, from ``wait4``: its main thread, the CAN-log writer thread,
and nothing of the other processes) is read for both; the difference between the two runs over the
difference in cycles is the CPU per cycle, with the start-up and wind-down (imports, numba cache load,
recorder start, output files) cancelled out. In lock-step nothing spins and nothing waits for a deadline,
so this is the per-cycle work itself: codec, E2E, bus send/receive (python-can, syscalls), logging, stats,
the nodes. CPU time is not counted while a process waits for the CPU, so other load on the machine inflates
it little (cache and SMT sharing still do, by some per cent). The real-time loop does the same work per
cycle, plus its sleep-and-spin to the deadline.

Prints one line per repeat and the median, with ``/proc/loadavg`` beside them. The per-cycle figure of a
real-time ``compute`` (wall time from wake to done) also holds the other daemon's work when it preempts
(hil-ctrl runs at a higher priority on the same CPU and answers the feedback at once).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.app.runner import choose_bus  # noqa: E402
from hil.errors import HilError  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_rt import write_scenario  # noqa: E402

TIMEOUT_S = 600.0


def _cpu_of(proc: subprocess.Popen[bytes]) -> tuple[float, float]:
    """Wait for ``proc`` and return its CPU seconds (user, system)."""
    deadline = time.monotonic() + TIMEOUT_S
    while True:
        pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return ru.ru_utime, ru.ru_stime
        if time.monotonic() > deadline:
            proc.kill()
            raise HilError(f"{proc.args[2]} did not finish within {TIMEOUT_S:g} s")
        time.sleep(0.01)


def run_pair(scenario: Path, out: Path, args: argparse.Namespace) -> tuple[tuple[float, float],
                                                                          tuple[float, float], int]:
    """((plant user, system CPU s), (ctrl ...), cycles) of one lock-step run of ``scenario``."""
    import json

    bus = choose_bus(args.bus)
    common = ["--bus", bus, "--lockstep", "--no-rt", "--quiet"] + (["--fd"] if args.fd else [])
    py = [sys.executable, "-m"]
    ctrl_cmd = py + ["hil.cli.ctrl", *common, "--controller", args.controller, "--stats", str(out / "ctrl.json")]
    plant_cmd = py + ["hil.cli.plant", *common, "--scenario", str(scenario), "--stats",
                               str(out / "plant.json"), "--wait-peer", "600"]
    if args.can_log:
        plant_cmd += ["--can-log", str(out / "bus.log")]
    if args.rrd:
        ctrl_cmd += ["--rrd", str(out / "ctrl.rrd")]
        plant_cmd += ["--rrd", str(out / "plant.rrd")]
    ctrl = subprocess.Popen(ctrl_cmd, stdout=subprocess.DEVNULL, stderr=open(out / "ctrl.err", "wb"))
    plant = subprocess.Popen(plant_cmd, stdout=subprocess.DEVNULL, stderr=open(out / "plant.err", "wb"))
    try:
        plant_cpu = _cpu_of(plant)
    finally:
        if ctrl.poll() is None:
            ctrl.terminate()
    ctrl_cpu = _cpu_of(ctrl)
    if plant.returncode != 0:
        raise HilError(f"hil-plant failed: {(out / 'plant.err').read_text()[-300:]}")
    cycles = json.loads((out / "plant.json").read_text())["cycles"]
    return plant_cpu, ctrl_cpu, cycles


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--short", type=float, default=2.0, metavar="S", help="short scenario, seconds (default 2)")
    ap.add_argument("--long", type=float, default=12.0, metavar="S", help="long scenario, seconds (default 12)")
    ap.add_argument("--repeat", type=int, default=3, help="pairs of runs (default 3)")
    ap.add_argument("--controller", default="smc-smdo")
    ap.add_argument("--bus", default="auto")
    ap.add_argument("--fd", action=argparse.BooleanOptionalAction, default=None, help="the CAN FD profile")
    ap.add_argument("--can-log", action=argparse.BooleanOptionalAction, default=True,
                    help="the plant logs the bus, as under hil run (default: yes)")
    ap.add_argument("--rrd", action=argparse.BooleanOptionalAction, default=False,
                    help="record to Rerun (default: no; the recorder is a process of its own anyway)")
    args = ap.parse_args(argv)
    if not 0 < args.short < args.long or args.repeat < 1:
        print("error: need 0 < --short < --long and --repeat >= 1", file=sys.stderr)
        return 2
    unit, nd = "us/cycle", 1
    plant_us: list[float] = []
    ctrl_us: list[float] = []
    sys_share: list[float] = []
    try:
        with tempfile.TemporaryDirectory(prefix="bench_cycle-") as tmp:
            base = Path(tmp)
            short = write_scenario(base / "short.yaml", args.short, 3.0, 40.0)
            long_ = write_scenario(base / "long.yaml", args.long, 3.0, 40.0)
            for i in range(args.repeat):
                runs = []
                for name, scen in (("short", short), ("long", long_)):
                    out = base / f"{name}-{i}"
                    out.mkdir()
                    runs.append(run_pair(scen, out, args))
                (p0, c0, n0), (p1, c1, n1) = runs
                dn = n1 - n0
                plant_us.append(1e6 * (sum(p1) - sum(p0)) / dn)
                ctrl_us.append(1e6 * (sum(c1) - sum(c0)) / dn)
                system = 1e6 * (p1[1] - p0[1] + c1[1] - c0[1]) / dn
                sys_share.append(100.0 * system / (plant_us[-1] + ctrl_us[-1]))
                print(f"repeat {i + 1}: plant {plant_us[-1]:.{nd}f} {unit}, ctrl {ctrl_us[-1]:.{nd}f} {unit}, "
                      f"{sys_share[-1]:.0f} % of it in the kernel ({dn} cycles; loadavg "
                      f"{open('/proc/loadavg').read().split()[0]})", flush=True)
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    what = "CPU time"
    print(f"median of {args.repeat}: plant {statistics.median(plant_us):.{nd}f} {unit}, "
          f"ctrl {statistics.median(ctrl_us):.{nd}f} {unit} ({statistics.median(sys_share):.0f} % in the kernel)"
          f" ({what}, lock-step, {args.controller}, {'CAN FD' if args.fd else 'classical CAN'}"
          f"{', CAN log' if args.can_log else ''}); /proc/loadavg {open('/proc/loadavg').read().strip()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
