"""The plugin controller of tests/plugins/toy_controller.py in a lock-step run over the bus: `hil run` hands the
plugin on to the daemons it starts (they are processes: what this one registered must reach them), and the run
equals `hil sim` of the same controller sample for sample (issue 8, item 4)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.plugins import TOY, gains_file_with_toy, isolated_registry

pytestmark = [pytest.mark.bus, pytest.mark.timeout(90)]


def test_toy_controller_lockstep_over_the_bus_equals_hil_sim(bus_spec, tmp_path, scenario):
    from hil.app.runner import RunOptions, run
    from hil.app.sim import simulate
    from hil.config import gain_set, load_plant_config
    from hil.plugins import load_plugins

    with isolated_registry():
        gains_file = gains_file_with_toy(tmp_path / "gains.yaml")
        load_plugins([str(TOY)], environ=False)
        result = run(RunOptions(scenario=scenario, controller="toy-pi", gains_file=gains_file, bus=bus_spec,
                                lockstep=True, rrd=False, out=tmp_path / "run"))
        sim = simulate(scenario, "toy-pi", gain_set(None, gains_file)[1], load_plant_config(None))
    from hil.record.signals import load

    bus = load(tmp_path / "run" / "signals.npz")
    assert result["controller"] == "toy-pi" and result["mode"] == "lockstep"
    assert len(sim["t"]) == round(scenario.duration_s * 1000)
    for key in ("speed", "iq", "iq_ref", "speed_ref"):
        assert np.array_equal(bus[key], sim[key]), key
    assert np.ptp(sim["iq_ref"]) > 10.0
    # the controller process ran the plugin's controller (its own stats say so), losslessly
    ctrl = json.loads((tmp_path / "run" / "ctrl.json").read_text())
    assert ctrl["controller"] == "toy-pi"
    assert result["timing"]["frames_lost"] == 0
