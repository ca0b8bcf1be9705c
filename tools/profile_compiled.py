#!/usr/bin/env python3
"""Where a compiled `hil sim` spends its time, per CAN cycle (issue 13: profile before optimising).

Runs one scenario on the compiled path (``hil.compiled``), then times, over the same cycles with the
recorded speeds and commands, each part the loop composes: the whole loop; the controller's envelope limit
(``law_limits``: hil.plant.envelope.iq_limits at the measured speed, both sides, as NominalModel.iq_limits);
the inverter firmware's references (``firmware_refs``: MTPA / field weakening at the shaft speed); the
plant kernel's cycle (``run_cycle``, which includes the firmware references). Medians of ``--repeat``;
CPU time of this thread (less disturbed by the other processes of a shared machine than wall time), the
load average printed beside them.

Usage: .venv/bin/python tools/profile_compiled.py [--scenario paper-load-step] [--controller smc-smdo]
       [--duration S] [--repeat N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.compiled import build_inputs, run_checked  # noqa: E402
from hil.compiled.loop import law_limits  # noqa: E402
from hil.config import Scenario, gain_set, load_plant_config, load_scenario  # noqa: E402
from hil.plant.loads import NU, U_GRADE, U_TORQUE  # noqa: E402
from hil.plant.system import NX, RPM_PER_RAD_S, firmware_refs, run_cycle  # noqa: E402


@njit(cache=True)
def _limits(law, speed_rpm):  # noqa: ANN001, ANN202
    acc = 0.0
    for k in range(speed_rpm.shape[0]):
        lo, hi = law_limits(law, speed_rpm[k])
        acc += hi - lo
    return acc


@njit(cache=True)
def _firmware(drive, w, iq_cmd):  # noqa: ANN001, ANN202
    acc = 0.0
    for k in range(w.shape[0]):
        i_d, i_q = firmware_refs(drive[0], w[k], iq_cmd[k], 0.0)
        acc += i_d + i_q
    return acc


@njit(cache=True)
def _plant(machine, drive, load_rec, iq_cmd, torque, grade):  # noqa: ANN001, ANN202
    x = np.zeros(NX)
    u = np.zeros(NU)
    for k in range(iq_cmd.shape[0]):
        u[U_TORQUE] = torque[k]
        u[U_GRADE] = grade[k]
        run_cycle(x, machine, drive, load_rec, iq_cmd[k], 0.0, True, u)
    return x[0]


def median_us(fn, n: int, repeat: int) -> float:  # noqa: ANN001
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.thread_time()
        fn()
        times.append(time.thread_time() - t0)
    return statistics.median(times) / n * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-load-step")
    ap.add_argument("--controller", default="smc-smdo")
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--duration", type=float, default=None, help="cut the scenario to this many seconds")
    args = ap.parse_args(argv)
    cfg = load_plant_config()
    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = Scenario.model_validate({**scenario.model_dump(), "duration_s": args.duration})
    inp = build_inputs(scenario, args.controller, gain_set("fair")[1], cfg)
    if inp is None:
        raise SystemExit(f"profile_compiled: {args.scenario} does not run on the compiled path")
    sig = run_checked(inp)
    n = len(inp.t)
    speed_rpm = np.ascontiguousarray(sig["speed"])
    w = speed_rpm / RPM_PER_RAD_S
    iq_cmd = np.ascontiguousarray(sig["iq_ref"])
    parts = {
        "whole compiled loop": lambda: run_checked(inp),
        "controller envelope (iq_limits, both sides)": lambda: _limits(inp.law, speed_rpm),
        "firmware references (firmware_refs)": lambda: _firmware(inp.drive, w, iq_cmd),
        "plant kernel cycle (run_cycle, incl. firmware)": lambda: _plant(inp.machine.copy(), inp.drive.copy(),
                                                                          inp.load_rec, iq_cmd, inp.load,
                                                                          inp.grade),
    }
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3])
    print(f"{args.scenario} / {args.controller}: {n} cycles; per cycle, median of {args.repeat} "
          f"(load {load})")
    for what, fn in parts.items():
        print(f"  {what:<48} {median_us(fn, n, args.repeat):7.2f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
