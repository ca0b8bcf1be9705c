"""Bus time of frames and worst-case bus load, classical CAN and CAN FD, against frames counted by hand."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hil.canbus.busload import BusProfile, classical_frame_bits, fd_frame_bits, worst_case_load
from hil.canbus.codec import FD_DBC, Codec

ROOT = Path(__file__).resolve().parents[3]


def stuff_bits(n: int) -> int:
    """Worst case: a stuff bit after the first 5 equal bits, then after every 4 more (the stuff bit starts
    the next run), counted by walking the bits one by one."""
    count, run = 0, 0
    for _ in range(n):
        run += 1
        if run == 5:
            count += 1
            run = 1  # the inserted bit is the first of the next run of equal bits
    return count


def test_stuff_walk_matches_the_textbook_worst_case():
    # 8-byte classical frame: 98 stuffable bits -> 24 stuff bits (Davis et al. 2007, table 1: 135 bits)
    assert stuff_bits(34 + 64) == 24
    assert stuff_bits(5) == 1 and stuff_bits(4) == 0 and stuff_bits(9) == 2


def test_classical_8_byte_frame_by_hand():
    fields = {"SOF": 1, "ID": 11, "RTR": 1, "IDE": 1, "r0": 1, "DLC": 4, "data": 64, "CRC": 15}
    stuffed = sum(fields.values())  # SOF .. CRC are stuffed
    tail = {"CRC delimiter": 1, "ACK": 1, "ACK delimiter": 1, "EOF": 7, "IFS": 3}
    by_hand = stuffed + stuff_bits(stuffed) + sum(tail.values())
    assert by_hand == 135
    assert classical_frame_bits(8) == by_hand
    assert BusProfile(500_000).frame_time_s(8) == pytest.approx(by_hand / 500e3)  # 270 us


def test_fd_8_byte_frame_by_hand():
    arbitration = {"SOF": 1, "ID": 11, "RRS": 1, "IDE": 1, "FDF": 1, "res": 1, "BRS": 1}  # nominal rate
    control_data = {"ESI": 1, "DLC": 4, "data": 64}  # data rate
    n_arb, n_dyn = sum(arbitration.values()), sum(arbitration.values()) + sum(control_data.values())
    stuff_before_brs = stuff_bits(n_arb - 1)  # 3: after bits 5, 9, 13
    stuff_total = stuff_bits(n_dyn)  # dynamic stuffing, SOF to the end of the data: 21
    crc_field = {"stuff count": 4, "CRC-17": 17, "fixed stuff bits": 6}  # FSB before the count, then every 4
    tail = {"CRC delimiter": 1, "ACK": 1, "ACK delimiter": 1, "EOF": 7, "IFS": 3}
    nominal = n_arb + stuff_before_brs + sum(tail.values())
    data = sum(control_data.values()) + (stuff_total - stuff_before_brs) + sum(crc_field.values())
    assert (stuff_before_brs, stuff_total) == (3, 21)
    assert (nominal, data) == (33, 114)
    assert fd_frame_bits(8) == (nominal, data)
    p = BusProfile(500_000, 5_000_000)
    assert p.frame_time_s(8, is_fd=True) == pytest.approx(33 * 2e-6 + 114 * 0.2e-6)  # 88.8 us
    assert p.frame_time_s(8, is_fd=True, brs=False) == pytest.approx(147 * 2e-6)


def test_fd_64_byte_frame_uses_crc21():
    # 22 + 512 dynamic bits -> 133 stuff bits (3 before BRS); CRC field 4 + 21 + 7 fixed stuff bits
    assert fd_frame_bits(64) == (17 + 3 + 13, 5 + 512 + 130 + 4 + 21 + 7)
    assert fd_frame_bits(16)[1] - fd_frame_bits(12)[1] == 32 + 8  # 4 bytes more: 32 data + 8 stuff bits
    assert fd_frame_bits(20)[1] - fd_frame_bits(16)[1] == 32 + 8 + 4 + 1  # and CRC-21 (+4) with 1 more FSB


def test_bad_lengths_and_rates():
    with pytest.raises(ValueError, match="0..8"):
        classical_frame_bits(9)
    with pytest.raises(ValueError, match="one of"):
        fd_frame_bits(9)
    with pytest.raises(ValueError, match="classical CAN bus"):
        BusProfile(500_000).frame_time_s(8, is_fd=True)
    with pytest.raises(ValueError):
        BusProfile(0)


def test_worst_case_load_of_both_profiles():
    classical, fd = Codec(), Codec(FD_DBC)
    assert (classical.profile.nominal_bps, classical.profile.data_bps) == (500_000, None)
    assert (fd.profile.nominal_bps, fd.profile.data_bps) == (500_000, 5_000_000)
    # per ms: two 1 ms frames (7 and 8 bytes), 10 ms frames of 5, 7, 6, 8, 8, 7 bytes, 100 ms of 8 and 8
    per_ms = [(7, 1), (8, 1), (5, 10), (7, 10), (6, 10), (8, 10), (8, 10), (7, 10), (8, 100), (8, 100)]
    by_hand_classical = sum((47 + 8 * n + stuff_bits(34 + 8 * n)) * 2e-6 / (p * 1e-3) for n, p in per_ms)
    assert classical.worst_case_load() == pytest.approx(by_hand_classical)
    assert classical.worst_case_load() == pytest.approx(0.6734)
    by_hand_fd = sum(((17 + 3 + 13) * 2e-6 + (5 + 8 * n + stuff_bits(22 + 8 * n) - 3 + 27) * 0.2e-6) / (p * 1e-3)
                     for n, p in per_ms)
    assert fd.worst_case_load() == pytest.approx(by_hand_fd)
    assert fd.worst_case_load() < 0.30
    # the same frames at a 2 Mbit/s data phase: over 30 % (why the FD DBC's data phase is 5 Mbit/s)
    frames = [(n, p * 1e-3, True, True, False) for n, p in per_ms]
    assert worst_case_load(BusProfile(500_000, 2_000_000), frames) > 0.30


def _bus_load(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(ROOT / "tools" / "bus_load.py"), *args], capture_output=True,
                          text=True, timeout=60)


def test_bus_load_tool_fd():
    r = _bus_load("--fd")
    assert r.returncode == 0, r.stderr
    assert "CAN FD 500 kbit/s / 5 Mbit/s" in r.stdout and "total worst-case load 22.93 %" in r.stdout
    r = _bus_load("--fd", "--data-bitrate", "2000000")
    assert r.returncode == 1 and "OVER LIMIT" in r.stdout
    r = _bus_load("--data-bitrate", "2000000")
    assert r.returncode == 2 and "needs a CAN FD DBC" in r.stderr
