"""A rogue node that knows the protocol (valid CRC, next alive counter after each genuine frame) against a
live pair (issue 11): detected within 3 cycles, counted and logged, never acted on beyond the detection
window, the plant in SAFE. The rogue is `hil fault spoof-valid`; what it did is read back from the plant's
CAN log with cantools, independently of the daemons' own accounts."""

from __future__ import annotations

import json
from pathlib import Path

import cantools
import numpy as np
import pytest

from tests.integration.conftest import wait_for
from tests.integration.test_bus_silence import _plant_t0

pytestmark = [pytest.mark.bus, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
DB = cantools.database.load_file(str(ROOT / "dbc" / "hil_ev.dbc"), strict=True)
CYCLE_S = 1e-3
SLACK_S = 0.002
SAFE = 2  # INV_Status / record state  # host jitter between a frame's log stamp and the plant's node time


def _args(bus: str, tmp: Path, node: str) -> list[str]:
    return ["--bus", bus, "--stats", str(tmp / f"{node}.json"), "--can-log", str(tmp / f"{node}.log"),
            "--signals", str(tmp / f"{node}.npz")]


def _log(path: Path, name: str) -> list[tuple[float, dict]]:
    """(stamp, decoded) of every frame of ``name`` in a candump-format log."""
    fid = DB.get_message_by_name(name).frame_id
    out = []
    for line in path.read_text().splitlines():
        stamp, _chan, frame = line.split()[:3]
        ident, data = frame.split("#")
        if int(ident, 16) == fid:
            out.append((float(stamp.strip("()")), DB.decode_message(fid, bytes.fromhex(data), decode_choices=False)))
    return out


def _run(daemons, bus: str, tmp: Path, message: str, after: int, count: int) -> tuple[dict, dict]:
    # the rogue listens first and lets ``after`` genuine frames pass, so it acts mid-scenario whatever the
    # start-up times of the processes
    rogue = daemons.start("fault", "spoof-valid", "--bus", bus, "--message", message, "--after", str(after),
                          "--duration", "60", "--count", str(count))
    wait_for(lambda: "listening" in daemons.stderr("fault"), 60, "the rogue node's start")
    ctrl = daemons.start("ctrl", *_args(bus, tmp, "ctrl"), "--controller", "smc-smdo")
    plant = daemons.start("plant", *_args(bus, tmp, "plant"), "--scenario", "paper-load-step",
                          "--started-file", str(tmp / "started"))
    assert plant.wait(90) == 0, daemons.stderr("plant")
    daemons.stop(rogue)
    daemons.stop(ctrl)
    return json.loads((tmp / "plant.json").read_text()), json.loads((tmp / "ctrl.json").read_text())


@pytest.mark.timeout(150)
def test_a_valid_crc_spoofer_of_the_command_is_detected_refused_and_the_plant_goes_safe(daemons, bus_spec,
                                                                                          tmp_path):
    plant, ctrl = _run(daemons, bus_spec, tmp_path, "MCU_CurrentCmd", after=800, count=300)
    # the plant's cycle 0 on the wall clock, from its own frames in its log (the started file is written
    # before its real-time set-up: tens of ms early under load)
    t0 = _plant_t0(_log(tmp_path / "plant.log", "INV_Feedback"), _log(tmp_path / "plant.log", "INV_Status"))
    cmds = _log(tmp_path / "plant.log", "MCU_CurrentCmd")
    rogue = [t for t, v in cmds if v["CurrentCmd_IqRef"] == pytest.approx(-40.0)]
    assert rogue, "the rogue's frames are not in the plant's CAN log"
    t_rogue = rogue[0] - t0
    assert 0.2 < t_rogue < 1.9, f"the rogue started at {t_rogue:.3f} s, outside the scenario"
    # detected within 3 cycles: the controller sees its own ID on the bus at once (FAULT, and a zero command
    # that repeats the rogue's counter), the plant that frame turning REPEATED right after the rogue's. (The
    # plant's clock is the one the log stamps are read against; the controller's starts at its first
    # feedback, tens of ms off under load.)
    assert ctrl["intrusions"] and "own ID" in ctrl["intrusions"][0]["text"], ctrl["events"]
    assert plant["intrusions"] and "MCU_CurrentCmd" in plant["intrusions"][0]["text"], plant["events"]
    t_found = plant["intrusions"][0]["t"]
    assert t_rogue - SLACK_S <= t_found <= t_rogue + 3 * CYCLE_S + SLACK_S, (t_rogue, plant["intrusions"])
    assert plant["intrusion_frames"]["MCU_CurrentCmd"] > 0
    # the plant SAFE at its detection, within 3 cycles of the first rogue frame
    t_safe = [t for t in plant["safe_state_entries_s"] if t >= t_rogue - SLACK_S]
    assert t_safe and t_safe[0] <= t_rogue + 3 * CYCLE_S + SLACK_S, (t_rogue, plant["safe_state_entries_s"])
    # never applied beyond the detection window: the rogue's -40 A drives the machine (RUN rows) in at most
    # 3 cycles (measured 0 in 4 of 4 runs at load 2-8)
    with np.load(tmp_path / "plant.npz") as rec:
        iq_ref, state = rec["iq_ref"], rec["inv_state"]
    assert int(np.sum(np.isclose(iq_ref, -40.0))) <= 3
    k_safe = int(round(t_safe[0] / CYCLE_S))
    # (row k_safe is recorded with the state the cycle started in; SAFE from the next row on)
    assert np.all(state[k_safe + 1:k_safe + 200] == SAFE), "the plant left SAFE while the rogue was sending"


@pytest.mark.timeout(150)
def test_a_valid_crc_spoofer_of_the_speed_request_is_detected_at_once_by_the_plant(daemons, bus_spec, tmp_path):
    plant, ctrl = _run(daemons, bus_spec, tmp_path, "VCU_SpeedRequest", after=80, count=30)
    t0 = float((tmp_path / "started").read_text())
    reqs = _log(tmp_path / "plant.log", "VCU_SpeedRequest")
    rogue = [t for t, v in reqs if v["SpeedReq_Speed"] == pytest.approx(500.0)]
    assert rogue, "the rogue's VCU_SpeedRequest frames were not logged by the plant"
    t_rogue = rogue[0] - t0
    assert plant["intrusions"] and "VCU_SpeedRequest" in plant["intrusions"][0]["text"]
    assert plant["intrusions"][0]["t"] <= t_rogue + 3 * CYCLE_S + SLACK_S
    assert plant["own_id_frames_from_bus"] == len(rogue) == plant["intrusion_frames"]["VCU_SpeedRequest"]
    with np.load(tmp_path / "plant.npz") as rec:
        state = rec["inv_state"]
    k_found = int(plant["intrusions"][0]["t"] / CYCLE_S)
    assert state[k_found + 1] == SAFE, "the plant was not SAFE in the cycle after the detection"
    # the controller took the rogue's 500 rpm at most until the next genuine request repeated its counter (one
    # request period: measured 7-9 cycles), while the plant was already SAFE and acted on none of its commands
    assert ctrl["intrusions"] and "VCU_SpeedRequest" in ctrl["intrusions"][0]["text"]
    with np.load(tmp_path / "ctrl.npz") as rec:
        took = int(np.sum(np.isclose(rec["speed_ref"], 500.0)))
    assert took <= 10 + 1, f"{took} controller cycles on the rogue's speed request"
