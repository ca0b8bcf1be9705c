"""A rogue node that knows the protocol (valid CRC, next alive counter after each genuine frame) against a
live pair (issue 11): detected (an intrusion event and a counter) within 3 cycles of the victim message,
the spoofed value never acted on beyond the detection, the plant in SAFE. The rogue is
`hil fault spoof-valid`.

Everything is counted in cycles, never in milliseconds, so the tests hold on a loaded machine: a receiver's
CAN log lists what it received in the order it judged it, interleaved with what it sent. The rogue's frames
(its spoofed value) and the victim's genuine frames are told apart by decoding them with cantools; the frame
a finding was made on is the one the receiver names (counter and payload) and is looked up in that log; the
cycles between are the victim's genuine frames (one per cycle of the message) and, for what was applied,
the receiver's own cycles (the plant: the slots its INV_Feedback frames name, Fb_Slot; the controller:
its speed-loop steps, one per INV_Feedback it handled).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cantools
import numpy as np
import pytest

pytestmark = [pytest.mark.bus, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
DB = cantools.database.load_file(str(ROOT / "dbc" / "hil_ev.dbc"), strict=True)
WINDOW_CYCLES = 3  # the acceptance: detected within 3 cycles of the victim message
RUN, SAFE = 1, 2  # INV_Status / record state
INTRUSION_BIT = 1 << 6  # InvSt_Faults (the DBC's comment)
CYCLE_S = 1e-3


@dataclass(frozen=True)
class Entry:
    """One line of a candump-format log, in the order the node wrote it."""

    stamp: float
    frame_id: int
    data: bytes
    received: bool

    def decoded(self) -> dict:
        return DB.decode_message(self.frame_id, self.data, decode_choices=False)


def _log(path: Path) -> list[Entry]:
    out = []
    for line in path.read_text().splitlines():
        parts = line.split()
        ident, _, data = parts[2].partition("#")
        out.append(Entry(float(parts[0].strip("()")), int(ident, 16), bytes.fromhex(data), parts[-1] == "R"))
    return out


def _id(name: str) -> int:
    return DB.get_message_by_name(name).frame_id


def _args(bus: str, tmp: Path, node: str) -> list[str]:
    return ["--bus", bus, "--stats", str(tmp / f"{node}.json"), "--can-log", str(tmp / f"{node}.log"),
            "--signals", str(tmp / f"{node}.npz")]


def _run(daemons, bus: str, tmp: Path, message: str, after: int, count: int) -> tuple[dict, dict]:
    # the rogue listens first and lets ``after`` genuine frames pass, so it acts mid-scenario whatever the
    # start-up times of the processes
    from tests.integration.conftest import wait_for

    rogue = daemons.start("fault", "spoof-valid", "--bus", bus, "--message", message, "--after", str(after),
                          "--duration", "60", "--count", str(count))
    wait_for(lambda: "listening" in daemons.stderr("fault"), 60, "the rogue node's start")
    ctrl = daemons.start("ctrl", *_args(bus, tmp, "ctrl"), "--controller", "smc-smdo")
    plant = daemons.start("plant", *_args(bus, tmp, "plant"), "--scenario", "paper-load-step")
    assert plant.wait(90) == 0, daemons.stderr("plant")
    daemons.stop(rogue)
    daemons.stop(ctrl)
    return json.loads((tmp / "plant.json").read_text()), json.loads((tmp / "ctrl.json").read_text())


@dataclass
class Window:
    """The receiver's log around a spoof of ``message``: the first rogue frame, the frame the receiver found
    the intruder on, and what lies between."""

    log: list[Entry]
    first_rogue: int  # index in the log
    found: int  # index in the log
    genuine_cycles: int  # genuine frames of the victim message after the first rogue one, up to the finding

    def between(self, name: str, *, received: bool) -> list[Entry]:
        return [e for e in self.log[self.first_rogue:self.found + 1]
                if e.frame_id == _id(name) and e.received == received]


def _window(log: list[Entry], finding: dict, message: str, is_rogue) -> Window:
    victim = [(i, e) for i, e in enumerate(log) if e.received and e.frame_id == _id(message)]
    rogue = [i for i, e in victim if is_rogue(e.decoded())]
    assert rogue, f"the rogue's {message} frames are not in the receiver's CAN log"
    assert finding["message"] == message, finding
    # the frame it names: its payload and receive stamp (the log writes stamps to the µs)
    hits = [i for i, e in victim if i >= rogue[0] and e.data.hex() == finding["data"]
            and abs(e.stamp - finding["rx_stamp"]) < 2e-6]
    assert hits, f"the frame the intruder was found on is not in the log after its first frame: {finding}"
    genuine = sum(1 for i, e in victim if rogue[0] < i <= hits[0] and not is_rogue(e.decoded()))
    return Window(log, rogue[0], hits[0], genuine)


def _assert_plant_safe_after(plant: dict, log: list[Entry], found: int, state: np.ndarray) -> int:
    """The plant SAFE at its finding (entered then, or already: a command timeout while the controller,
    seeing its own ID, sends only zero commands the rogue's frames contest): on the bus, the first INV_Status
    it sent after the frame it found the intruder on says SAFE with the intrusion bit; in its record, SAFE
    from the cycle after the finding's for 200 cycles (row k holds the state cycle k started in). Returns
    the finding's cycle."""
    status = [e.decoded() for e in log[found:] if not e.received and e.frame_id == _id("INV_Status")]
    assert status and status[0]["InvSt_State"] == SAFE and status[0]["InvSt_Faults"] & INTRUSION_BIT, status[:1]
    k_found = int(round(plant["intrusions"][0]["t"] / CYCLE_S))  # the cycle it was handled in
    assert np.all(state[k_found + 1:k_found + 200] == SAFE), (k_found, plant["safe_state_entries_s"])
    return k_found


def _plant_cycles(log: list[Entry], start: int, stop: int) -> int:
    """The plant's cycles over ``log[start:stop]``: from the slot of the last INV_Feedback it sent before
    ``start`` to that of the last one before ``stop`` (``Fb_Slot``, k mod 16: skipped slots count too)."""
    fb = [(i, int(e.decoded()["Fb_Slot"])) for i, e in enumerate(log[:stop])
          if not e.received and e.frame_id == _id("INV_Feedback")]
    before = [slot for i, slot in fb if i < start]
    inside = [slot for i, slot in fb if i >= start]
    cycles, prev = 0, before[-1] if before else None
    for slot in inside:
        cycles += (slot - prev) % 16 if prev is not None else 1
        prev = slot
    return cycles


@pytest.mark.timeout(150)
def test_a_valid_crc_spoofer_of_the_command_is_detected_refused_and_the_plant_goes_safe(daemons, bus_spec,
                                                                                          tmp_path):
    plant, ctrl = _run(daemons, bus_spec, tmp_path, "MCU_CurrentCmd", after=800, count=300)
    log = _log(tmp_path / "plant.log")
    fb = [i for i, e in enumerate(log) if not e.received and e.frame_id == _id("INV_Feedback")]
    spoofed = lambda v: v["CurrentCmd_IqRef"] == pytest.approx(-40.0)  # noqa: E731  (the rogue's default)
    assert plant["intrusions"], plant["events"]
    w = _window(log, plant["intrusions"][0], "MCU_CurrentCmd", spoofed)
    assert fb[0] < w.first_rogue < fb[-1], "the rogue did not act inside the scenario"
    # detected within 3 cycles of the victim message, and counted: by the plant (a second answer to one
    # feedback: on the rogue's first frame), and by the controller, which sees its own ID on the bus (FAULT,
    # and a zero command) on that frame too
    assert w.genuine_cycles <= WINDOW_CYCLES, (w.genuine_cycles, plant["intrusions"][0])
    assert plant["intrusion_frames"]["MCU_CurrentCmd"] > 0
    assert ctrl["intrusions"] and "own ID" in ctrl["intrusions"][0]["text"], ctrl["events"]
    cw = _window(_log(tmp_path / "ctrl.log"), ctrl["intrusions"][0], "MCU_CurrentCmd", spoofed)
    assert cw.found == cw.first_rogue and cw.genuine_cycles == 0, ctrl["intrusions"][0]
    # never applied beyond the detection: the rogue's -40 A drives the machine (RUN rows) at most in the
    # plant's cycles from its first frame to the finding (every INV_Feedback sent between, and the slots the
    # plant skipped there, from their Fb_Slot: they simulate the latched command too)
    cycles = _plant_cycles(log, w.first_rogue, w.found + 1)
    with np.load(tmp_path / "plant.npz") as rec:
        iq_ref, state = rec["iq_ref"], rec["inv_state"]
    applied = int(np.sum(np.isclose(iq_ref, -40.0) & (state == RUN)))
    assert applied <= cycles, (applied, cycles, w.genuine_cycles)
    # SAFE from the finding on, and the rogue's value never in a RUN row after it
    k_safe = _assert_plant_safe_after(plant, log, w.found, state)
    assert not np.any(np.isclose(iq_ref[k_safe + 1:], -40.0) & (state[k_safe + 1:] == RUN))
    print(f"command spoof: found after {w.genuine_cycles} genuine cycles, -40 A applied in {applied} of "
          f"{cycles} plant cycles before the finding")


@pytest.mark.timeout(150)
def test_a_valid_crc_spoofer_of_the_speed_request_is_detected_and_never_acted_on_beyond_the_window(daemons, bus_spec,
                                                                                                 tmp_path):
    plant, ctrl = _run(daemons, bus_spec, tmp_path, "VCU_SpeedRequest", after=80, count=30)
    spoofed = lambda v: v["SpeedReq_Speed"] == pytest.approx(500.0)  # noqa: E731  (the rogue's default)
    # the plant: its own ID from the bus, found on the rogue's first frame (0 cycles), every frame counted
    plant_log = _log(tmp_path / "plant.log")
    assert plant["intrusions"] and "own ID" in plant["intrusions"][0]["text"], plant["events"]
    pw = _window(plant_log, plant["intrusions"][0], "VCU_SpeedRequest", spoofed)
    assert pw.found == pw.first_rogue and pw.genuine_cycles == 0
    rogue_seen = sum(1 for e in plant_log if e.received and e.frame_id == _id("VCU_SpeedRequest"))
    assert plant["own_id_frames_from_bus"] == rogue_seen == plant["intrusion_frames"]["VCU_SpeedRequest"]
    with np.load(tmp_path / "plant.npz") as rec:
        _assert_plant_safe_after(plant, plant_log, pw.found, rec["inv_state"])
    # the controller (the message's receiver): found within 3 cycles of VCU_SpeedRequest (10 ms each),
    # counted, and the rogue's 500 rpm taken only by the speed-loop steps before the finding (one per
    # INV_Feedback it handled between the rogue's first frame and the finding)
    assert ctrl["intrusions"], ctrl["events"]
    cw = _window(_log(tmp_path / "ctrl.log"), ctrl["intrusions"][0], "VCU_SpeedRequest", spoofed)
    assert cw.genuine_cycles <= WINDOW_CYCLES, (cw.genuine_cycles, ctrl["intrusions"][0])
    assert ctrl["intrusion_frames"]["VCU_SpeedRequest"] > 0
    steps = len(cw.between("INV_Feedback", received=True))
    with np.load(tmp_path / "ctrl.npz") as rec:
        took = int(np.sum(np.isclose(rec["speed_ref"], 500.0)))
    assert took <= steps, f"{took} speed-loop steps on the rogue's request, {steps} feedbacks before the finding"
    print(f"speed-request spoof: the controller found it after {cw.genuine_cycles} genuine request cycles, "
          f"took 500 rpm in {took} of {steps} steps before the finding")
