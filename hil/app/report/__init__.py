"""`hil report`: every paper scenario x every controller x both gain sets -> report.md, report.json, figures.

The package by job: :mod:`.runs` runs the simulations and the linearised loops, :mod:`.tables` writes the
tables (the paper's Table 2 next to ours and the ratios, every metric, Ms, envelope, gains),
:mod:`.figures` the figures, :mod:`.narrative` the prose (where and why our numbers differ from the paper's),
:mod:`.paper` reads the paper's Table 2 and compares ratios. :func:`write_report` puts them together. The
drive's torque envelope lives in :mod:`hil.analysis.envelope` (re-exported here for its callers).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from hil.analysis.envelope import (RAD_S_PER_RPM, corner_speed_rpm, envelope_rise_time_s, envelope_time_s,
                                   max_iq_a, max_torque_nm, physics_facts, vdc_needed_v)
from hil.app.report import figures, narrative, tables
from hil.app.report.common import SETS, ReportData
from hil.app.report.energy import append_energy_section
from hil.app.report.paper import PAPER_TABLE2_FILE, load_paper_table2
from hil.app.report.runs import context, default_quantisers, loop_margins, run_jobs

__all__ = ["PAPER_TABLE2_FILE", "RAD_S_PER_RPM", "SETS", "corner_speed_rpm", "default_quantisers",
           "envelope_rise_time_s", "envelope_time_s", "load_paper_table2", "max_iq_a", "max_torque_nm",
           "physics_facts", "vdc_needed_v", "write_report"]


def write_report(out_dir: Path, progress: bool = True, *, scenarios: list[str] | None = None,
                 controllers: list[str] | None = None, workers: int | None = None,
                 gains_file: Path | None = None, vehicle: list[str] | None = None,
                 full_cycles: bool = True) -> Path:
    """Run every ``paper-*`` scenario x every controller x both gain sets, and every ``vehicle-*`` and
    ``cycle-*`` scenario x every controller (fair gains; whole cycles, or their excerpts without ``full_cycles``); write
    report.md/.json + PNGs.

    ``scenarios`` / ``controllers`` / ``vehicle`` restrict the run (tests; ``vehicle`` defaults to every vehicle
    scenario when ``scenarios`` is None, else none); ``workers`` processes (default: 2 when
    the machine has two cores or more, else 1); ``gains_file``: the gain sets (default
    config/controllers.yaml). Returns the path of ``report.md``.
    """
    from hil.app.report.vehicle import run_section, vehicle_scenarios

    from hil.config import load_scenario, scenario_names
    from hil.control import controller_names, get

    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scens = [s for s in scenario_names() if s.startswith("paper-")] if scenarios is None else list(scenarios)
    ctrls = tuple(controllers) if controllers is not None else controller_names()
    cfg, gains, _q, q_label = context(gains_file)
    for c in ctrls:  # an unknown controller, or one a gain set has no gains for, fails before any run
        for s in SETS:
            gains[s].of(get(c).name)
    jobs = [(s, sc, c) for s in SETS for sc in scens for c in ctrls]
    if workers is None:
        workers = min(2, os.cpu_count() or 1) if len(jobs) >= 8 else 1
    if progress:
        print(f"report: {len(jobs)} runs ({len(scens)} scenarios x {len(ctrls)} controllers x {len(SETS)} "
              f"gain sets) on {workers} process(es); quantisation: {q_label}", flush=True)
    table2 = load_paper_table2()
    d = ReportData(runs=run_jobs(jobs, workers, progress, gains_file), scenarios=scens, controllers=ctrls,
                   gains=gains, table2=table2, quantisation=q_label)
    t_sims = time.perf_counter() - t_start
    if progress:
        print(f"[{time.perf_counter() - t_start:6.1f} s] linear loops, envelope, figures", flush=True)
    d.speed_step = next((r["scenario"] for r in table2 if r["metric"] == "rise_time_s"), "paper-speed-step")
    d.facts = physics_facts(cfg, load_scenario(d.speed_step).speed_ref[-1].rpm,
                            d.paper_value("rise_time_s", "smc-smdo"))
    d.margins = loop_margins(cfg, gains, ctrls)
    d.figures = figures.make_figures(out_dir, d)
    from hil.app.report.robustness import report_section

    d.robustness_md, d.robustness = report_section(out_dir, scens, ctrls, workers)
    veh = (vehicle_scenarios() if scenarios is None else []) if vehicle is None else list(vehicle)
    d.vehicle = run_section(out_dir, ctrls, veh, full_cycles=full_cycles, workers=workers, progress=progress,
                            gains_file=gains_file) if veh else {}
    d.timing = {"simulations_s": t_sims, "total_s": time.perf_counter() - t_start, "workers": workers,
                "runs": len(jobs)}
    path = out_dir / "report.md"
    path.write_text(markdown(d), encoding="utf-8")
    (out_dir / "report.json").write_text(json.dumps(_json(d), indent=1, allow_nan=False), encoding="utf-8")
    if scenarios is None and controllers is None:  # the full report: our battery energy against FASTSim
        append_energy_section(out_dir, cfg, progress)
    if progress:
        print(f"[{time.perf_counter() - t_start:6.1f} s] wrote {path}", flush=True)
    return path


def markdown(d: ReportData) -> str:
    """report.md: introduction, tables, figures, the differences, gains, appendix."""
    t = d.timing
    parts = (narrative.introduction(d) + tables.paper_table(d) + tables.all_controllers(d)
             + narrative.figures_section(d) + tables.loop_table(d) + tables.envelope_table(d)
             + narrative.differences(d) + tables.gains_table(d) + _vehicle_md(d) + tables.appendix(d)
             + [d.robustness_md]
             + [f"---\nWall time of the sections above: {t['total_s']:.1f} s ({len(d.runs)} simulations in "
                f"{t['simulations_s']:.1f} s on {t['workers']} process(es)).\n"])
    return "\n".join(parts)


def _vehicle_json(d: ReportData) -> dict | None:
    from hil.app.report.vehicle import section_json

    return section_json(d.vehicle) if d.vehicle else None


def _vehicle_md(d: ReportData) -> list[str]:
    from hil.app.report.vehicle_view import section

    v = d.vehicle
    return section(v["rows"], d.controllers, v["figures"], v["full_cycles"], v["set"]) if v else []


def _json(d: ReportData) -> dict:
    from hil.app.report.paper import ratio_rows

    return {
        "quantisation": d.quantisation,
        "gain_sets": {s: d.gains[s].model_dump() for s in SETS},
        "metrics": {s: {sc: {c: d.runs[(s, sc, c)][0] for c in d.controllers if (s, sc, c) in d.runs}
                        for sc in d.scenarios} for s in SETS},
        "paper_table2": d.table2,
        "paper_ratios": ratio_rows(d),
        "loops": d.margins,
        "physics": d.facts,
        "figures": [f for f, _ in d.figures],
        "robustness": d.robustness,
        "vehicle": _vehicle_json(d),
        "timing": {**d.timing, "per_run_s": {f"{k[0]}/{k[1]}/{k[2]}": v[2] for k, v in d.runs.items()}},
    }
