"""`hil run-all`: the main job. Every paper scenario with every controller as a full HIL run over the best
available bus (real time, both daemons as processes), next to the in-process simulation, plus the offline
comparison report (paper-style vs fair tuning). Writes ``OUT/report.md`` and ``OUT/results.json``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hil.config import gain_set, load_plant_config, load_scenario, scenario_names
from hil.control import CONTROLLERS, has_observer
from hil.analysis.metrics import METRIC_KEYS, compute_metrics
from hil.app.runner import RunOptions, choose_bus, run
from hil.app.sim import simulate

SHORT = {"rise_time_s": "rise s", "overshoot_pct": "overshoot %", "steady_state_error_rpm": "sse rpm",
         "speed_drop_rpm": "drop rpm", "recovery_time_s": "recovery s", "iq_ripple_a": "iq ripple A",
         "estimation_delay_s": "est. delay s", "estimation_error_nm": "est. error N·m"}


def _fmt(x: float | None) -> str:
    return "—" if x is None else f"{x:.4g}"


def run_all(out: Path, *, controllers: Sequence[str] = CONTROLLERS, bus: str = "auto", lockstep: bool = False,
            rt: bool = True, offline_report: bool = True,
            progress: Callable[[str], None] = lambda _s: None) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    bus = choose_bus(bus)
    scenarios = [s for s in scenario_names() if s.startswith("paper-")]
    plant_cfg = load_plant_config()
    gains_name, gains = gain_set(None)
    results: list[dict[str, Any]] = []
    t0 = time.monotonic()
    total = len(scenarios) * len(controllers)
    for i, name in enumerate(scenarios):
        scenario = load_scenario(name)
        for j, ctrl in enumerate(controllers):
            n = i * len(controllers) + j + 1
            progress(f"[{n}/{total}] {name} / {ctrl} over {bus} ({time.monotonic() - t0:.0f} s elapsed)")
            res = run(RunOptions(scenario=scenario, controller=ctrl, bus=bus, lockstep=lockstep, rt=rt,
                                 out=out / name / ctrl))
            sim = simulate(scenario, ctrl, gains, plant_cfg)
            res["sim_metrics"] = compute_metrics(sim, scenario, has_observer=has_observer(ctrl))
            results.append(res)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    report = out / "report.md"
    report.write_text(_markdown(results, bus, lockstep, gains_name, time.monotonic() - t0))
    if offline_report:
        progress("offline comparison report (paper-style vs fair tuning)")
        from hil.app.report import write_report

        write_report(out / "offline", progress=False)
    return report


def _markdown(results: list[dict[str, Any]], bus: str, lockstep: bool, gains: str, wall: float) -> str:
    mode = "lock-step" if lockstep else "real time"
    lines = [
        "# hil-ev: HIL run of the paper's scenarios",
        "",
        f"Bus `{bus}`, {mode}, gain set `{gains}`; hil-plant and hil-ctrl as separate processes; "
        f"{len(results)} runs in {wall:.0f} s. Each cell: **HIL over the bus** / in-process `hil sim`.",
        "The offline comparison (paper's Table 2, paper-style vs fair tuning, figures) is in "
        "[offline/report.md](offline/report.md).",
        "",
    ]
    by_scenario: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        by_scenario.setdefault(r["scenario"], []).append(r)
    for name, rows in by_scenario.items():
        used = [k for k in METRIC_KEYS if any(r["metrics"].get(k) is not None for r in rows)]
        lines += [f"## {name}", "", "| controller | " + " | ".join(SHORT[k] for k in used) + " |",
                  "|---|" + "---|" * len(used)]
        for r in rows:
            cells = [f"**{_fmt(r['metrics'][k])}** / {_fmt(r['sim_metrics'][k])}" for k in used]
            lines.append(f"| {r['controller']} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Timing (plant loop and round trip, µs)", "",
              "| scenario | controller | lateness p50/p99/max | round trip p50/p99/max | misses | "
              "frames lost | bus load % |", "|---|---|---|---|---|---|---|"]
    for r in results:
        t = r["timing"]
        la, rt = t["loop_lateness_us"], t["round_trip_us"]
        lines.append(f"| {r['scenario']} | {r['controller']} | {la['p50']}/{la['p99']}/{la['max']} | "
                     f"{rt['p50']}/{rt['p99']}/{rt['max']} | {t['deadline_misses']} | {t['frames_lost']} | "
                     f"{t['bus_load_pct']} |")
    lines += ["", "Recordings: `<scenario>/<controller>/run.rrd` (open with `hil view DIR`), CAN logs "
              "`<scenario>/<controller>/bus.log` (candump format; `cantools decode dbc/hil_ev.dbc`).", ""]
    return "\n".join(lines)
