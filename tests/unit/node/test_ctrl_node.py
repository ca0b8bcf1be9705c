"""The controller's protocol node with a fake plant and injected time: no bus, no process, no clock.

Frames are built with the DBC's encoder and judged by decoding with cantools straight from the DBC.
"""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest

from hil.canbus.codec import Codec
from hil.config import gain_set, load_plant_config
from hil.control import make_controller, nominal_model
from hil.node.ctrl import ControllerState, CtrlNode

ROOT = Path(__file__).resolve().parents[3]
DB = cantools.database.load_file(str(ROOT / "dbc" / "hil_ev.dbc"), strict=True)
CYCLE = 1e-3
TIMEOUT = 5e-3
IDS = {name: DB.get_message_by_name(name).frame_id for name in
       ("MCU_CurrentCmd", "MCU_Status", "MCU_Timing", "MCU_Diag")}


def decode(msg):
    return DB.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)


def of(frames, name):
    return [decode(m) for m in frames if m.arbitration_id == IDS[name]]


class FakePlant:
    """INV_Feedback and VCU_SpeedRequest frames from the DBC's encoders."""

    def __init__(self, codec: Codec) -> None:
        self.fb = codec.encoder("INV_Feedback")
        self.req = codec.encoder("VCU_SpeedRequest")
        self.slot = 0

    def feedback(self, speed: float = 900.0, slot: int | None = None, **kw):
        """The next INV_Feedback; its Fb_Slot counts on by one per frame (a plant that skips no slot)."""
        slot, self.slot = (self.slot if slot is None else slot), (self.slot if slot is None else slot) + 1
        return self.fb.encode({"Fb_Speed": speed, "Fb_Iq": 3.0, "Fb_Id": 0.0, "Fb_Slot": slot % 16}, **kw)

    def request(self, rpm: float = 1000.0):
        return self.req.encode({"SpeedReq_Speed": rpm, "SpeedReq_Enable": 1})


@pytest.fixture()
def rig():
    codec = Codec()
    cfg = load_plant_config()
    _, gains = gain_set(None)
    node = CtrlNode(make_controller("pi", gains, nominal_model(cfg)), codec, fb_timeout_s=TIMEOUT, cycle_s=CYCLE)
    return node, FakePlant(codec)


def run(node, plant, ks, *, feed=True, corrupt=False):
    """Cycles ``ks`` at t = k ms: (optionally) a feedback frame, then the node's tick; returns all frames."""
    out = []
    for k in ks:
        t = k * CYCLE
        if feed:
            out += node.on_frame(plant.feedback(corrupt_crc=corrupt), t)
        out += node.tick(t)
    return out


def test_each_valid_feedback_is_answered_with_its_counter_as_echo(rig):
    node, plant = rig
    node.on_frame(plant.request(1000.0), 0.0)
    answers = []
    for k in range(40):
        fb = plant.feedback()
        counter = decode(fb)["Fb_Counter"]
        cmds = of(node.on_frame(fb, k * CYCLE), "MCU_CurrentCmd")
        assert len(cmds) == 1 and cmds[0]["CurrentCmd_FbEcho"] == counter and cmds[0]["CurrentCmd_Enable"] == 1
        answers.append(cmds[0]["CurrentCmd_Counter"])
        node.tick(k * CYCLE)
    assert all((b - a) % 16 == 1 for a, b in zip(answers, answers[1:]))
    assert node.cycles.k == 39 and node.state == ControllerState.RUN
    # a repeated feedback counter (stale data) is not answered and does not move the cycle on
    last = plant.feedback()
    assert node.on_frame(last, 0.040) and node.cycles.k == 40
    stale = plant.feedback(counter=decode(last)["Fb_Counter"])
    assert node.on_frame(stale, 0.041) == [] and node.cycles.k == 40
    assert node.stats()["e2e"]["repeated"] == 1


