"""The fault matrix: every fault kind over the real cross-process bus, in real time, with the measured time
to safe state and to recovery asserted against the configured timeouts (hil/app/drills.py has the bounds).

Times are scenario time (the plant's cycle count). A host stall that makes the loop miss its own deadlines
right at the fault can add a cycle or two, so a drill is repeated (up to twice) when the plant skipped slots
around the fault or reacted before the fault even started (a host stall, not the rig's reaction).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.app.drills import CYCLE_S, DRILLS, FAULT_S, FAULT_T, kill_restart_drill, run_drill

TIMEOUT_S = 5e-3  # the daemons' default --cmd-timeout-ms / --fb-timeout-ms
RESYNC_FRAMES = 3
SLACK_S = 2e-3  # one or two cycles of host jitter at the detection edge

pytestmark = pytest.mark.bus


@pytest.mark.timeout(180)
@pytest.mark.parametrize("drill", DRILLS, ids=[d.name.replace(" ", "-") for d in DRILLS])
def test_fault_reaction_times(drill, new_bus_spec, tmp_path: Path) -> None:
    row = None
    for attempt in range(3):  # a run in which the host paused the plant around the fault is repeated
        row = run_drill(drill, tmp_path / f"try{attempt}", bus=new_bus_spec())
        if not row["plant_stalled_near_fault"] and not row["spurious_before_fault"]:
            break
    assert row is not None and row["plant_result"] == "completed"
    assert row["time_to_safe_s"] is not None, f"no reaction to {drill.name}: {row}"
    # the reaction comes after the fault (not before it) and within the timeout plus one cycle
    assert -0.5 * CYCLE_S <= row["time_to_safe_s"] <= TIMEOUT_S + CYCLE_S + SLACK_S, row
    assert row["time_to_recovery_s"] is not None, f"no recovery after {drill.name}: {row}"
    bound = (RESYNC_FRAMES + 1) * CYCLE_S if drill.watch == "plant" else 2 * CYCLE_S
    if drill.fault["kind"] == "delay":  # late frames still arrive for `value` ms after the fault ends
        bound += drill.fault["value"] * 1e-3
    # (both nodes' events are on the plant's clock: the controller's origin is its earliest feedback arrival
    # less k cycles, so its events sit at or a little after the plant's, never a cycle before)
    assert -0.5 * CYCLE_S <= row["time_to_recovery_s"] <= bound + SLACK_S, row
    # during the fault the rejected frames were never acted on: the inverter applied no current (iq_ref 0):
    # SAFE after a command fault; after a feedback fault the controller's cyclic safe command (gates
    # disabled) or, where those commands answer stale feedback, SAFE
    import numpy as np

    out = tmp_path / f"try{attempt}"
    with np.load(out / "plant.npz") as rec:
        t, iq_ref, state = rec["t"], rec["iq_ref"], rec["inv_state"]
    window = (t >= FAULT_T + TIMEOUT_S + 2 * CYCLE_S) & (t < FAULT_T + FAULT_S)
    if drill.watch == "plant":
        assert np.all(iq_ref[window] == 0.0) and np.all(state[window] == 2), "acted on a faulty frame"
    elif drill.fault["kind"] != "delay":
        # (the controller's cyclic repeat of its last command answers the last feedback before the fault,
        # which the plant accepts for one more cycle (MAX_COMMAND_AGE_CYCLES): the window starts a cycle later)
        window &= t >= FAULT_T + TIMEOUT_S + 3 * CYCLE_S
        assert np.all(iq_ref[window] == 0.0), "acted on a command computed from faulty feedback"


@pytest.mark.timeout(180)
def test_killing_the_controller_puts_the_plant_in_safe_state_and_a_restart_resumes(new_bus_spec,
                                                                                    tmp_path: Path) -> None:
    row = kill_restart_drill(tmp_path, bus=new_bus_spec())
    assert row["time_to_safe_s"] is not None and row["time_to_safe_s"] <= TIMEOUT_S + CYCLE_S + SLACK_S, row
    assert row["resume_t"] is not None, f"the restarted controller never took over: {row}"
    # the recording shows both: the inverter state goes RUN -> SAFE -> RUN, and the events are logged
    from hil.record.telemetry import read_events, read_recording, verify_recording

    ok, msg = verify_recording(Path(row["rrd"]))
    assert ok, msg
    sig = read_recording(Path(row["rrd"]))
    t, state = sig["inverter/state"]
    after_kill = state[t >= row["safe_t"]]
    assert 2.0 in after_kill and after_kill[-1] == 1.0
    texts = " ".join(str(e) for e in read_events(Path(row["rrd"])))
    assert "SAFE" in texts and "RUN again" in texts
    stats = json.loads((tmp_path / "plant.json").read_text())
    assert stats["result"] == "completed"
