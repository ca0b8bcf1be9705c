"""A 120 s excerpt of a drive cycle, lock-step over the bus (both daemons as processes), equals `hil sim` of the
same excerpt bit for bit (issue 9 item 9).

The excerpt is a scenario file (``cycle_start_s`` + ``duration_s``, README "Drive cycles") handed to the
daemons by path, as a user would: WLTC from its standstill at 1478 s, into the extra-high phase where the
drive runs at its voltage envelope (field weakening, 100+ km/h) and the ideal driver leaves the band.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = [pytest.mark.bus, pytest.mark.slow, pytest.mark.timeout(600)]

EXCERPT = {"cycle": "wltc", "load": "vehicle", "cycle_preview_s": 0.2, "cycle_start_s": 1478.0,
           "duration_s": 120.0, "metrics": {"steady_window_s": 1.0}}


def test_a_120_s_cycle_excerpt_lockstep_over_the_bus_equals_hil_sim(new_bus_spec, tmp_path) -> None:
    from hil.app.runner import RunOptions, run
    from hil.app.sim import simulate
    from hil.config import gain_set, load_plant_config, load_scenario
    from hil.cycles import scenario_cycle_metrics
    from hil.record.signals import load

    path = tmp_path / "wltc-excerpt.yaml"
    path.write_text(json.dumps(EXCERPT), encoding="utf-8")  # JSON is YAML
    scenario = load_scenario(path)
    out = tmp_path / "run"
    result = run(RunOptions(scenario=scenario, scenario_arg=str(path), controller="smc-smdo",
                            bus=new_bus_spec(), lockstep=True, out=out, rrd=False, twin=False))
    assert result["mode"] == "lockstep"
    bus = load(out / "signals.npz")
    cfg = load_plant_config()
    sim = simulate(scenario, "smc-smdo", gain_set(None)[1], cfg)

    n = 120_000
    assert len(sim["t"]) == n and set(bus) == set(sim)
    differ = [key for key in sim if not np.array_equal(bus[key], sim[key])]
    assert not differ, f"signals differ from hil sim: {differ}"
    # the excerpt is the cycle's stretch [1478, 1598] s, and it reached the envelope-limited extra-high phase
    assert sim["vehicle_speed"].max() > 100.0
    assert scenario_cycle_metrics(scenario, cfg, bus) == scenario_cycle_metrics(scenario, cfg, sim)
    assert scenario_cycle_metrics(scenario, cfg, bus)["window_s"] == [1478.0, 1598.0]
    assert result["cycle"] == scenario_cycle_metrics(scenario, cfg, sim)  # `hil run --json`'s cycle object
    plant = json.loads((out / "plant.json").read_text())
    assert plant["result"] == "completed" and plant["cycles"] == n
    # n answers and the stand-by command after the plant announced the scenario's end (issue 10 item 4)
    assert plant["e2e"] == {"ok": n + 1, "repeated": 0, "wrong_sequence": 0, "error": 0}
    assert plant["safe_state_entries_s"] == []
    assert result["timing"]["frames_lost"] == 0
