"""Fault drills: one real-time run per fault kind, and the measured time to safe state and to recovery.

Used by ``tools/fault_matrix.py`` (prints the README's table) and ``tests/integration/test_fault_matrix.py``
(asserts the times against the configured timeouts). Times are in scenario time (the plant's cycle count),
so a stalled host shows up as a longer time, not as a shifted clock.

Expected bounds, with T = the receiver's timeout (5 ms), c = one cycle (1 ms), N = resync frames (3):
  - plant SAFE after a command fault starts: <= T + c
  - plant RUN after the command fault ends:  <= (N + 1) c
  - controller FAULT after a feedback fault starts: <= T + c; RUN again after it ends: <= 2 c
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from hil.config import load_scenario
from hil.app.runner import RunOptions, run

FAULT_T = 1.0
FAULT_S = 0.05
CYCLE_S = 1e-3


@dataclass(frozen=True)
class Drill:
    name: str
    fault: dict[str, Any]  # a scenario fault event without t / duration_s
    watch: str  # "plant" (the inverter goes SAFE) or "ctrl" (the controller goes to FAULT)
    reaction: str


DRILLS: tuple[Drill, ...] = (
    Drill("command frames dropped", {"kind": "drop", "node": "ctrl", "message": "MCU_CurrentCmd"}, "plant",
          "inverter SAFE (gates blocked, torque 0); RUN after 3 valid commands"),
    Drill("command CRC corrupted", {"kind": "corrupt-crc", "node": "ctrl", "message": "MCU_CurrentCmd"},
          "plant", "frames rejected (ERROR); inverter SAFE; RUN after 3 valid"),
    Drill("command payload corrupted", {"kind": "corrupt-payload", "node": "ctrl",
                                        "message": "MCU_CurrentCmd"}, "plant",
          "frames rejected (ERROR); inverter SAFE; RUN after 3 valid"),
    Drill("command counter frozen", {"kind": "repeat-counter", "node": "ctrl", "message": "MCU_CurrentCmd"},
          "plant", "frames rejected (REPEATED); inverter SAFE; RUN after 3 valid"),
    Drill("command counter skipped", {"kind": "skip-counter", "node": "ctrl", "message": "MCU_CurrentCmd"},
          "plant", "frames rejected (WRONG_SEQUENCE / REPEATED); inverter SAFE; RUN after 3 valid"),
    Drill("command delayed 10 ms", {"kind": "delay", "node": "ctrl", "message": "MCU_CurrentCmd",
                                    "value": 10.0}, "plant",
          "late commands (answering old feedback) not acted on; inverter SAFE; RUN after 3 fresh"),
    Drill("controller silent", {"kind": "silence", "node": "ctrl"}, "plant",
          "inverter SAFE; RUN after 3 valid commands"),
    Drill("feedback frames dropped", {"kind": "drop", "node": "plant", "message": "INV_Feedback"}, "ctrl",
          "controller FAULT, cyclic zero command answering stale feedback (inverter SAFE as a consequence); "
          "RUN on the next valid feedback"),
    Drill("feedback CRC corrupted", {"kind": "corrupt-crc", "node": "plant", "message": "INV_Feedback"},
          "ctrl", "frames rejected; controller FAULT; RUN on the next valid feedback"),
    Drill("feedback counter frozen", {"kind": "repeat-counter", "node": "plant", "message": "INV_Feedback"},
          "ctrl", "frames rejected (REPEATED); controller FAULT, cyclic zero command with gates disabled; RUN on "
          "the next valid feedback"),
)


def drill_scenario(drill: Drill, path: Path) -> Path:
    data = {
        "description": f"fault drill: {drill.name}",
        "duration_s": 1.5, "load": "bench",
        "speed_ref": [{"t": 0.0, "rpm": 1000}], "load_torque": [{"t": 0.3, "nm": 10}],
        "faults": [{"t": FAULT_T, "duration_s": FAULT_S, **drill.fault}],
    }
    path.write_text(yaml.safe_dump(data))
    return path


def _first_after(times: list[float], t0: float) -> float | None:
    later = [t for t in times if t >= t0 - 0.5 * CYCLE_S]
    return min(later) if later else None


def run_drill(drill: Drill, out: Path, *, bus: str = "auto") -> dict[str, Any]:
    """Run one drill in real time; returns the measured reaction times (seconds, or None)."""
    out.mkdir(parents=True, exist_ok=True)
    scen_path = drill_scenario(drill, out / "drill.yaml")
    run(RunOptions(scenario=load_scenario(scen_path), scenario_arg=str(scen_path), controller="smc-smdo",
                   bus=bus, out=out, rrd=False))
    plant = json.loads((out / "plant.json").read_text())
    ctrl = json.loads((out / "ctrl.json").read_text())
    end = FAULT_T + FAULT_S
    # the watched node's reaction and its end: the plant's SAFE and RUN again, or the controller's FAULT and RUN
    if drill.watch == "plant":
        entries, exits = plant["safe_state_entries_s"], plant["resumes_s"]
    else:
        entries, exits = ctrl["faults_s"], ctrl["recoveries_s"]
    safe = _first_after(entries, FAULT_T)
    back = _first_after(exits, end - 0.5 * CYCLE_S) if safe is not None else None
    return {
        "fault": drill.name, "reaction": drill.reaction, "watch": drill.watch,
        "time_to_safe_s": None if safe is None else round(safe - FAULT_T, 4),
        "time_to_recovery_s": None if back is None else round(back - end, 4),
        # the plant itself stalled around the fault (host pause): the times measure the host, not the rig
        "plant_stalled_near_fault": sum(s["n"] for s in plant.get("skipped_slots", [])
                                        if FAULT_T - 0.01 <= s["t"] <= end + 0.02),
        "spurious_before_fault": len([t for t in entries if t < FAULT_T - 0.5 * CYCLE_S]),
        "plant_cycles": plant["cycles"], "plant_result": plant["result"],
    }


def kill_restart_drill(out: Path, *, bus: str = "auto", kill_at: float = 2.0,
                       restart_after: float = 0.5) -> dict[str, Any]:
    """SIGKILL hil-ctrl mid-run, start a new one; measured from the plant's side."""
    run(RunOptions(scenario=load_scenario("drill-restart"), controller="smc-smdo", bus=bus, out=out,
                   kill_ctrl_at_s=kill_at, restart_after_s=restart_after))
    plant = json.loads((out / "plant.json").read_text())
    safe = [t for t in plant["safe_state_entries_s"] if t >= kill_at - 0.1]
    lags = plant["safe_after_last_valid_command_s"][-len(safe):] if safe else []
    back = [t for t in plant["resumes_s"] if safe and t > safe[0]]
    return {
        "fault": f"hil-ctrl killed (SIGKILL), restarted {restart_after:g} s later",
        "reaction": "inverter SAFE; RUN once the new controller answers (3 valid commands)",
        "time_to_safe_s": round(lags[0], 4) if lags else None,
        "time_to_recovery_s": round(back[0] - safe[0], 3) if back else None,
        "safe_t": safe[0] if safe else None, "resume_t": back[0] if back else None,
        "rrd": str(out / "run.rrd"),
    }


def markdown_table(rows: list[dict[str, Any]]) -> str:
    def ms(x: float | None) -> str:
        return "—" if x is None else f"{x * 1e3:.1f} ms"

    lines = ["| fault | reaction | time to safe state | time to recovery |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['fault']} | {r['reaction']} | {ms(r['time_to_safe_s'])} | "
                     f"{ms(r['time_to_recovery_s'])} |")
    return "\n".join(lines)


def run_matrix(out: Path, progress: Callable[[str], None] = lambda _s: None) -> list[dict[str, Any]]:
    rows = []
    for i, drill in enumerate(DRILLS):
        progress(f"[{i + 1}/{len(DRILLS) + 1}] {drill.name}")
        rows.append(run_drill(drill, out / f"drill{i:02d}"))
    progress(f"[{len(DRILLS) + 1}/{len(DRILLS) + 1}] kill and restart hil-ctrl")
    rows.append(kill_restart_drill(out / "kill-restart"))
    return rows
