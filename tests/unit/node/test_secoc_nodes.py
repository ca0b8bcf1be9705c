"""Both protocol nodes on the authenticated profile (dbc/hil_ev_fd_secoc.dbc) against a rogue node without
the key that otherwise knows the protocol (valid CRC, next alive counter, next freshness value) and against
replays: never acted on, every such frame counted; the genuine traffic runs as on the FD profile, bit for
bit. Fake peers built from the DBC's encoders, injected time; no bus, no process."""

from __future__ import annotations

import cantools
import numpy as np
import pytest

from hil.app.sim import simulate_nodes
from hil.canbus.codec import FD_DBC, SECOC_DBC, Codec
from hil.canbus.e2e import COUNTER_MODULO
from hil.canbus.secoc import SecOC
from hil.config import gain_set, load_plant_config, load_scenario
from hil.control import make_controller, nominal_model
from hil.node.ctrl import ControllerState, CtrlNode
from hil.node.plant import InverterState, PlantNode

DB = cantools.database.load_file(str(SECOC_DBC), strict=True)
CYCLE = 1e-3
KEY = bytes.fromhex("000102030405060708090a0b0c0d0e0f")
ID = {m.name: m.frame_id for m in DB.messages}


def decode(msg):
    return DB.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)


def keyless(name):
    """A rogue's encoder: the profile's layout, a key of its own."""
    return Codec(SECOC_DBC, SecOC(bytes(16))).encoder(name)


def command(enc, echo, iq, counter=None, fv=None):
    if fv is not None:
        enc.next_fv = fv
    return enc.encode({"CurrentCmd_IqRef": iq, "CurrentCmd_IdRef": 0.0, "CurrentCmd_Enable": 1,
                       "CurrentCmd_FbEcho": echo}, counter=counter)


def test_the_plant_never_acts_on_a_keyless_spoofer_or_a_replay_and_counts_every_frame():
    codec = Codec(SECOC_DBC, SecOC(KEY, fv_start=77))
    node = PlantNode(load_plant_config(), load_scenario("paper-load-step"), codec)
    genuine, rogue = codec.encoder("MCU_CurrentCmd"), keyless("MCU_CurrentCmd")
    sent_rogue = replayed = 0
    old = None
    for k in range(300):
        t = k * CYCLE
        sent = node.tick(k, t)
        node.advance(k)
        echo = decode(next(m for m in sent if m.arbitration_id == ID["INV_Feedback"]))["Fb_Counter"]
        msg = command(genuine, echo, 20.0)
        node.on_frame(msg, t + 100e-6)
        if k >= 100:  # the rogue: counter c+1 and freshness value + 1 of the genuine frame, its own key
            v = decode(msg)
            node.on_frame(command(rogue, echo, -40.0, (v["CurrentCmd_Counter"] + 1) % COUNTER_MODULO,
                                  v["CurrentCmd_Freshness"] + 1), t + 150e-6)
            sent_rogue += 1
        if k == 150:
            old = msg
        if k > 150 and k % 7 == 0:  # a replay of a genuine frame: valid MAC, used freshness value
            node.on_frame(old, t + 200e-6)
            replayed += 1
    st = node.stats()
    rec = node.trimmed_record()
    assert not np.any(rec["iq_ref"] < 0), "a rogue command was applied"
    assert np.all(rec["iq_ref"][5:] == 20.0) and node.state == InverterState.RUN
    assert st["safe_state_entries_s"] == [] and st["intrusions"] == []
    assert st["secoc"]["rejected"] == {"mac": sent_rogue, "freshness": replayed}
    assert st["secoc"]["ok"] == 300 and st["e2e"]["ok"] == 300


def test_the_controller_never_takes_a_keyless_speed_request_or_its_own_id_from_a_rogue():
    codec = Codec(SECOC_DBC, SecOC(KEY))
    _, gains = gain_set(None)
    node = CtrlNode(make_controller("pi", gains, nominal_model(load_plant_config())), codec, cycle_s=CYCLE)
    fb, req = codec.encoder("INV_Feedback"), codec.encoder("VCU_SpeedRequest")
    rogue_req, rogue_cmd = keyless("VCU_SpeedRequest"), keyless("MCU_CurrentCmd")
    def rogue_request(genuine):  # counter c+1 and freshness value + 1 of the genuine request, its own key
        v = decode(genuine)
        rogue_req.next_fv = v["SpeedReq_Freshness"] + 1
        return rogue_req.encode({"SpeedReq_Speed": 500.0, "SpeedReq_Enable": 1},
                                counter=(v["SpeedReq_Counter"] + 1) % COUNTER_MODULO)

    for k in range(200):
        t = k * CYCLE
        request = req.encode({"SpeedReq_Speed": 2000.0, "SpeedReq_Enable": 1}) if k % 10 == 0 else None
        rogue = k >= 100
        if request is not None:
            node.on_frame(request, t)
            if rogue:
                node.on_frame(rogue_request(request), t + 1e-4)
        out = node.on_frame(fb.encode({"Fb_Speed": 1900.0, "Fb_Iq": 3.0, "Fb_Id": 0.0, "Fb_Slot": k % 16}), t + 2e-4)
        assert [m.arbitration_id for m in out] == [ID["MCU_CurrentCmd"]]  # every feedback answered
        if rogue:
            node.on_frame(command(rogue_cmd, 0, -40.0), t + 3e-4)
        node.tick(t + 4e-4)
    st = node.stats()
    assert node.state == ControllerState.RUN and st["intrusions"] == [] and st["faults_s"] == []
    assert np.all(node.trimmed_record()["speed_ref"] == 2000.0)
    assert st["secoc"]["rejected_by_message"] == {"VCU_SpeedRequest": 10, "MCU_CurrentCmd": 100}


@pytest.mark.slow
def test_a_scenario_on_the_authenticated_profile_is_the_fd_profile_bit_for_bit():
    scenario, cfg = load_scenario("paper-load-step"), load_plant_config()
    _, gains = gain_set(None)
    fd, _, _ = simulate_nodes(scenario, "smc-smdo", gains, cfg, codec=Codec(FD_DBC))
    sec, plant, ctrl = simulate_nodes(scenario, "smc-smdo", gains, cfg, codec=Codec(SECOC_DBC, SecOC(KEY)))
    assert fd.keys() == sec.keys()
    for name in fd:
        np.testing.assert_array_equal(fd[name], sec[name], err_msg=name)
    assert plant.stats()["secoc"]["rejected"] == {} and plant.stats()["secoc"]["ok"] > 2000
    assert ctrl.stats()["secoc"]["rejected"] == {}