def test_fault_on_missing_feedback_zero_command_and_recovery(rig):
    node, plant = rig
    run(node, plant, range(0, 50))
    assert node.state == ControllerState.RUN
    frames = []
    fault_k = None
    for k in range(50, 80):
        frames_k = node.tick(k * CYCLE)
        if fault_k is None and node.state == ControllerState.FAULT:
            fault_k = k
            status = of(frames_k, "MCU_Status")
            assert status and status[-1]["CtrlSt_State"] == 2  # said at once
        frames += frames_k
    assert fault_k is not None and TIMEOUT < (fault_k - 49) * CYCLE <= TIMEOUT + CYCLE + 1e-12
    cmds = of(frames, "MCU_CurrentCmd")
    # one command per cycle all along: the newest one repeated until the timeout, then the safe command
    assert len(cmds) == 30
    assert all(c["CurrentCmd_Enable"] == 1 for c in cmds[:fault_k - 50])
    assert all(c["CurrentCmd_IqRef"] == 0 and c["CurrentCmd_Enable"] == 0 for c in cmds[fault_k - 50:])
    assert node.stats()["faults_s"] == [pytest.approx(fault_k * CYCLE, abs=CYCLE)]
    # the next valid feedback: RUN again, answered at once, the recovery recorded
    cmds = of(node.on_frame(plant.feedback(), 0.080), "MCU_CurrentCmd")
    assert node.state == ControllerState.RUN and cmds[0]["CurrentCmd_Enable"] == 1
    assert len(node.stats()["recoveries_s"]) == 1
    texts = [e["text"] for e in node.stats()["events"]]
    assert any("FAULT" in x for x in texts) and texts[-1] == "valid feedback again: RUN"


def test_fault_on_invalid_feedback(rig):
    node, plant = rig
    run(node, plant, range(0, 20))
    out = run(node, plant, range(20, 40), corrupt=True)
    assert node.state == ControllerState.FAULT
    assert node.e2e_errors == 20 and node.stats()["e2e"]["error"] == 20
    # one command per cycle; from the first invalid feedback on, the safe command (not the newest valid one:
    # it would answer feedback the plant has since replaced), still echoing the newest valid feedback
    cmds = of(out, "MCU_CurrentCmd")
    assert len(cmds) == 20 and all(c["CurrentCmd_Enable"] == 0 and c["CurrentCmd_IqRef"] == 0 for c in cmds)
    assert len({c["CurrentCmd_FbEcho"] for c in cmds}) == 1
    assert node.stats()["faults_s"] == [pytest.approx(19 * CYCLE + TIMEOUT, abs=1.01 * CYCLE)]


def test_status_timing_and_diag_at_their_cycle_times(rig):
    node, plant = rig
    times: dict[str, list[float]] = {n: [] for n in IDS}
    status = []
    for k in range(250):
        t = k * CYCLE
        for m in node.on_frame(plant.feedback(), t) + node.tick(t):
            name = next(n for n, i in IDS.items() if i == m.arbitration_id)
            times[name].append(t)
            if name == "MCU_Status":
                status.append(decode(m))
    for name in ("MCU_Status", "MCU_Timing", "MCU_Diag"):
        period = DB.get_message_by_name(name).cycle_time / 1000
        gaps = [b - a for a, b in zip(times[name], times[name][1:])]
        assert gaps and all(g == pytest.approx(period, abs=1.01 * CYCLE) for g in gaps), (name, gaps)
    assert len(times["MCU_CurrentCmd"]) == 250
    assert all(s["CtrlSt_State"] == 1 for s in status[1:])
    assert status[-1]["CtrlSt_DistEst"] == pytest.approx(node.loop.last_d_hat, abs=0.01)


