"""Lock-step over a real bus reproduces the in-process simulation (`hil sim`) for every controller.

Both daemons run as processes (`hil run --lockstep`, via :func:`hil.app.runner.run`) and exchange real frames;
the in-process simulation runs the same plant and controller code with the same DBC quantisation and the
same one-cycle timing. The two must agree: signals to 1e-9 (today they are bit-identical), metrics equal.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.integration.conftest import CONTROLLERS

SIGNAL_TOL = 1e-9

pytestmark = [pytest.mark.bus, pytest.mark.timeout(60)]


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_lockstep_over_bus_reproduces_sim(controller, lockstep_run, sim_reference, scenario):
    run = lockstep_run(controller)
    sim_signals, sim_metrics = sim_reference(controller)
    assert run.result["mode"] == "lockstep"
    bus_signals = run.signals

    n = round(scenario.duration_s * 1000)
    assert len(sim_signals["t"]) == n
    assert set(bus_signals) == set(sim_signals)
    worst = {}
    for key, ref in sim_signals.items():
        got = bus_signals[key]
        assert got.shape == ref.shape, f"{key}: {got.shape} over the bus, {ref.shape} in-process"
        assert np.all(np.isfinite(got)), f"{key}: non-finite values over the bus"
        worst[key] = float(np.max(np.abs(got - ref))) if len(ref) else 0.0
    off = {k: v for k, v in worst.items() if not v <= SIGNAL_TOL}
    assert not off, f"{controller}: signals differ from hil sim by more than {SIGNAL_TOL:g}: {off}"

    bus_metrics = run.result["metrics"]
    assert set(bus_metrics) == set(sim_metrics)
    for key, ref in sim_metrics.items():
        got = bus_metrics[key]
        if ref is None:
            assert got is None, f"{key}: {got} over the bus, None in-process"
        else:
            assert got is not None and math.isclose(got, ref, rel_tol=0, abs_tol=1e-9), \
                f"{controller}: metric {key} = {got} over the bus, {ref} in-process"

    # and the lock-step run was lossless: every cycle answered, no E2E trouble, no supervision trips
    plant, ctrl = run.stats("plant"), run.stats("ctrl")
    assert plant["result"] == "completed" and plant["cycles"] == n
    assert plant["stale_command_cycles"] == 0
    # n answers, and the stand-by command after the plant announced the scenario's end (in its own slot)
    assert plant["e2e"] == {"ok": n + 1, "repeated": 0, "wrong_sequence": 0, "error": 0}
    assert plant["safe_state_entries_s"] == [] and ctrl["faults_s"] == []
    assert ctrl["e2e"]["repeated"] == ctrl["e2e"]["wrong_sequence"] == ctrl["e2e"]["error"] == 0
    assert ctrl["feedback_frames"] == n
    assert run.result["timing"]["frames_lost"] == 0
    # a lock-step run has no bus load: it runs as fast as the pair answers, not at the DBC's cycle times
    assert run.result["timing"]["bus_load_pct"] is None


def test_lockstep_fd_over_bus_equals_sim_bit_for_bit(new_bus_spec, tmp_path, scenario):
    """The CAN FD profile (dbc/hil_ev_fd.dbc) over the bus: FD frames with the bit-rate switch, every one
    checked (counter +1, CRC) by a codec of the FD DBC, and the run equals `hil sim` exactly."""
    from hil.app.runner import RunOptions, run
    from hil.app.sim import Quantisers, simulate
    from hil.canbus.codec import FD_DBC, Codec
    from hil.config import gain_set, load_plant_config
    from hil.record.canlog import read_log

    result = run(RunOptions(scenario=scenario, controller="smc-smdo", bus=new_bus_spec(), lockstep=True,
                            out=tmp_path, rrd=False, fd=True))
    assert result["can"]["fd"] and result["can"]["data_bps"] == 5_000_000
    assert result["can"]["worst_case_load_pct"] < 30
    assert result["timing"]["bus_load_pct"] is None
    from hil.record.signals import load

    bus_signals = load(tmp_path / "signals.npz")
    sim = simulate(scenario, "smc-smdo", gain_set(None)[1], load_plant_config(None), Quantisers.from_dbc(FD_DBC))
    assert set(bus_signals) == set(sim)
    differ = [k for k in sim if not np.array_equal(bus_signals[k], sim[k])]
    assert not differ, f"FD lock-step differs from hil sim in {differ}"

    codec = Codec(FD_DBC)
    frames = list(read_log(tmp_path / "bus.log"))
    assert len(frames) > 2 * round(scenario.duration_s * 1000)
    last: dict[str, int] = {}
    for m in frames:
        assert m.is_fd and m.bitrate_switch, m
        d = codec.decode(m)
        assert d is not None and d.dlc_ok and d.crc_ok, m
        if d.name in last:
            assert d.counter == (last[d.name] + 1) % 16, f"{d.name}: counter {last[d.name]} -> {d.counter}"
        last[d.name] = d.counter
    assert {"MCU_CurrentCmd", "INV_Feedback", "MCU_Status"} <= set(last)
