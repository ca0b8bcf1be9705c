"""The compiled lock-step path (hil.compiled) against the Python nodes (hil.app.sim with explicit quantisers):
the same signals bit for bit, for every paper scenario x controller x gain set, every vehicle scenario and a
drive-cycle excerpt (VCU driver robot, field weakening) with every controller, for sensor faults and
parameter events; the envelope limit acted; the fall-backs (and `hil sim` saying so); the batch form
against single runs."""

from __future__ import annotations

import numpy as np
import pytest

from hil.app.sim import Quantisers, simulate, simulate_nodes
from hil.compiled import BatchMember, simulate_batch, simulate_compiled
from hil.config import PlantConfig, Scenario, gain_set, load_plant_config, load_scenario, scenario_names
from hil.control import CONTROLLERS, nominal_model
from hil.errors import DbcError

PAPER = [s for s in scenario_names() if s.startswith("paper-")]
GAINS = ("fair", "paper")


@pytest.fixture(scope="module")
def quantisers() -> Quantisers:
    return Quantisers.from_dbc()


@pytest.fixture(scope="module")
def plant() -> PlantConfig:
    return load_plant_config()


def nodes(scenario, controller, gains, plant_cfg, quantisers):
    return simulate_nodes(scenario, controller, gains, plant_cfg, codec=quantisers.codec)[0]


