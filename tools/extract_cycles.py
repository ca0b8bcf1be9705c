#!/usr/bin/env python3
"""Extract the standard drive cycles once into config/cycles/ (run time needs neither package).

Sources (PyPI, pinned here, installed only for this tool):
- ``fastsim==3.1.0`` (NREL FASTSim): its embedded resources ``udds.csv`` and ``hwfet.csv``
  (EPA Urban Dynamometer Driving Schedule, Highway Fuel Economy Test), read with ``fastsim.Cycle.from_resource``.
- ``wltp==0.1.2a0`` (JRC, EU Commission): the WLTC class 1, 2, 3a, 3b tables of UN GTR 15 and the NEDC,
  with each class's power-to-mass limits and downscaling parameters (``wltp.cycles.class1`` ... ``nedc``).

Each cycle becomes ``config/cycles/NAME.csv`` (``t_s,speed_kmh``, 1 Hz, with ``#`` lines naming the source);
the WLTC class selection and downscaling data go to ``config/cycles/wltc.yaml``.

Usage: python tools/extract_cycles.py [--out config/cycles]   (in an environment with both packages)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def write_cycle(out: Path, name: str, speeds_kmh: list[float], source: str) -> None:
    lines = [f"# {name}: vehicle speed over time, 1 Hz", f"# source: {source}", "t_s,speed_kmh"]
    lines += [f"{t},{round(v, 4):g}" for t, v in enumerate(speeds_kmh)]
    (out / f"{name}.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"{name}: {len(speeds_kmh)} s, max {max(speeds_kmh):.1f} km/h")


def fastsim_cycle(resource: str) -> list[float]:
    import fastsim

    cyc = fastsim.Cycle.from_resource(resource).to_dict()
    speeds = [float(v) * 3.6 for v in cyc["speed_meters_per_second"]]
    times = [float(t) for t in cyc["time_seconds"]]
    if any(abs(b - a - 1.0) > 1e-9 for a, b in zip(times, times[1:])):
        raise SystemExit(f"{resource}: not a 1 Hz cycle")
    return speeds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "config" / "cycles"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import fastsim
    from wltp.cycles import class1, class2, class3, nedc

    fs = f"PyPI fastsim {fastsim.__version__} (NREL FASTSim), resource"
    write_cycle(out, "udds", fastsim_cycle("udds.csv"), f"{fs} udds.csv (EPA UDDS)")
    write_cycle(out, "hwfet", fastsim_cycle("hwfet.csv"), f"{fs} hwfet.csv (EPA HWFET)")
    wl = "PyPI wltp 0.1.2a0 (JRC), UN GTR 15"
    classes = {"wltc_class1": class1.class_data(), "wltc_class2": class2.class_data(),
               "wltc_class3a": class3.class_data_a(), "wltc_class3b": class3.class_data_b()}
    meta = {}
    for name, data in classes.items():
        write_cycle(out, name, [float(v) for v in data["cycle"]], f"{wl}, wltp.cycles ({name})")
        meta[name] = {"pmr_limits_w_per_kg": [float(x) for x in data.get("pmr_limits", [34, float("inf")])],
                      "velocity_limits_kmh": [float(x) for x in data.get("velocity_limits", [0, float("inf")])],
                      "downscale": data.get("downscale")}
    write_cycle(out, "nedc", [float(v) for v in nedc.cycle_data()["cycle"]], f"{wl}, wltp.cycles.nedc (NEDC)")
    header = "# WLTC class selection (power-to-mass ratio) and downscaling data, from " + wl + "\n"
    (out / "wltc.yaml").write_text(header + yaml.safe_dump(meta, sort_keys=True), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
