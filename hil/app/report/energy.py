"""`hil report`'s energy section: our battery energy on UDDS and HWFET next to FASTSim's, each difference
by component (:func:`hil.app.energy.fastsim_comparison`). Full cycles, one controller (smc-smdo, fair
gains), the two cycles on two processes; without FASTSim installed the section says so and the report goes
on."""

from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from hil.config import PlantConfig
from hil.errors import ConfigError

CYCLES = ("udds", "hwfet")
CONTROLLER = "smc-smdo"


def _one(args: tuple[str, float | None]) -> dict[str, Any]:
    from hil.app.energy import fastsim_comparison
    from hil.config import load_plant_config

    cycle, seconds = args
    return fastsim_comparison(load_plant_config(), cycle, CONTROLLER, seconds)


def run_energy_section(cfg: PlantConfig, seconds: float | None = None, workers: int = 2) -> dict[str, Any]:
    """{cycle: comparison} for UDDS and HWFET (or the first ``seconds`` of each); {"error": why} without
    FASTSim."""
    try:
        import fastsim  # noqa: F401
    except ImportError:
        return {"error": "FASTSim is not installed (pip install -e '.[test]'): no cross-check"}
    try:
        with ProcessPoolExecutor(max_workers=max(1, min(workers, len(CYCLES)))) as pool:
            results = list(pool.map(_one, [(c, seconds) for c in CYCLES]))
    except ConfigError as exc:
        return {"error": str(exc)}
    return dict(zip(CYCLES, results))


def energy_markdown(section: dict[str, Any]) -> list[str]:
    lines = ["## Energy: battery against FASTSim\n"]
    if "error" in section:
        return lines + [section["error"] + "\n"]
    lines.append(f"`hil sim cycle-NAME --controller {CONTROLLER}` (the battery pack, the losses and the ledger "
                 "of `config/plant.yaml`) against NREL FASTSim's Renault Zoe ZE50 R135 given our mass, drag "
                 "area, rolling resistance and wheel radius (no wheel inertia, no auxiliary load; its motor "
                 "map, transmission and battery are its own). Both ledgers close, so the battery difference "
                 "is the sum of the component differences.\n")
    for cycle, r in section.items():
        e, led = r["energy"], r["ledger"]
        lines.append(f"### {r['scenario']}: {r['cycle']['distance_km']} km, {e['wh_per_km']} Wh/km "
                     f"(FASTSim {r['fastsim']['battery'] / r['fastsim']['distance_km']:.1f}); our ledger's "
                     f"residual {led['residual_pct']} % of the battery's; SOC {e['soc_start']} -> {e['soc_end']}\n")
        lines.append("| component | hil-ev [Wh] | FASTSim [Wh] | difference [Wh] | why |")
        lines.append("|---|---:|---:|---:|---|")
        for row in r["rows"]:
            lines.append(f"| {row['component']} | {row['hil_ev_wh']:.1f} | {row['fastsim_wh']:.1f} | "
                         f"{row['difference_wh']:+.1f} | {row['why']} |")
        lines.append("")
    return lines


def energy_json(section: dict[str, Any]) -> dict[str, Any]:
    if "error" in section:
        return section
    return {c: {k: r[k] for k in ("scenario", "cycle", "energy", "ledger", "fastsim", "rows")}
            for c, r in section.items()}


def append_energy_section(out_dir: Path, cfg: PlantConfig, progress: bool = True) -> dict[str, Any]:
    """Run the section and add it to the written report.md (at the end) and report.json (``energy``)."""
    if progress:
        print("report: energy, full UDDS and HWFET with smc-smdo against FASTSim (minutes)", flush=True)
    t0 = time.perf_counter()
    section = run_energy_section(cfg)
    wall = f"Wall time of this section: {time.perf_counter() - t0:.1f} s.\n"
    md = Path(out_dir) / "report.md"
    md.write_text(md.read_text(encoding="utf-8") + "\n" + "\n".join(energy_markdown(section)) + "\n" + wall,
                  encoding="utf-8")
    js = Path(out_dir) / "report.json"
    data = json.loads(js.read_text(encoding="utf-8"))
    data["energy"] = energy_json(section)
    js.write_text(json.dumps(data, indent=1, allow_nan=False), encoding="utf-8")
    return section
