"""The plant's protocol node with a fake controller and injected time: no bus, no process, no clock.

Each test drives :class:`hil.node.plant.PlantNode` as a transport does (tick, advance, on_frame) and judges
what it sends by decoding the frames with cantools straight from the DBC.
"""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest

from hil.canbus.codec import Codec
from hil.config import load_plant_config, load_scenario
from hil.node.plant import CmdVerdict, InverterState, PlantNode

ROOT = Path(__file__).resolve().parents[3]
DB = cantools.database.load_file(str(ROOT / "dbc" / "hil_ev.dbc"), strict=True)
CYCLE = 1e-3
TIMEOUT = 5e-3
RESYNC = 3
CMD_ID = DB.get_message_by_name("MCU_CurrentCmd").frame_id
FB_ID = DB.get_message_by_name("INV_Feedback").frame_id


def decode(msg):
    return DB.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)


class FakeController:
    """Answers each feedback with a command (a plain encoder of the DBC's MCU_CurrentCmd)."""

    def __init__(self, codec: Codec, iq: float = 12.5) -> None:
        self.enc = codec.encoder("MCU_CurrentCmd")
        self.iq = iq

    def command(self, echo: int, *, counter: int | None = None, iq: float | None = None, enable: int = 1):
        values = {"CurrentCmd_IqRef": self.iq if iq is None else iq, "CurrentCmd_IdRef": 0.0,
                  "CurrentCmd_Enable": enable, "CurrentCmd_FbEcho": echo}
        return self.enc.encode(values, counter=counter)


@pytest.fixture()
def rig():
    codec = Codec()
    node = PlantNode(load_plant_config(), load_scenario("paper-load-step"), codec, cmd_timeout_s=TIMEOUT,
                     resync_frames=RESYNC)
    return node, FakeController(codec)


def cycle(node: PlantNode, k: int, answer=None):
    """One cycle at t = k ms: tick, advance, then the controller's frames (``answer(echo)`` -> frames)."""
    t = k * CYCLE
    sent = node.tick(k, t)
    node.advance(k)
    verdicts = []
    if answer is not None:
        for msg in answer(decode(next(m for m in sent if m.arbitration_id == FB_ID))["Fb_Counter"]):
            verdicts.append(node.on_frame(msg, t))
    return sent, verdicts


def test_command_timeout_puts_the_plant_in_safe_state_within_timeout_plus_one_cycle(rig):
    node, ctrl = rig
    last_answer = 100
    safe_at = None
    status_after = []
    for k in range(last_answer + 20):
        sent, _ = cycle(node, k, (lambda e: [ctrl.command(e)]) if k <= last_answer else None)
        if safe_at is None and node.state == InverterState.SAFE:
            safe_at = k
        status_after += [decode(m) for m in sent if m.arbitration_id == DB.get_message_by_name("INV_Status").frame_id
                         and safe_at is not None]
    assert safe_at is not None
    gap = (safe_at - last_answer) * CYCLE  # from the last valid command (received in cycle last_answer)
    assert TIMEOUT < gap <= TIMEOUT + CYCLE + 1e-12
    assert node.stats()["safe_state_entries_s"] == [pytest.approx(safe_at * CYCLE)]
    # INV_Status says so (state SAFE, fault bit 0) and the record shows no current commanded from then on
    assert status_after and all(s["InvSt_State"] == 2 and int(s["InvSt_Faults"]) & 1 for s in status_after)
    rec = node.trimmed_record()
    assert (rec["iq_ref"][safe_at:] == 0).all() and (rec["iq_ref"][10:safe_at] == 12.5).all()


def test_resync_after_the_configured_number_of_valid_commands(rig):
    node, ctrl = rig
    for k in range(20):
        cycle(node, k, lambda e: [ctrl.command(e)] if k < 5 else [])
    assert node.state == InverterState.SAFE
    states = []
    for k in range(20, 30):
        _, verdicts = cycle(node, k, lambda e: [ctrl.command(e, iq=30.0)])
        states.append((verdicts[0], node.state))
    assert [v for v, _ in states[:RESYNC - 1]] == [CmdVerdict.RESYNC] * (RESYNC - 1)
    assert states[RESYNC - 1] == (CmdVerdict.FRESH, InverterState.RUN)
    assert node.stats()["resumes_s"] == [pytest.approx((20 + RESYNC - 1) * CYCLE)]
    rec = node.trimmed_record()
    # commands counted towards the resync are not acted on; the one that ends SAFE is applied next cycle
    assert (rec["iq_ref"][20:20 + RESYNC] == 0).all() and rec["iq_ref"][20 + RESYNC] == 30.0


def test_safe_commands_keep_the_inverter_safe_until_the_controller_enables_the_drive(rig):
    """A controller in FAULT, INIT or STANDBY sends valid commands with the gates disabled (its cyclic safe
    command): they count as a live controller, not towards the resync; enabled ones resume after RESYNC."""
    node, ctrl = rig
    for k in range(20):
        cycle(node, k, lambda e: [ctrl.command(e)] if k < 5 else [])
    assert node.state == InverterState.SAFE
    for k in range(20, 40):
        _, verdicts = cycle(node, k, lambda e: [ctrl.command(e, iq=0.0, enable=0)])
        assert verdicts == [CmdVerdict.RESYNC] and node.state == InverterState.SAFE
    assert node.stats()["resumes_s"] == [] and len(node.stats()["safe_state_entries_s"]) == 1  # alive: no timeout
    for k in range(40, 40 + RESYNC):
        cycle(node, k, lambda e: [ctrl.command(e)])
    assert node.state == InverterState.RUN and node.stats()["resumes_s"] == [pytest.approx((40 + RESYNC - 1) * CYCLE)]


