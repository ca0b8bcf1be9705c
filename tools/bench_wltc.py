#!/usr/bin/env python3
"""Wall time of a full WLTC class 3b (1800 s) `hil sim` (issue 9 target: <= 10 s on this machine).

Runs hil.app.sim.simulate on a cycle scenario built from config/scenarios/cycle-wltc.yaml with the class
fixed to wltc_class3b, with the DBC quantisation, ``--repeat`` times after one warm-up, and prints the median
and the spread of the wall time, the median CPU time (what a quiet machine's wall time would be), which path
ran (compiled or the Python nodes, and why), with the load average beside them.

Usage: .venv/bin/python tools/bench_wltc.py [--repeat 3] [--controller smc-smdo] [--cycle wltc_class3b]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--controller", default="smc-smdo")
    ap.add_argument("--cycle", default="wltc_class3b")
    args = ap.parse_args(argv)
    from hil.app.sim import Quantisers, simulate
    from hil.config import Scenario, gain_set, load_plant_config, load_scenario
    from hil.cycles import load_cycle

    cfg = load_plant_config()
    cycle = load_cycle(args.cycle, cfg)
    base = load_scenario("cycle-wltc").model_dump()
    sc = Scenario.model_validate({**base, "name": f"cycle-{args.cycle}", "cycle": args.cycle,
                                  "duration_s": cycle.duration_s})
    gains = gain_set(None)[1]
    q = Quantisers.from_dbc()
    warm = Scenario.model_validate({**sc.model_dump(), "duration_s": 5.0})
    simulate(warm, args.controller, gains, cfg, q)
    from hil.compiled import simulate_or_reason

    why = simulate_or_reason(warm, args.controller, gains, cfg, dbc=q.codec.path)[1]
    path = "compiled path" if why is None else f"Python nodes ({why})"
    walls, cpus = [], []
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        simulate(sc, args.controller, gains, cfg, q)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3]) if Path("/proc/loadavg").exists() else "?"
    med = statistics.median(walls)
    print(f"bench_wltc: {sc.name} ({cycle.duration_s:.0f} s) with {args.controller} on the {path}: median wall "
          f"{med:.1f} s over {args.repeat} (min {min(walls):.1f}, max {max(walls):.1f}), CPU {statistics.median(cpus):.1f} s;"
          f" {cycle.duration_s / med:.0f}x real time; target <= 10 s wall: {'met' if med <= 10.0 else 'NOT met'}; "
          f"load average {load} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