def test_a_cyclic_sender_with_and_without_a_plant(rig):
    """MCU_CurrentCmd once per GenMsgCycleTime on the node's own schedule: the safe command with no plant,
    the answer to each feedback with one, the newest command repeated (same FbEcho) when a feedback is
    missing; the alive counter +1 on every frame."""
    node, plant = rig
    period = DB.get_message_by_name("MCU_CurrentCmd").cycle_time / 1000
    sent = []  # (t, decoded command)
    t = 0.0
    for i in range(400):  # ticks every 0.25 ms, no plant for the first 50 ms
        t = i * 0.25e-3
        frames = []
        if t >= 0.050 and i % 4 == 0 and not 0.070 <= t < 0.073:
            frames += node.on_frame(plant.feedback(), t)
        frames += node.tick(t)
        sent += [(t, c) for c in of(frames, "MCU_CurrentCmd")]
    alone = [(t, c) for t, c in sent if t < 0.050]
    assert [c["CurrentCmd_Enable"] for _, c in alone] == [0] * 50
    assert all(b - a == pytest.approx(period) for (a, _), (b, _) in zip(alone, alone[1:]))
    fed = [(t, c) for t, c in sent if t >= 0.050]
    gaps = [b - a for (a, _), (b, _) in zip(fed, fed[1:])]
    assert len(fed) == 50 and all(g == pytest.approx(period) for g in gaps)
    missing = [c for t, c in fed if 0.070 <= t < 0.073]
    assert len(missing) == 3 and all(c["CurrentCmd_Enable"] == 1 for c in missing)
    assert len({c["CurrentCmd_FbEcho"] for c in missing}) == 1  # the newest feedback, repeated
    counters = [c["CurrentCmd_Counter"] for _, c in sent]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))


def test_a_disabled_drive_is_standby_not_fault_when_feedback_stops(rig):
    """The plant's VCU announces a controlled end with SpeedReq_Enable 0: stand-by (said at once in
    MCU_Status), the safe command, and no FAULT when the feedback then stops."""
    node, plant = rig
    node.on_frame(plant.request(1000.0), 0.0)
    run(node, plant, range(0, 30))
    assert node.state == ControllerState.RUN
    end = node.on_frame(plant.req.encode({"SpeedReq_Speed": 1000.0, "SpeedReq_Enable": 0}), 0.030)
    assert node.state == ControllerState.STANDBY
    assert of(end, "MCU_Status")[-1]["CtrlSt_State"] == int(ControllerState.STANDBY)
    out = run(node, plant, range(30, 100), feed=False)  # the plant has gone
    assert node.state == ControllerState.STANDBY and node.stats()["faults_s"] == []
    cmds = of(out, "MCU_CurrentCmd")
    assert len(cmds) == 70 and all(c["CurrentCmd_Enable"] == 0 and c["CurrentCmd_IqRef"] == 0 for c in cmds)
    texts = [e["text"] for e in node.stats()["events"]]
    assert texts == ["drive disabled by VCU_SpeedRequest: STANDBY, safe command"]
    # enabled again: the next valid feedback starts the loop
    node.on_frame(plant.request(1000.0), 0.100)
    cmds = of(node.on_frame(plant.feedback(), 0.101), "MCU_CurrentCmd")
    assert node.state == ControllerState.RUN and cmds[0]["CurrentCmd_Enable"] == 1


def test_a_frame_handled_after_a_fault_tick_is_stamped_after_the_fault(rig):
    """A feedback that arrived (kernel stamp) before the tick that found the feedback timed out, but was
    handled after it: its recovery is stamped at the tick, never before the FAULT it ends."""
    node, plant = rig
    run(node, plant, range(0, 20))
    node.tick(0.0260)  # 19 ms + more than the 5 ms timeout: FAULT
    assert node.state == ControllerState.FAULT
    node.on_frame(plant.feedback(), 0.0255)  # arrived before that tick, handled after it
    events = node.stats()["events"]
    assert [e["text"].split(":")[-1].strip() for e in events] == ["FAULT, zero command", "RUN"]
    assert events[1]["t"] >= events[0]["t"]
    assert node.stats()["recoveries_s"][0] >= node.stats()["faults_s"][0]
