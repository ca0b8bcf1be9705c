"""Whether a run's result can be trusted, from the run's own evidence (pure: statistics in, verdict out).

A real-time run is only as good as the host let it be: a VM pause, a starved process or a lost frame can turn
an 11 rpm speed drop into 100 rpm with nothing else to show. :func:`verdict` reads the daemons' own accounts
(deadline misses, skipped slots, stale commands, safe-state and FAULT episodes, E2E errors) and, where one is
known, the run's lock-step twin (``hil sim`` of the same scenario and controller), and says ``valid`` or lists
every reason why not. The thresholds are module constants, documented in the README ("Reading a verdict").
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from hil.config import BUS_FAULTS, FaultEvent, Scenario

CYCLE_S = 1e-3
MAX_MISS_SHARE = 0.01  # deadline misses (plant slots not run on time) per cycle: 20 in a 2 s run
MAX_STALE_SHARE = 0.0025  # cycles in which the plant had no fresh command (lost or late frames)
STALL_CYCLES = 5  # a run of skipped slots this long is a host stall of the command timeout (5 ms)
REACTION_S = 0.012  # a fault's reaction may start up to timeout + resync + slack after its window ends
# a metric agrees with its lock-step twin within rel * |twin| + abs (per unit of the metric's name)
TWIN_REL = 0.05
TWIN_ABS = {"_rpm": 1.0, "_s": 0.003, "_pct": 0.1, "_a": 0.2, "_nm": 0.2}


@dataclass(frozen=True)
class Verdict:
    valid: bool
    reasons: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"valid": self.valid, "reasons": list(self.reasons)}


def _explained(t: float, faults: Sequence[FaultEvent]) -> bool:
    """Whether an episode starting at ``t`` lies in (or just after) a scenario bus fault's window."""
    return any(f.kind in BUS_FAULTS and f.t - CYCLE_S <= t <= f.t + f.duration_s + REACTION_S for f in faults)


def _episodes(times: Iterable[float], faults: Sequence[FaultEvent], end_s: float) -> list[float]:
    """Episode start times that no scenario fault caused, before ``end_s`` (the scenario's end, so the
    wind-down is excluded, or the moment a drill killed a daemon)."""
    return [t for t in times if t < end_s - CYCLE_S and not _explained(t, faults)]


def _fmt_times(ts: Sequence[float]) -> str:
    shown = ", ".join(f"{t:.3f}" for t in ts[:4])
    return shown + (f" … ({len(ts)} in all)" if len(ts) > 4 else "")


def _timing_reasons(plant: Mapping[str, Any], cycles: int) -> list[str]:
    reasons = []
    misses = int(plant.get("deadline_misses") or 0)
    if misses > max(1, MAX_MISS_SHARE * cycles):
        reasons.append(f"{misses} plant deadline misses in {cycles} cycles "
                       f"(more than {MAX_MISS_SHARE:.2%} of the cycles)")
    stalls = [s for s in plant.get("skipped_slots") or () if int(s.get("n", 0)) >= STALL_CYCLES]
    if stalls:
        longest = max(stalls, key=lambda s: int(s["n"]))
        reasons.append(f"host stall: {len(stalls)} pause(s) of the plant at least as long as the command "
                       f"timeout ({STALL_CYCLES} ms), the longest {int(longest['n'])} ms at "
                       f"t = {float(longest['t']):.3f} s")
    return reasons


def _bus_reasons(plant: Mapping[str, Any], ctrl: Mapping[str, Any], cycles: int, faulted: bool) -> list[str]:
    if faulted:  # lost, late and rejected frames are what the scenario asked for
        return []
    reasons = []
    stale = int(plant.get("stale_command_cycles") or 0)
    if stale > max(1, MAX_STALE_SHARE * cycles):
        reasons.append(f"{stale} cycles without a fresh command in {cycles} (lost or late frames; "
                       f"more than {MAX_STALE_SHARE:.2%})")
    for who, stats in (("plant", plant), ("controller", ctrl)):
        e2e = stats.get("e2e") or {}
        bad = {k: int(v) for k, v in e2e.items() if k in ("wrong_sequence", "error", "repeated") and int(v)}
        if bad:
            reasons.append(f"the {who} rejected frames with no scenario fault: "
                           + ", ".join(f"{k} {v}" for k, v in sorted(bad.items())))
    return reasons


def _episode_reasons(plant: Mapping[str, Any], ctrl: Mapping[str, Any], scenario: Scenario,
                     end_s: float) -> list[str]:
    reasons = []
    safe = _episodes(plant.get("safe_state_entries_s") or (), scenario.faults, end_s)
    if safe:
        reasons.append(f"plant entered SAFE with no scenario fault at t = {_fmt_times(safe)} s")
    fault = _episodes(ctrl.get("faults_s") or (), scenario.faults, end_s)
    if fault:
        reasons.append(f"controller went to FAULT with no scenario fault at t = {_fmt_times(fault)} s")
    return reasons


def _tolerance(key: str, twin: float) -> float:
    abs_tol = next((v for suffix, v in TWIN_ABS.items() if key.endswith(suffix)), 0.0)
    return TWIN_REL * abs(twin) + abs_tol


def twin_reasons(metrics: Mapping[str, Any], twin: Mapping[str, Any]) -> list[str]:
    """Metrics of a real-time run that differ from its lock-step twin beyond the stated tolerance."""
    out = []
    for key, ref in twin.items():
        got = metrics.get(key)
        if ref is None and got is None:
            continue
        if ref is None or got is None or not (math.isfinite(got) and math.isfinite(ref)):
            out.append(f"{key} {got} against {ref} in its lock-step twin")
        elif abs(got - ref) > _tolerance(key, ref):
            out.append(f"{key} {got:.4g} against {ref:.4g} in its lock-step twin "
                       f"(tolerance ±{_tolerance(key, ref):.3g})")
    return ["differs from hil sim of the same scenario: " + "; ".join(out)] if out else []


def verdict(scenario: Scenario, plant: Mapping[str, Any], ctrl: Mapping[str, Any], *,
            realtime: bool, metrics: Mapping[str, Any] | None = None,
            twin: Mapping[str, Any] | None = None, drill_from_s: float | None = None) -> Verdict:
    """The verdict of one run from the daemons' statistics (``plant.json``, ``ctrl.json``).

    ``twin``: the metrics of the same scenario and controller in lock-step (``hil sim``), where known.
    ``drill_from_s``: a drill killed a daemon at this scenario time; what follows is the drill's doing.
    """
    cycles = int(plant.get("cycles") or 0)
    expected = round(scenario.duration_s / CYCLE_S)
    reasons: list[str] = []
    if plant.get("result") not in (None, "completed"):
        reasons.append(f"the plant did not complete the scenario: {plant.get('result')}")
    elif cycles < expected:
        reasons.append(f"the plant ran {cycles} of the scenario's {expected} cycles")
    if not ctrl and drill_from_s is None:
        reasons.append("no statistics from the controller (it crashed or was killed)")
    faulted = any(f.kind in BUS_FAULTS for f in scenario.faults)
    if realtime:
        reasons += _timing_reasons(plant, cycles)
    reasons += _bus_reasons(plant, ctrl, cycles, faulted)
    end_s = scenario.duration_s if drill_from_s is None else min(scenario.duration_s, drill_from_s)
    reasons += _episode_reasons(plant, ctrl, scenario, end_s)
    if twin is not None and metrics is not None:
        reasons += twin_reasons(metrics, twin)
    return Verdict(valid=not reasons, reasons=tuple(reasons))
