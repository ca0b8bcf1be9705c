"""`hil run-all`: the main job. Every paper scenario with every controller as a full HIL run over the best
available bus (real time, both daemons as processes), next to the in-process simulation, plus the offline
comparison report (paper-style vs fair tuning). Writes ``OUT/report.md`` and ``OUT/results.json``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hil.record.outputs import atomic_json
from hil.config import gain_set, load_plant_config, load_scenario, scenario_names
from hil.control import controller_names, has_observer
from hil.analysis.metrics import METRIC_KEYS, compute_metrics
from hil.app.runner import RunOptions, choose_bus, run
from hil.app.sim import simulate

SHORT = {"rise_time_s": "rise s", "overshoot_pct": "overshoot %", "steady_state_error_rpm": "sse rpm",
         "speed_drop_rpm": "drop rpm", "recovery_time_s": "recovery s", "iq_ripple_a": "iq ripple A",
         "estimation_delay_s": "est. delay s", "estimation_error_nm": "est. error N·m",
         "settling_time_s": "settling s", "recovery_time_1rpm_s": "recovery ±1 rpm s"}


def _fmt(x: float | None) -> str:
    return "—" if x is None else f"{x:.4g}"


MAX_ATTEMPTS = 3  # an invalid real-time run (host stall, misses, …) is run again at most this often in all


def _run_until_valid(opts: RunOptions, progress: Callable[[str], None]) -> dict[str, Any]:
    """Run; while the verdict is not valid, run again (bounded). The last attempt is the result, with the
    reasons of every invalid attempt kept under ``attempts``."""
    attempts: list[dict[str, Any]] = []
    for attempt in range(1, MAX_ATTEMPTS + 1):
        res = run(opts)
        if res["interrupted"]:  # that run's outputs are written; the rest of the job is not wanted
            raise KeyboardInterrupt
        attempts.append({"attempt": attempt, **res["verdict"]})
        if res["verdict"]["valid"]:
            break
        progress(f"  attempt {attempt}: not valid ({'; '.join(res['verdict']['reasons'])})"
                 + ("; running it again" if attempt < MAX_ATTEMPTS else "; giving up, marked invalid"))
    res["attempts"] = attempts
    return res


def run_all(out: Path, *, controllers: Sequence[str] | None = None, bus: str = "auto", lockstep: bool = False,
            rt: bool = True, offline_report: bool = True,
            progress: Callable[[str], None] = lambda _s: None) -> Path:
    controllers = tuple(controllers) if controllers is not None else controller_names()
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
            res = _run_until_valid(RunOptions(scenario=scenario, controller=ctrl, bus=bus, lockstep=lockstep,
                                              rt=rt, out=out / name / ctrl), progress)
            res["sim_metrics"] = res.get("twin_metrics") or compute_metrics(
                simulate(scenario, ctrl, gains, plant_cfg), scenario, has_observer=has_observer(ctrl))
            results.append(res)
    atomic_json(out / "results.json", results)
    report = out / "report.md"
    report.write_text(_markdown(results, bus, lockstep, gains_name, time.monotonic() - t0))
    if offline_report:
        progress("offline comparison report (paper-style vs fair tuning)")
        from hil.app.report import write_report

        write_report(out / "offline", progress=False)
    return report


def _invalid_section(results: list[dict[str, Any]]) -> list[str]:
    bad = [r for r in results if not r["verdict"]["valid"]]
    if not bad:
        return ["Every run's verdict: valid.", ""]
    lines = ["## Invalid runs (⚠): do not take these figures at face value", ""]
    for r in bad:
        lines.append(f"- {r['scenario']} / {r['controller']}: " + "; ".join(r["verdict"]["reasons"]))
    return lines + [""]


def _markdown(results: list[dict[str, Any]], bus: str, lockstep: bool, gains: str, wall: float) -> str:
    mode = "lock-step" if lockstep else "real time"
    lines = [
        "# hil-ev: HIL run of the paper's scenarios",
        "",
        f"Bus `{bus}`, {mode}, gain set `{gains}`; hil-plant and hil-ctrl as separate processes; "
        f"{len(results)} runs in {wall:.0f} s. Each cell: **HIL over the bus** / in-process `hil sim`.",
        f"Runs whose verdict is not valid were run again (at most {MAX_ATTEMPTS} attempts in all); a run "
        "still invalid after that is marked ⚠ and its reasons are listed under \"Invalid runs\".",
        "The offline comparison (paper's Table 2, paper-style vs fair tuning, figures) is in "
        "[offline/report.md](offline/report.md).",
        "",
    ]
    by_scenario: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        by_scenario.setdefault(r["scenario"], []).append(r)
    for name, rows in by_scenario.items():
        used = [k for k in METRIC_KEYS if any(r["metrics"].get(k) is not None for r in rows)]
        lines += [f"## {name}", "", "| controller | " + " | ".join(SHORT.get(k, k) for k in used) + " |",
                  "|---|" + "---|" * len(used)]
        for r in rows:
            cells = [f"**{_fmt(r['metrics'][k])}** / {_fmt(r['sim_metrics'][k])}" for k in used]
            mark = "" if r["verdict"]["valid"] else " ⚠"
            lines.append(f"| {r['controller']}{mark} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += _invalid_section(results)
    lines += ["## Timing (plant loop and round trip, µs)", "",
              "| scenario | controller | lateness p50/p99/max | round trip p50/p99/max | misses | "
              "frames lost | bus load % |", "|---|---|---|---|---|---|---|"]
    for r in results:
        t = r["timing"]
        la, rt = t["loop_lateness_us"], t["round_trip_us"]
        lines.append(f"| {r['scenario']} | {r['controller']} | {la['p50']}/{la['p99']}/{la['max']} | "
                     f"{rt['p50']}/{rt['p99']}/{rt['max']} | {t['deadline_misses']} | {t['frames_lost']} | "
                     f"{t['bus_load_pct']} |")
    retried = [f"{r['scenario']}/{r['controller']} {len(r['attempts'])}" for r in results
               if len(r.get("attempts", [])) > 1]
    lines += ["", "Runs that needed more than one attempt: " + (", ".join(retried) or "none") + "."]
    lines += ["", "Recordings: `<scenario>/<controller>/run.rrd` (open with `hil view DIR`), CAN logs "
              "`<scenario>/<controller>/bus.log` (candump format; `cantools decode dbc/hil_ev.dbc`).", ""]
    return "\n".join(lines)
