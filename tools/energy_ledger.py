#!/usr/bin/env python3
"""The energy ledger over whole drive cycles through `hil sim` (the node path; minutes per cycle).

For each cycle scenario (default: every cycle-*), runs it with one controller and prints the battery energy,
Wh/km, regen, the ledger's residual (Wh and % of the battery's), the wheel energy against FASTSim's where
FASTSim has the cycle (udds, hwfet), the wall time and the load average.

Usage: .venv/bin/python tools/energy_ledger.py [--controller smc-smdo] [--cycles udds,hwfet,wltc,nedc]
       [--seconds N]   (only the first N s of each cycle)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", default="smc-smdo")
    ap.add_argument("--cycles", default="udds,hwfet,wltc,nedc")
    ap.add_argument("--seconds", type=float, default=None)
    args = ap.parse_args(argv)
    from hil.app.energy import run_cycle_energy
    from hil.config import load_plant_config

    cfg = load_plant_config()
    for cycle in args.cycles.split(","):
        t0 = time.perf_counter()
        r = run_cycle_energy(cfg, cycle, args.controller, args.seconds)
        wall = time.perf_counter() - t0
        e, led = r["energy"], r["ledger"]
        line = (f"{r['scenario']:28} {args.controller}: battery {e['battery_wh']:8.1f} Wh, {e['wh_per_km']} Wh/km, "
                f"regen {e['regen_wh']:.1f} Wh, wheels {e['wheel_wh']:.1f} Wh, residual {led['residual_wh']:+.4f} Wh "
                f"({led['residual_pct']:+.4f} %), time outside band {r['cycle']['time_outside_tolerance_s']} s")
        if cycle in ("udds", "hwfet"):
            try:
                from hil.analysis.fastsim_compare import run_fastsim

                fs = run_fastsim(cfg, cycle, args.seconds)
                line += f", FASTSim wheels {fs['wheel']:.1f} Wh ({100 * (e['wheel_wh'] / fs['wheel'] - 1):+.2f} %)"
            except Exception as exc:  # noqa: BLE001 - the tool reports and goes on
                line += f", FASTSim: {exc}"
        load = " ".join(Path("/proc/loadavg").read_text().split()[:3])
        print(f"{line}; wall {wall:.0f} s, load {load}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
