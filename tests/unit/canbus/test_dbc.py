"""The DBC itself: loads strictly, carries what the daemons need, fits the bus."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from hil.canbus.codec import DEFAULT_DBC, REQUIRED

ROOT = Path(__file__).resolve().parents[3]
BITRATE = 500_000


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DEFAULT_DBC), strict=True)


def worst_bits(n: int) -> int:
    """Worst-case stuffed length of an 11-bit-ID classical frame with n data bytes."""
    return 47 + 8 * n + (34 + 8 * n - 1) // 4


def test_default_path_is_the_repo_dbc():
    assert DEFAULT_DBC == ROOT / "dbc" / "hil_ev.dbc"
    assert DEFAULT_DBC.is_file()


def test_stuffing_formula_matches_the_textbook_values():
    assert worst_bits(8) == 135  # 111 nominal + 24 stuff bits
    assert worst_bits(0) == 55


def test_bus_attributes(db):
    assert db.dbc.attributes["BusType"].value == "CAN"
    assert db.buses[0].baudrate == BITRATE
    assert {n.name for n in db.nodes} == {"VCU", "PLANT", "CTRL"}


@pytest.mark.parametrize(
    "name, frame_id, sender, cycle_ms",
    [
        ("MCU_CurrentCmd", 0x050, "CTRL", 1),
        ("INV_Feedback", 0x060, "PLANT", 1),
        ("VCU_SpeedRequest", 0x100, "VCU", 10),
        ("INV_Status", 0x200, "PLANT", 10),
        ("MCU_Status", 0x210, "CTRL", 10),
        ("INV_Timing", 0x220, "PLANT", 10),
        ("MCU_Timing", 0x230, "CTRL", 10),
        ("SIM_GroundTruth", 0x300, "PLANT", 10),
        ("INV_Diag", 0x700, "PLANT", 100),
        ("MCU_Diag", 0x710, "CTRL", 100),
    ],
)
def test_message_table(db, name, frame_id, sender, cycle_ms):
    m = db.get_message_by_name(name)
    assert m.frame_id == frame_id
    assert not m.is_extended_frame and not m.is_fd and m.length <= 8
    assert m.senders == [sender]
    assert m.cycle_time == cycle_ms
    assert m.comment
    prefix, sigs = REQUIRED[name]
    names = {s.name for s in m.signals}
    assert {f"{prefix}_{s}" for s in (*sigs, "Counter", "CRC")} <= names


def test_every_cyclic_message_has_counter_and_crc(db):
    for m in db.messages:
        assert m.cycle_time, m.name
        counter = [s for s in m.signals if s.name.endswith("_Counter")]
        crc = [s for s in m.signals if s.name.endswith("_CRC")]
        assert len(counter) == 1 and counter[0].length == 4 and not counter[0].is_signed, m.name
        assert counter[0].minimum == 0 and counter[0].maximum == 15
        assert len(crc) == 1 and crc[0].length == 8 and crc[0].start % 8 == 0, m.name


def test_all_signals_intel_with_start_values_and_comments(db):
    for m in db.messages:
        for s in m.signals:
            assert s.byte_order == "little_endian", s.name
            assert s.raw_initial is not None, s.name  # GenSigStartValue set explicitly
            assert s.comment, s.name
            if s.unit:
                assert f"[{s.unit}]" in s.comment, s.name


def _span(s):
    """(min, max) physical value representable by the raw bits."""
    lo = -(1 << (s.length - 1)) if s.is_signed else 0
    hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
    return lo * s.scale + s.offset, hi * s.scale + s.offset


@pytest.mark.parametrize("msg, sig", [("INV_Feedback", "Fb_Speed"), ("VCU_SpeedRequest", "SpeedReq_Speed")])
def test_speed_resolution_and_range(db, msg, sig):
    s = db.get_message_by_name(msg).get_signal_by_name(sig)
    assert s.is_signed and s.scale <= 0.125 and s.unit == "rpm"
    assert s.minimum <= -12000 and s.maximum >= 12000
    lo, hi = _span(s)
    assert lo <= s.minimum and s.maximum <= hi


@pytest.mark.parametrize(
    "msg, sig, scale, need_lo, need_hi",
    [
        ("MCU_CurrentCmd", "CurrentCmd_IqRef", 0.01, -320, 320),
        ("MCU_CurrentCmd", "CurrentCmd_IdRef", 0.01, -320, 320),
        ("INV_Feedback", "Fb_Iq", 0.05, -400, 400),
        ("INV_Feedback", "Fb_Id", 0.05, -400, 400),
        ("INV_Status", "InvSt_Vdc", 0.1, 0, 1600),
        ("INV_Status", "InvSt_Torque", 0.05, -400, 400),
        ("MCU_Status", "CtrlSt_DistEst", 0.02, -600, 600),
        ("MCU_Status", "CtrlSt_Sliding", 0.01, -300, 300),
        ("SIM_GroundTruth", "GT_LoadTorque", 0.02, -600, 600),
        ("SIM_GroundTruth", "GT_VehicleSpeed", 0.01, 0, 300),
        ("SIM_GroundTruth", "GT_Grade", 0.01, -40, 40),
        ("INV_Timing", "InvTm_LatenessUs", 1, 0, 65535),
        ("MCU_Timing", "CtrlTm_LatenessUs", 1, 0, 65535),
    ],
)
def test_scaled_signal_ranges(db, msg, sig, scale, need_lo, need_hi):
    s = db.get_message_by_name(msg).get_signal_by_name(sig)
    assert s.scale == scale
    assert s.minimum <= need_lo and s.maximum >= need_hi
    lo, hi = _span(s)
    assert lo <= s.minimum + 1e-9 and s.maximum <= hi + 1e-9


def test_state_value_tables(db):
    inv = db.get_message_by_name("INV_Status").get_signal_by_name("InvSt_State")
    ctrl = db.get_message_by_name("MCU_Status").get_signal_by_name("CtrlSt_State")
    assert inv.length == 3 and ctrl.length == 3
    assert {k: str(v) for k, v in inv.choices.items()} == {0: "INIT", 1: "RUN", 2: "SAFE", 3: "FAULT"}
    assert {k: str(v) for k, v in ctrl.choices.items()} == {0: "INIT", 1: "RUN", 2: "FAULT", 3: "STANDBY"}


def test_fault_bits_documented(db):
    s = db.get_message_by_name("INV_Status").get_signal_by_name("InvSt_Faults")
    assert s.length == 8
    for words in ("timeout", "E2E", "overcurrent", "voltage limit", "sensor", "unknown frames"):
        assert words in s.comment


def test_worst_case_bus_load_below_70_percent(db):
    load = sum(worst_bits(m.length) / (m.cycle_time / 1000.0) for m in db.messages) / BITRATE
    assert load < 0.70, f"{load:.1%}"


def test_bus_load_tool_agrees():
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "bus_load.py")], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "MCU_CurrentCmd" in r.stdout and "INV_Feedback" in r.stdout
    assert "total worst-case load 67.34 %" in r.stdout
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "bus_load.py"), "--limit", "50"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "OVER LIMIT" in r.stdout
