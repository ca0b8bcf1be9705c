"""Fault drills offline: `hil sim` runs a scenario's bus faults through the same nodes as the daemons, so
it reacts (plant SAFE and back, controller FAULT and back) in the same cycles as `hil run --lockstep`.

The drill scenarios (config/scenarios/drill-command-faults.yaml, drill-feedback-faults.yaml) put every
transmit fault kind in turn on the command and on the feedback. Both daemons run as processes over the
bus in lock-step; the in-process run drives the same node classes with the same frames.
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = [pytest.mark.bus, pytest.mark.timeout(120)]

DRILLS = ("drill-command-faults", "drill-feedback-faults")
KINDS = ("drop", "delay", "corrupt-crc", "corrupt-payload", "repeat-counter", "skip-counter", "silence")


@pytest.mark.parametrize("name", DRILLS)
def test_sim_and_lockstep_react_in_the_same_cycles(name, new_bus_spec, tmp_path):
    from hil.app.runner import RunOptions, run
    from hil.app.sim import simulate_nodes
    from hil.config import gain_set, load_plant_config, load_scenario

    scenario = load_scenario(name)
    assert {e.kind for e in scenario.faults} == set(KINDS)
    _, gains = gain_set(None)
    signals, plant, ctrl = simulate_nodes(scenario, "smc-smdo", gains, load_plant_config(None))
    sim_plant, sim_ctrl = plant.stats(), ctrl.stats()

    out = tmp_path / "lockstep"
    run(RunOptions(scenario=scenario, scenario_arg=name, controller="smc-smdo", bus=new_bus_spec(), lockstep=True,
                   out=out, rrd=False))
    import json

    bus_plant = json.loads((out / "plant.json").read_text())
    bus_ctrl = json.loads((out / "ctrl.json").read_text())
    assert bus_plant["result"] == "completed" and bus_plant["cycles"] == round(scenario.duration_s * 1000)

    # every command fault made the plant go SAFE and come back: one SAFE entry and one resume per fault (a
    # feedback fault makes the controller send its safe command, which the plant may obey without going SAFE)
    if name == "drill-command-faults":
        assert len(sim_plant["safe_state_entries_s"]) == len(KINDS) == len(sim_plant["resumes_s"])
    for key in ("safe_state_entries_s", "resumes_s"):
        assert bus_plant[key] == sim_plant[key], f"plant {key}: bus {bus_plant[key]}, sim {sim_plant[key]}"
    for key in ("faults_s", "recoveries_s"):
        assert bus_ctrl[key] == sim_ctrl[key], f"controller {key}: bus {bus_ctrl[key]}, sim {sim_ctrl[key]}"
    if name == "drill-feedback-faults":
        assert len(sim_ctrl["faults_s"]) >= len(KINDS) - 2  # corrupt-payload / skip-counter may only stall
    assert bus_plant["e2e"] == sim_plant["e2e"] and bus_ctrl["e2e"] == sim_ctrl["e2e"]
    assert bus_plant["faults_applied"] == sim_plant["faults_applied"]
    assert bus_ctrl["faults_applied"] == sim_ctrl["faults_applied"]

    # and the whole run, not only the reactions, is the same bit for bit
    from hil.record.signals import load

    bus_signals = load(out / "signals.npz")
    assert set(bus_signals) == set(signals)
    off = [k for k in signals if not np.array_equal(bus_signals[k], signals[k])]
    assert not off, f"signals differ between hil sim and lock-step: {off}"