def test_stale_echo_is_rejected_and_the_previous_feedback_is_accepted(rig):
    node, ctrl = rig
    cycle(node, 0, lambda e: [ctrl.command(e)])
    cycle(node, 1, lambda e: [])  # feedback 1's answer comes late, in cycle 2
    _, v = cycle(node, 2, lambda e: [ctrl.command((e - 1) % 16, iq=20.0)])
    assert v == [CmdVerdict.LATCHED]
    _, v = cycle(node, 3, lambda e: [ctrl.command((e - 2) % 16, iq=40.0)])
    assert v == [CmdVerdict.STALE]
    cycle(node, 4, lambda e: [ctrl.command(e, iq=10.0)])
    rec = node.trimmed_record()
    assert rec["iq_ref"][3] == 20.0 and rec["iq_ref"][4] == 20.0  # the stale 40 A never applied
    stats = node.stats()
    assert stats["stale_commands_rejected"] == 1 and stats["stale_command_cycles"] == 3


def test_a_second_enabled_answer_to_one_feedback_is_an_intrusion_and_never_acted_on(rig):
    # one controller answers each feedback once; its cyclic repeat carries the same currents. A frame that
    # answers the same feedback with other currents (a rogue's, after the genuine one; valid E2E) is refused
    node, ctrl = rig
    cycle(node, 0, lambda e: [ctrl.command(e, iq=12.5)])
    _, v = cycle(node, 1, lambda e: [ctrl.command(e, iq=12.5), ctrl.command(e, iq=12.5),  # answer + repeat
                                     ctrl.command(e, iq=-40.0)])
    assert v == [CmdVerdict.FRESH, CmdVerdict.FRESH, CmdVerdict.STALE]
    st = node.stats()
    assert st["second_answers_rejected"] == 1 and st["intrusions"][0]["t"] == pytest.approx(CYCLE)
    assert "second answer" in st["intrusions"][0]["text"] and node.state == InverterState.SAFE
    cycle(node, 2)
    rec = node.trimmed_record()
    assert rec["iq_ref"][1] == 12.5 and -40.0 not in rec["iq_ref"]
    assert rec["inv_state"][2] == float(InverterState.SAFE)


def test_the_safe_command_after_an_answer_to_the_same_feedback_is_taken(rig):
    node, ctrl = rig
    cycle(node, 0, lambda e: [ctrl.command(e, iq=12.5)])
    _, v = cycle(node, 1, lambda e: [ctrl.command(e, iq=30.0), ctrl.command(e, iq=0.0, enable=0)])
    assert v == [CmdVerdict.FRESH, CmdVerdict.FRESH]  # a controller going to FAULT: gates off, always taken
    _, v = cycle(node, 2, lambda e: [ctrl.command(e, iq=20.0)])
    cycle(node, 3)
    rec = node.trimmed_record()
    assert list(rec["iq_ref"][1:4]) == [12.5, 0.0, 20.0]
    assert node.stats()["second_answers_rejected"] == 0 and node.stats()["intrusions"] == []


def test_commands_older_than_the_timeout_when_handled_never_resume_the_drive(rig):
    # a stall: the plant catches up 20 slots in simulated time (SAFE at timeout + 1 cycle), then drains the
    # commands that queued meanwhile. Those that arrived more than the timeout before the latest supervised
    # slot are refused (resuming on them would simulate commands the timeout had refused); the newest resume
    node, ctrl = rig
    for k in range(10):
        cycle(node, k, lambda e: [ctrl.command(e)])
    echo = node.fb_counter
    node.skip(10, 30)
    assert node.state == InverterState.SAFE and node.stats()["safe_state_entries_s"] == [pytest.approx(0.015)]
    old = [node.on_frame(ctrl.command(echo), t) for t in (0.012, 0.018, 0.0235)]
    assert old == [CmdVerdict.STALE] * 3 and node.state == InverterState.SAFE
    new = [node.on_frame(ctrl.command(echo), t) for t in (0.025, 0.027, 0.029)]
    assert new == [CmdVerdict.RESYNC, CmdVerdict.RESYNC, CmdVerdict.FRESH] and node.state == InverterState.RUN
    cycle(node, 30, lambda e: [ctrl.command(e)])
    sim = node.stats()["safe_after_last_valid_command_sim_s"]
    assert all(dt <= TIMEOUT + CYCLE + 1e-12 for dt in sim), sim


def test_a_second_answer_while_safe_never_counts_towards_resuming(rig):
    # SAFE, the controller answering again (resync): a rogue's enabled answer after each genuine one must
    # neither count towards the resync nor be the command the plant resumes with
    node, ctrl = rig
    for k in range(20):
        cycle(node, k, lambda e: [ctrl.command(e)] if k < 5 else [])
    assert node.state == InverterState.SAFE
    _, v = cycle(node, 20, lambda e: [ctrl.command(e), ctrl.command(e, iq=-40.0)])
    assert v == [CmdVerdict.RESYNC, CmdVerdict.STALE]
    assert node.stats()["second_answers_rejected"] == 1 and node.stats()["intrusions"]
    for k in range(21, 80):
        cycle(node, k, lambda e: [ctrl.command(e), ctrl.command(e, iq=-40.0)])
    assert -40.0 not in node.trimmed_record()["iq_ref"]
