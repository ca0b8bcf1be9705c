"""hil.analysis.verdict: a run's verdict from its own evidence, on hand-made daemon statistics."""

from __future__ import annotations

import pytest

from hil.analysis.verdict import MAX_MISS_SHARE, STALL_CYCLES, twin_reasons, verdict
from hil.config import Scenario

SCENARIO = Scenario(name="t", duration_s=2.0, speed_ref=({"t": 0.0, "rpm": 1000.0},))
FAULTED = Scenario(name="f", duration_s=2.0, speed_ref=({"t": 0.0, "rpm": 1000.0},),
                   faults=({"t": 1.0, "duration_s": 0.05, "kind": "drop", "node": "ctrl"},))


def plant(**kw):
    base = {"result": "completed", "cycles": 2000, "deadline_misses": 0, "skipped_slots": [],
            "stale_command_cycles": 0, "e2e": {"ok": 2000, "repeated": 0, "wrong_sequence": 0, "error": 0},
            "safe_state_entries_s": []}
    return {**base, **kw}


def ctrl(**kw):
    base = {"result": "stopped by SIGTERM", "faults_s": [2.005],
            "e2e": {"ok": 2000, "repeated": 0, "wrong_sequence": 0, "error": 0}}
    return {**base, **kw}


def test_a_clean_run_is_valid_and_the_wind_down_fault_is_not_held_against_it():
    v = verdict(SCENARIO, plant(), ctrl(), realtime=True)
    assert v.valid and v.reasons == ()
    assert v.to_dict() == {"valid": True, "reasons": []}


@pytest.mark.parametrize("stats, words", [
    (dict(deadline_misses=int(MAX_MISS_SHARE * 2000) + 1), "deadline misses"),
    (dict(skipped_slots=[{"t": 1.0, "n": STALL_CYCLES}]), "host stall"),
    (dict(stale_command_cycles=40), "without a fresh command"),
    (dict(safe_state_entries_s=[0.7]), "SAFE with no scenario fault at t = 0.700"),
    (dict(result="peer lost"), "did not complete"),
    (dict(cycles=1500), "ran 1500 of the scenario's 2000 cycles"),
    (dict(e2e={"ok": 1990, "repeated": 0, "wrong_sequence": 3, "error": 0}), "wrong_sequence 3"),
])
def test_each_kind_of_plant_evidence_spoils_the_run(stats, words):
    v = verdict(SCENARIO, plant(**stats), ctrl(), realtime=True)
    assert not v.valid
    assert any(words in r for r in v.reasons), v.reasons


def test_misses_below_the_threshold_and_short_skips_leave_it_valid():
    v = verdict(SCENARIO, plant(deadline_misses=int(MAX_MISS_SHARE * 2000),
                                skipped_slots=[{"t": 0.5, "n": STALL_CYCLES - 1}]), ctrl(), realtime=True)
    assert v.valid, v.reasons


def test_timing_is_not_judged_in_lockstep_but_episodes_are():
    assert verdict(SCENARIO, plant(deadline_misses=500), ctrl(), realtime=False).valid
    v = verdict(SCENARIO, plant(), ctrl(faults_s=[0.3, 2.005]), realtime=False)
    assert v.reasons == ("controller went to FAULT with no scenario fault at t = 0.300 s",)


def test_a_scenario_fault_explains_the_episodes_and_rejections_in_and_just_after_its_window():
    stats = plant(safe_state_entries_s=[1.005], stale_command_cycles=50,
                  e2e={"ok": 1950, "repeated": 0, "wrong_sequence": 1, "error": 0})
    assert verdict(FAULTED, stats, ctrl(faults_s=[1.055, 2.005]), realtime=True).valid
    late = verdict(FAULTED, plant(safe_state_entries_s=[1.3]), ctrl(), realtime=True)
    assert not late.valid and "1.300" in late.reasons[0]


def test_a_missing_controller_is_a_reason_unless_a_drill_killed_it():
    assert "no statistics from the controller" in verdict(SCENARIO, plant(), {}, realtime=True).reasons[0]
    drill = verdict(SCENARIO, plant(safe_state_entries_s=[1.006]), {}, realtime=True, drill_from_s=1.0)
    assert drill.valid, drill.reasons


def test_a_twin_beyond_tolerance_is_named_metric_by_metric():
    twin = {"speed_drop_rpm": 11.19, "recovery_time_s": 0.008, "overshoot_pct": None}
    assert twin_reasons({"speed_drop_rpm": 11.5, "recovery_time_s": 0.009, "overshoot_pct": None}, twin) == []
    reasons = twin_reasons({"speed_drop_rpm": 100.03, "recovery_time_s": 0.59, "overshoot_pct": None}, twin)
    assert len(reasons) == 1
    assert "speed_drop_rpm 100 against 11.19" in reasons[0] and "recovery_time_s 0.59 against 0.008" in reasons[0]
    v = verdict(SCENARIO, plant(), ctrl(), realtime=True, metrics={"speed_drop_rpm": 100.03}, twin=twin)
    assert not v.valid and "differs from hil sim" in v.reasons[0]
