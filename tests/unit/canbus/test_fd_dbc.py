"""The CAN FD profile: dbc/hil_ev_fd.dbc carries the classical DBC's messages as FD frames; the codec sends
and checks them (counter, CRC) the same way; cantools reads FD frames of any FD length."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest

from hil.canbus.codec import DEFAULT_DBC, FD_DBC, FD_ENV, Codec, RxTracker, dbc_path
from hil.canbus.e2e import E2EState
from hil.errors import DbcError
from tests.reference import e2e_crc

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def fd_codec() -> Codec:
    return Codec(FD_DBC)


def _signature(msg):
    return (msg.frame_id, msg.length, msg.cycle_time, msg.senders,
            [(s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.minimum, s.maximum,
              s.unit, s.receivers, s.raw_initial, s.choices and dict(s.choices)) for s in msg.signals])


def test_fd_dbc_is_generated_from_the_classical_one():
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "make_fd_dbc.py"), "--check"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_fd_dbc_has_the_same_messages_as_fd_frames():
    classical = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    fd = cantools.database.load_file(str(FD_DBC), strict=True)
    assert [m.name for m in fd.messages] == [m.name for m in classical.messages]
    for m in fd.messages:
        c = classical.get_message_by_name(m.name)
        assert m.is_fd and not c.is_fd, m.name
        assert _signature(m) == _signature(c), m.name
        assert m.dbc.attributes["CANFD_BRS"].value == 1
    assert fd.dbc.attributes["BusType"].value == "CAN FD"
    assert fd.dbc.attributes["Baudrate"].value == 500_000
    assert fd.dbc.attributes["BaudrateCANFD"].value == 5_000_000


def test_profiles(fd_codec):
    assert Codec().profile.is_fd is False and Codec().profile.nominal_bps == 500_000
    assert fd_codec.profile.is_fd and fd_codec.profile.data_bps == 5_000_000


def test_fd_frames_carry_counter_and_crc_and_decode(fd_codec):
    enc, tracker = fd_codec.encoder("INV_Feedback"), RxTracker(fd_codec, ["INV_Feedback"])
    values = {"Fb_Speed": 2999.9375, "Fb_Iq": -12.35, "Fb_Id": 0.5, "Fb_Slot": 3}
    for k in range(20):
        m = enc.encode(values)
        assert m.is_fd and m.bitrate_switch and not m.is_extended_id and m.dlc == len(m.data) == 8
        assert m.data[0] == e2e_crc(0x060, m.data, 0)  # the independent reference CRC
        assert m.data[1] & 0x0F == k % 16
        d, state = tracker.on_frame(m, k * 1e-3)
        assert state is E2EState.OK and d.counter == k % 16 and d.crc_ok
        assert d.values == fd_codec.quantiser("INV_Feedback").q(values)
    bad = enc.encode(values, corrupt_crc=True)
    d, state = tracker.on_frame(bad, 0.1)
    assert state is E2EState.ERROR and not d.crc_ok


def test_classical_codec_frames_stay_classical():
    m = Codec().encoder("MCU_CurrentCmd").encode(
        {"CurrentCmd_IqRef": 1.0, "CurrentCmd_IdRef": 0.0, "CurrentCmd_Enable": 1, "CurrentCmd_FbEcho": 0})
    assert not m.is_fd and not m.bitrate_switch


LONG_FD = '''VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 80 MCU_CurrentCmd: 7 A
 SG_ CurrentCmd_CRC : 0|8@1+ (1,0) [0|255] "" B
 SG_ CurrentCmd_Counter : 8|4@1+ (1,0) [0|15] "" B
 SG_ CurrentCmd_FbEcho : 12|4@1+ (1,0) [0|15] "" B
 SG_ CurrentCmd_IqRef : 16|16@1- (0.01,0) [-320|320] "A" B
 SG_ CurrentCmd_IdRef : 32|16@1- (0.01,0) [-320|320] "A" B
 SG_ CurrentCmd_Enable : 48|1@1+ (1,0) [0|1] "" B
BO_ 1000 Big: 24 A
 SG_ Big_CRC : 0|8@1+ (1,0) [0|255] "" B
 SG_ Big_Counter : 8|4@1+ (1,0) [0|15] "" B
 SG_ Big_Tail : 176|16@1+ (0.5,0) [0|32767] "" B
BA_DEF_ "BusType" STRING ;
BA_DEF_ "Baudrate" INT 0 1000000;
BA_DEF_ "BaudrateCANFD" INT 0 8000000;
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","J1939PG","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","StandardCAN_FD","ExtendedCAN_FD";
BA_DEF_DEF_ "BusType" "CAN";
BA_DEF_DEF_ "Baudrate" 500000;
BA_DEF_DEF_ "BaudrateCANFD" 2000000;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_DEF_DEF_ "VFrameFormat" "StandardCAN";
BA_ "BusType" "CAN FD";
BA_ "Baudrate" 500000;
BA_ "BaudrateCANFD" 2000000;
BA_ "GenMsgCycleTime" BO_ 80 1;
BA_ "GenMsgCycleTime" BO_ 1000 10;
BA_ "VFrameFormat" BO_ 80 14;
BA_ "VFrameFormat" BO_ 1000 14;
'''


def _codec_of(tmp_path, text: str) -> Codec:
    p = tmp_path / "x.dbc"
    p.write_text(text)
    from hil.canbus import codec as codec_module

    required = codec_module.REQUIRED
    codec_module.REQUIRED = {"MCU_CurrentCmd": required["MCU_CurrentCmd"]}
    try:
        return Codec(p)
    finally:
        codec_module.REQUIRED = required


def test_frames_longer_than_8_bytes(tmp_path):
    codec = _codec_of(tmp_path, LONG_FD)
    db = cantools.database.load_file(str(tmp_path / "x.dbc"), strict=True)
    assert db.get_message_by_name("Big").is_fd and db.get_message_by_name("Big").length == 24
    m = codec.encoder("Big").encode({"Big_Tail": 1234.5})
    assert m.is_fd and m.dlc == len(m.data) == 24
    assert m.data[0] == e2e_crc(1000, m.data, 0)
    assert int.from_bytes(m.data[22:24], "little") == 2469  # 1234.5 / 0.5, at bit 176 = byte 22
    assert db.decode_message("Big", m.data)["Big_Tail"] == 1234.5  # cantools itself agrees
    d = codec.decode(m)
    assert d.values == {"Big_Tail": 1234.5} and d.crc_ok and d.counter == 0
    assert not codec.decode(can.Message(arbitration_id=1000, data=m.data[:20], is_fd=True,
                                         is_extended_id=False)).dlc_ok
    # bus load with the 24-byte frame: CRC-21 in its CRC field
    assert codec.profile.frame_time_s(24, is_fd=True) > codec.profile.frame_time_s(16, is_fd=True)


def test_fd_frames_need_an_fd_bus_and_fd_rates(tmp_path):
    with pytest.raises(DbcError, match="CAN FD frame on a classical CAN bus"):
        _codec_of(tmp_path, LONG_FD.replace('BA_ "BusType" "CAN FD";', 'BA_ "BusType" "CAN";'))
    with pytest.raises(DbcError, match="BaudrateCANFD"):
        _codec_of(tmp_path, LONG_FD.replace('BA_ "BaudrateCANFD" 2000000;', '')
                  .replace('BA_DEF_DEF_ "BaudrateCANFD" 2000000;', 'BA_DEF_DEF_ "BaudrateCANFD" 0;'))
    with pytest.raises(DbcError, match="has 13 bytes"):
        _codec_of(tmp_path, LONG_FD.replace("BO_ 1000 Big: 24 A", "BO_ 1000 Big: 13 A")
                  .replace("176|16", "80|16"))


def test_profile_selection(monkeypatch):
    monkeypatch.delenv(FD_ENV, raising=False)
    assert dbc_path() == DEFAULT_DBC and dbc_path(fd=True) == FD_DBC
    monkeypatch.setenv(FD_ENV, "1")
    assert dbc_path() == FD_DBC and dbc_path(fd=False) == DEFAULT_DBC and dbc_path("x.dbc") == Path("x.dbc")
    monkeypatch.setenv(FD_ENV, "maybe")
    with pytest.raises(DbcError, match="HIL_CAN_FD"):
        dbc_path()