def assert_identical(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert list(a) == list(b)
    for key in a:
        assert a[key].dtype == b[key].dtype, key
        assert np.array_equal(a[key], b[key]), f"{key}: max |diff| {np.max(np.abs(a[key] - b[key]))}"


def test_paper_scenarios_are_bit_identical(plant, quantisers):
    assert len(PAPER) >= 5
    for name in PAPER:
        scenario = load_scenario(name)
        for controller in CONTROLLERS:
            for gains_name in GAINS:
                gains = gain_set(gains_name)[1]
                compiled = simulate_compiled(scenario, controller, gains, plant)
                assert compiled is not None, (name, controller)
                assert_identical(compiled, nodes(scenario, controller, gains, plant, quantisers))


def test_simulate_dispatches_to_the_compiled_path(plant, monkeypatch):
    scenario = load_scenario("paper-load-step")
    gains = gain_set("fair")[1]
    calls = []
    import hil.compiled

    real = hil.compiled.simulate_compiled
    monkeypatch.setattr(hil.compiled, "simulate_compiled", lambda *a, **k: calls.append(a) or real(*a, **k))
    out = simulate(scenario, "smc-smdo", gains, plant)
    assert len(calls) == 1 and len(out["t"]) == 2000


def _scenario(**extra) -> Scenario:
    base = {"name": "t", "duration_s": 1.2, "speed_ref": [{"t": 0.0, "rpm": 2000}, {"t": 0.8, "rpm": -500}],
            "load_torque": [{"t": 0.3, "nm": 30}]}
    return Scenario.model_validate({**base, **extra})


SENSOR_FAULTS = [
    {"t": 0.1, "kind": "speed-noise", "duration_s": 0.4, "value": 3.0},
    {"t": 0.2, "kind": "speed-offset", "duration_s": 0.5, "value": -20.0},
    {"t": 0.3, "kind": "speed-noise", "duration_s": 0.1, "value": 1.0},  # overlapping draws
    {"t": 0.6, "kind": "speed-stuck", "duration_s": 0.05},
    {"t": 0.9, "kind": "speed-stuck", "duration_s": 0.2},
]
# a Vdc event: the controllers' envelope follows the Vdc INV_Status reports (every 10 ms, after the feedback)
PARAMS = [{"t": 0.25, "inertia_kgm2": 0.17, "vdc_v": 600.0}, {"t": 0.5, "rs_ohm": 0.7, "flux_wb": 0.13}]


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_sensor_faults_and_parameter_events_are_bit_identical(controller, plant, quantisers):
    scenario = _scenario(faults=SENSOR_FAULTS, params=PARAMS)
    gains = gain_set("paper")[1]
    compiled = simulate_compiled(scenario, controller, gains, plant)
    reference = nodes(scenario, controller, gains, plant, quantisers)
    assert_identical(compiled, reference)
    # the faults did act: the recorded measurement is held while the sensor is stuck
    assert np.ptp(reference["speed"][600:650]) > 0.0


VEHICLE = [s for s in scenario_names() if s.startswith("vehicle-")]


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_vehicle_scenarios_are_bit_identical(controller, plant, quantisers):
    assert len(VEHICLE) >= 2
    gains = gain_set("fair")[1]
    for name in VEHICLE:
        scenario = load_scenario(name)
        compiled = simulate_compiled(scenario, controller, gains, plant)
        assert compiled is not None, name
        reference = nodes(scenario, controller, gains, plant, quantisers)
        assert_identical(compiled, reference)
        assert np.max(reference["vehicle_speed"]) > 20.0  # the car was attached and moved


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_cycle_excerpt_is_bit_identical(controller, plant, quantisers):
    """15 s of HWFET on the cycle's battery: the VCU driver robot's request with preview, the car, the
    firmware's torque mode, the DC link sagging under load and the controllers' envelope following it."""
    base = load_scenario("cycle-hwfet")
    scenario = Scenario.model_validate({**base.model_dump(), "duration_s": 15.0})
    assert scenario.dc_source == "battery"
    gains = gain_set("fair")[1]
    compiled = simulate_compiled(scenario, controller, gains, plant)
    assert compiled is not None
    reference = nodes(scenario, controller, gains, plant, quantisers)
    assert_identical(compiled, reference)
    assert reference["vehicle_speed"][-1] > 40.0  # km/h: the robot drove the cycle


def test_the_end_of_a_run_holds_the_nodes_energy_ledger(plant):
    """What a cycle's `energy` object reads: the plant model at the end (state, energy series every 100 ms,
    the parameters after a Vdc event), the same as the nodes leave it; and the DC link did sag."""
    from hil.app.energy import cycle_energy
    from hil.compiled import compiled_run

    base = load_scenario("cycle-hwfet")
    scenario = Scenario.model_validate({**base.model_dump(), "duration_s": 12.35})  # not a whole 100 ms
    gains = gain_set("fair")[1]
    (signals, model), why = compiled_run(scenario, "smc-smdo", gains, plant)
    assert why is None
    reference, plant_node, _ = simulate_nodes(scenario, "smc-smdo", gains, plant)
    ours, theirs = model.energy_series(), plant_node.model.energy_series()
    assert_identical(ours, theirs)
    assert np.array_equal(model.plant.x, plant_node.model.plant.x)
    assert cycle_energy(model, 1.0) == cycle_energy(plant_node.model, 1.0)
    assert np.ptp(theirs["vdc"][1:]) > 1.0  # V: the battery's terminals moved with the load


@pytest.mark.parametrize("load", ["bench", "vehicle"])
def test_the_loop_limits_the_laws_by_the_controllers_envelope(load, plant):
    """The compiled loop's (lo, hi) is NominalModel.iq_limits bit for bit, and below I_max at speed (so the
    equality tests exercise the envelope, not only the clamp to +-I_max)."""
    from hil.compiled.inputs import controller_law
    from hil.compiled.loop import law_limits
    from hil.control import make_controller

    model = nominal_model(plant, load)
    law = controller_law(make_controller("smc-smdo", gain_set("fair")[1], model))
    for rpm in np.linspace(-9000.0, 9000.0, 37):
        assert law_limits(law, float(rpm)) == model.iq_limits(float(rpm))
    lo, hi = model.iq_limits(3000.0)
    assert -plant.inverter.i_max_a < lo < 0.0 < hi < plant.inverter.i_max_a


def test_bus_faults_stay_on_the_nodes(plant):
    scenario = _scenario(faults=[{"t": 0.1, "kind": "drop", "duration_s": 0.1}])
    assert simulate_compiled(scenario, "pi", gain_set("fair")[1], plant) is None


def test_out_of_dbc_range_falls_back_to_the_nodes(plant, quantisers):
    # 500 A of current limit: the command leaves its DBC range, which the nodes' transmit path clamps; the
    # compiled loop stops there and simulate runs the nodes instead
    big = PlantConfig.model_validate({**plant.model_dump(), "inverter": {"i_max_a": 500.0}})
    scenario = _scenario()
    gains = gain_set("paper")[1]
    assert simulate_compiled(scenario, "smc-sign", gains, big) is None
    assert_identical(simulate(scenario, "smc-sign", gains, big), nodes(scenario, "smc-sign", gains, big, quantisers))


def test_nominal_plant_keeps_the_controller_and_firmware_tuned(plant, quantisers):
    """A true machine that differs from the nominal one from t = 0 equals a parameter event at t = 0."""
    drifted = PlantConfig.model_validate({**plant.model_dump(), "mechanics": {"inertia_kgm2": 0.15},
                                          "motor": {**plant.motor.model_dump(), "rs_ohm": 0.6}})
    gains = gain_set("fair")[1]
    event = _scenario(params=[{"t": 0.0, "inertia_kgm2": 0.15, "rs_ohm": 0.6}])
    assert_identical(simulate_compiled(_scenario(), "smc-smdo", gains, drifted, nominal_cfg=plant),
                     nodes(event, "smc-smdo", gains, plant, quantisers))


def test_batch_members_equal_their_single_runs(plant):
    fair, paper = gain_set("fair")[1], gain_set("paper")[1]
    drifted = PlantConfig.model_validate({**plant.model_dump(), "mechanics": {"inertia_kgm2": 0.06}})
    members = [
        BatchMember(_scenario(), "pi", fair, plant),
        BatchMember(_scenario(faults=SENSOR_FAULTS), "smc-smdo", paper, plant),
        BatchMember(_scenario(params=PARAMS), "smc-sign", fair, drifted, nominal_cfg=plant),
        BatchMember(_scenario(faults=[{"t": 0.1, "kind": "drop", "duration_s": 0.1}]), "pi", fair, plant),
        BatchMember(_scenario(load_torque=[{"t": 0.4, "nm": 55}]), "smc-sat", paper, drifted),
    ]
    batch = simulate_batch(members)
    assert batch[3] is None  # bus faults: not for the compiled loop
    for member, result in zip(members, batch):
        if result is None:
            continue
        single = simulate_compiled(member.scenario, member.controller, member.gains, member.plant_cfg,
                                   member.nominal_cfg)
        assert_identical(result, single)
    assert not np.array_equal(batch[0]["speed"], batch[4]["speed"])


def test_hil_sim_says_which_path_ran(capsys):
    import json

    from hil.cli.main import main

    assert main(["sim", "paper-load-step", "-c", "pi", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["sim_path"] == "compiled"
    assert main(["sim", "drill-command-faults", "-c", "pi", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sim_path"] == "nodes" and "bus faults" in out["sim_path_reason"]
    assert out["reactions"]["plant_safe_cycles"]  # the nodes' reactions are reported
    assert main(["sim", "drill-command-faults", "-c", "pi"]) == 0
    assert "(Python nodes: the scenario injects bus faults" in capsys.readouterr().out


def test_out_of_range_names_the_signal_and_time(plant):
    from hil.compiled import build_inputs, run_checked

    big = PlantConfig.model_validate({**plant.model_dump(), "inverter": {"i_max_a": 500.0}})
    inp = build_inputs(_scenario(), "smc-sign", gain_set("paper")[1], big)
    expected = r"MCU_CurrentCmd: signal CurrentCmd_IqRef left its DBC range at t = 0\.000 s"
    with pytest.raises(DbcError, match=expected):
        run_checked(inp)
