"""Both protocol nodes against a rogue node with a valid CRC and counter (issue 11): fake peers built from
the DBC's encoders, injected time, frames judged with cantools straight from the DBC; no bus, no process."""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest

from hil.canbus.codec import Codec
from hil.canbus.e2e import COUNTER_MODULO
from hil.config import gain_set, load_plant_config, load_scenario
from hil.control import make_controller, nominal_model
from hil.node.ctrl import ControllerState, CtrlNode
from hil.node.plant import InverterState, PlantNode

ROOT = Path(__file__).resolve().parents[3]
DB = cantools.database.load_file(str(ROOT / "dbc" / "hil_ev.dbc"), strict=True)
CYCLE = 1e-3
ID = {m.name: m.frame_id for m in DB.messages}


def decode(msg):
    return DB.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)


def command(enc, echo, iq, counter=None):
    return enc.encode({"CurrentCmd_IqRef": iq, "CurrentCmd_IdRef": 0.0, "CurrentCmd_Enable": 1,
                       "CurrentCmd_FbEcho": echo}, counter=counter)


@pytest.fixture()
def plant():
    codec = Codec()
    return PlantNode(load_plant_config(), load_scenario("paper-load-step"), codec), codec


def drive_plant(node, codec, n, rogue_from=None):
    """n cycles: genuine controller answers 20 A; from ``rogue_from`` on a rogue frame follows each genuine
    one 50 µs later with counter c+1 (valid CRC) and −40 A. Returns the INV_Status payloads sent."""
    genuine = codec.encoder("MCU_CurrentCmd")
    statuses = []
    for k in range(n):
        t = k * CYCLE
        sent = node.tick(k, t)
        statuses += [decode(m) for m in sent if m.arbitration_id == ID["INV_Status"]]
        node.advance(k)
        echo = decode(next(m for m in sent if m.arbitration_id == ID["INV_Feedback"]))["Fb_Counter"]
        msg = command(genuine, echo, 20.0)
        node.on_frame(msg, t + 100e-6)
        if rogue_from is not None and k >= rogue_from:
            c = (decode(msg)["CurrentCmd_Counter"] + 1) % COUNTER_MODULO
            node.on_frame(command(codec.encoder("MCU_CurrentCmd"), echo, -40.0, counter=c), t + 150e-6)
    return statuses


def test_a_spoofer_of_the_command_is_detected_at_the_first_conflict_and_the_plant_goes_safe(plant):
    node, codec = plant
    statuses = drive_plant(node, codec, 300, rogue_from=200)
    st = node.stats()
    assert [f["t"] for f in st["intrusions"]], st["intrusions"]
    t_found = st["intrusions"][0]["t"]
    # the rogue's first frame came at 0.200 15, a second answer to the feedback of cycle 200: found at once,
    # stamped with that cycle's scenario time (as the plant's events are)
    assert t_found == pytest.approx(0.200)
    assert "second answer" in st["intrusions"][0]["text"]
    assert "MCU_CurrentCmd" in st["intrusions"][0]["text"]
    assert st["safe_state_entries_s"] and 0 <= t_found - st["safe_state_entries_s"][0] < CYCLE
    assert node.state == InverterState.SAFE  # and it stays there while the rogue keeps sending
    assert st["intrusion_frames"]["MCU_CurrentCmd"] >= 90  # every contested frame after detection counted
    # the rogue's −40 A was never latched: each of its frames answers a feedback the genuine command had
    # answered already (a second answer, refused before the monitor's finding too)
    rec = node.trimmed_record()
    rogue = [k for k in range(len(rec["iq_ref"])) if rec["iq_ref"][k] < 0]
    assert rogue == [], rogue
    assert st["second_answers_rejected"] >= 1
    # INV_Status: SAFE with the intrusion bit (6) from the detection on
    late = statuses[-5:]
    assert all(s["InvSt_State"] == int(InverterState.SAFE) and int(s["InvSt_Faults"]) & (1 << 6) for s in late)


def test_a_frame_with_a_plant_id_from_the_bus_puts_the_plant_safe_at_once(plant):
    node, codec = plant
    drive_plant(node, codec, 50)
    assert node.state == InverterState.RUN
    spoof = codec.encoder("VCU_SpeedRequest").encode({"SpeedReq_Speed": 500.0, "SpeedReq_Enable": 1})
    node.on_frame(spoof, 0.0505)
    assert node.state == InverterState.SAFE
    st = node.stats()
    assert st["intrusion_frames"] == {"VCU_SpeedRequest": 1}
    assert "own ID" in st["intrusions"][0]["text"]


def test_time_true_catch_up_a_stall_enters_safe_at_timeout_plus_one_cycle_of_simulated_time(plant):
    node, codec = plant
    drive_plant(node, codec, 100)  # last valid command at t = 99.1 ms
    node.skip(100, 300)  # the plant was stalled for 200 slots
    entries = node.stats()["safe_state_entries_s"]
    assert entries, "no SAFE during a 200 ms stall"
    assert 0.0991 + 0.005 < entries[0] <= 0.0991 + 0.005 + CYCLE
    rec = node.trimmed_record()
    k_safe = round(entries[0] / CYCLE)
    assert all(rec["iq_ref"][k] == 0.0 for k in range(k_safe, 300)), "the stale command was simulated on"


def test_a_spoofed_speed_request_puts_the_controller_in_fault():
    codec = Codec()
    _, gains = gain_set(None)
    node = CtrlNode(make_controller("pi", gains, nominal_model(load_plant_config())), codec, cycle_s=CYCLE)
    fb, req = codec.encoder("INV_Feedback"), codec.encoder("VCU_SpeedRequest")
    rogue = codec.encoder("VCU_SpeedRequest")
    for k in range(200):
        t = k * CYCLE
        if k % 10 == 0:
            msg = req.encode({"SpeedReq_Speed": 2000.0, "SpeedReq_Enable": 1})
            node.on_frame(msg, t)
            if k >= 100:
                c = (decode(msg)["SpeedReq_Counter"] + 1) % COUNTER_MODULO
                node.on_frame(rogue.encode({"SpeedReq_Speed": 500.0, "SpeedReq_Enable": 1}, counter=c), t + 1e-4)
        node.on_frame(fb.encode({"Fb_Speed": 1900.0, "Fb_Iq": 3.0, "Fb_Id": 0.0, "Fb_Slot": k % 16}), t + 2e-4)
        node.tick(t + 3e-4)
    st = node.stats()
    assert st["intrusions"] and 0.100 <= st["intrusions"][0]["t"] <= 0.100 + 3 * 0.010  # 3 request periods
    assert node.state == ControllerState.FAULT
    assert any("intrusion: FAULT" in e["text"] for e in st["events"])
