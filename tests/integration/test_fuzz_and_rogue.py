"""A rogue third node on the live bus: fuzzing, spoofing, flooding. Both daemons stay up, count what they
reject, never act on it, and finish the scenario."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import cantools

from tests.integration.conftest import DBC_PATH, wait_for

pytestmark = pytest.mark.bus
DB = cantools.database.load_file(str(DBC_PATH))


def _args(bus: str, tmp: Path, node: str) -> list[str]:
    return ["--bus", bus, "--stats", str(tmp / f"{node}.json"), "--can-log", str(tmp / f"{node}.log"),
            "--signals", str(tmp / f"{node}.npz")]


def _run_with_rogue(daemons, bus: str, tmp: Path, *rogue: str) -> tuple[dict, dict, int]:
    ctrl = daemons.start("ctrl", *_args(bus, tmp, "ctrl"), "--controller", "smc-smdo")
    plant = daemons.start("plant", *_args(bus, tmp, "plant"), "--scenario", "paper-load-step",
                          "--started-file", str(tmp / "started"))
    # the rogue starts once the plant runs its scenario (frames while it waits for its peer are logged and
    # counted by the bus, not judged by the node), whatever the start-up times under load
    wait_for(lambda: (tmp / "started").exists(), 60, "the plant's start")
    fault = daemons.start("fault", *rogue, "--bus", bus)
    assert plant.wait(90) == 0, daemons.stderr("plant")
    rc_fault = fault.wait(30)
    assert daemons.stop(ctrl) == 0, daemons.stderr("ctrl")
    return (json.loads((tmp / "plant.json").read_text()), json.loads((tmp / "ctrl.json").read_text()),
            rc_fault)


@pytest.mark.timeout(120)
def test_fuzzed_frames_are_counted_and_ignored_and_both_daemons_finish(daemons, bus_spec, tmp_path) -> None:
    plant, ctrl, rc = _run_with_rogue(daemons, bus_spec, tmp_path, "fuzz", "--count", "3000", "--rate", "2000",
                                      "--duration", "1.5", "--delay", "0.2", "--seed", "7")
    assert rc == 0, daemons.stderr("fault")
    assert plant["result"] == "completed" and plant["cycles"] == 2000
    assert ctrl["result"].startswith("stopped by SIGTERM")
    assert plant["unknown_frames"] > 0 and ctrl["unknown_frames"] > 0
    assert plant["e2e"]["error"] > 0 and ctrl["e2e"]["error"] > 0  # garbage on our own IDs: rejected
    # fuzz on the plant's own IDs is a second transmitter (issue 11): counted, an intrusion event, and the
    # inverter's safe reaction, not acted on; the loop kept running (every cycle simulated, see above)
    if plant["own_id_frames_from_bus"]:
        assert plant["intrusions"] and "own ID" in plant["intrusions"][0]["text"], plant["events"]
        # the own-ID frames, by name; conflicts on received messages while the intruder is known count too
        # (e.g. a fuzz frame on MCU_CurrentCmd with a matching CRC), under their own message's name
        own = {m.name for m in DB.messages if set(m.senders) & {"PLANT", "VCU"}}
        assert sum(n for name, n in plant["intrusion_frames"].items() if name in own) \
            == plant["own_id_frames_from_bus"], plant["intrusion_frames"]
        assert plant["safe_state_entries_s"], "an intrusion without the safe reaction"


@pytest.mark.timeout(120)
def test_spoofed_commands_with_a_bad_crc_are_never_acted_on(daemons, bus_spec, tmp_path) -> None:
    # the spoofer sends MCU_CurrentCmd frames of its own (initial values = zero current, bad CRC) at 2 kHz
    plant, _ctrl, rc = _run_with_rogue(daemons, bus_spec, tmp_path, "spoof", "--count", "4000", "--rate",
                                       "2000", "--duration", "2.0", "--delay", "0.2")
    assert rc == 0, daemons.stderr("fault")
    assert plant["e2e"]["error"] > 500
    with np.load(tmp_path / "plant.npz") as rec:
        iq_ref, state = rec["iq_ref"], rec["inv_state"]
    running = state == 1
    # while running, every applied command is the controller's (a zero spoof would have shown as iq_ref 0
    # at 3000 rpm, where holding speed needs ~2 A and the load step ~48 A)
    # (the rogue on the controller's own ID is a second transmitter: FAULT while it sends, so the plant may
    # stay SAFE through the rest of the run; a SAFE cycle applies nothing)
    late = iq_ref[1100:][running[1100:]]
    assert late.size == 0 or np.mean(late > 30.0) > 0.9
    # a third node on the controller's own ID is a second transmitter: counted as an intrusion
    ctrl = _ctrl
    if ctrl.get("own_id_frames_from_bus"):
        assert ctrl["intrusions"] and sum(ctrl["intrusion_frames"].values()) >= 1
