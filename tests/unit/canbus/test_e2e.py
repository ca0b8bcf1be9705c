"""CRC-8 SAE J1850 and the E2E receiver state machine."""

from __future__ import annotations

import random

import pytest

from hil.canbus.e2e import E2EChecker, E2EState, crc8, e2e_crc
from tests.reference import crc8_sae_j1850

S = E2EState




def test_check_value():
    assert crc8(b"123456789") == 0x4B


@pytest.mark.parametrize(
    "hexdata, expected",  # AUTOSAR SWS CRC Library, Crc_CalculateCRC8 examples
    [("00000000", 0x59), ("F20183", 0x37), ("0FAA0055", 0x79), ("00FF5511", 0xB8),
     ("332255AABBCCDDEEFF", 0xCB), ("926B55", 0x8C), ("FFFFFFFF", 0x74)],
)
def test_autosar_examples(hexdata, expected):
    assert crc8(bytes.fromhex(hexdata)) == expected


def test_empty_input_is_init_xor_out():
    assert crc8(b"") == 0x00


def test_table_matches_bitwise_reference():
    rng = random.Random(1)
    for n in range(0, 12):
        for _ in range(50):
            data = bytes(rng.randrange(256) for _ in range(n))
            assert crc8(data) == crc8_sae_j1850(data)


def test_chaining():
    a, b = b"\x12\x34", b"\x56\x78\x9a"
    assert crc8(b, crc8(a) ^ 0xFF) == crc8(a + b)


def test_e2e_crc_covers_data_id_low_high_and_excludes_crc_byte():
    payload = bytes([0xAA, 0x01, 0x02, 0x03])
    # data ID 0x0060: low byte 0x60 then high byte 0x00; byte 0 (the CRC) excluded
    assert e2e_crc(0x060, payload, 0) == crc8_sae_j1850(bytes([0x60, 0x00, 0x01, 0x02, 0x03]))
    assert e2e_crc(0x710, payload, 2) == crc8_sae_j1850(bytes([0x10, 0x07, 0xAA, 0x01, 0x03]))
    # the CRC byte's own value does not matter
    assert e2e_crc(0x060, b"\x00" + payload[1:], 0) == e2e_crc(0x060, payload, 0)
    # the data ID matters
    assert e2e_crc(0x060, payload, 0) != e2e_crc(0x050, payload, 0)


def run(checker: E2EChecker, frames):
    """frames: (counter, crc_ok, dlc_ok, now) tuples -> list of states."""
    return [checker.check(*f) for f in frames]


def test_in_sequence_with_wrap_is_ok():
    c = E2EChecker(timeout_s=0.03)
    states = run(c, [((k % 16), True, True, k * 0.01) for k in range(40)])
    assert states == [S.OK] * 40
    assert c.ok == 40 and c.repeated == c.wrong_sequence == c.error == 0


def test_repeated_skipped_and_resync():
    c = E2EChecker(timeout_s=1.0)
    states = run(c, [(3, True, True, 0), (4, True, True, 1e-3), (4, True, True, 2e-3), (5, True, True, 3e-3),
                     (7, True, True, 4e-3), (8, True, True, 5e-3), (2, True, True, 6e-3), (3, True, True, 7e-3)])
    assert states == [S.OK, S.OK, S.REPEATED, S.OK, S.WRONG_SEQUENCE, S.OK, S.WRONG_SEQUENCE, S.OK]
    assert (c.ok, c.repeated, c.wrong_sequence, c.error) == (5, 1, 2, 0)


def test_max_delta_counter_allows_lost_frames():
    c = E2EChecker(timeout_s=1.0, max_delta_counter=3)
    assert run(c, [(14, True, True, 0), (1, True, True, 0), (5, True, True, 0), (6, True, True, 0)]) == [
        S.OK, S.OK, S.WRONG_SEQUENCE, S.OK]


def test_crc_or_dlc_error_does_not_touch_the_history():
    c = E2EChecker(timeout_s=1.0)
    states = run(c, [(0, True, True, 0), (9, False, True, 0.001), (1, True, False, 0.002), (1, True, True, 0.003)])
    # the bad frames' counters (9, 1) were not taken: 0 -> 1 is in sequence
    assert states == [S.OK, S.ERROR, S.ERROR, S.OK]
    assert c.error == 2 and c.ok == 2


def test_error_on_first_frame_then_first_good_frame_is_ok():
    c = E2EChecker(timeout_s=1.0)
    assert c.status(0.0) == S.NODATA
    assert run(c, [(5, False, True, 0.0), (11, True, True, 0.001)]) == [S.ERROR, S.OK]


def test_status_timeout_counted_once_per_outage_and_recovery():
    c = E2EChecker(timeout_s=0.030)
    assert c.status(0.0) == S.NODATA
    c.check(0, True, True, 0.000)
    assert c.status(0.030) == S.OK  # exactly the timeout: not yet
    assert c.status(0.031) == S.TIMEOUT
    assert c.status(0.500) == S.TIMEOUT
    assert c.timeouts == 1
    # the peer kept counting while silent: first frame back is out of sequence, still TIMEOUT until OK
    assert c.check(9, True, True, 0.600) == S.WRONG_SEQUENCE
    assert c.status(0.600) == S.TIMEOUT
    assert c.check(10, True, True, 0.601) == S.OK
    assert c.status(0.602) == S.OK
    assert c.status(0.700) == S.TIMEOUT
    assert c.timeouts == 2


def test_timeout_noticed_by_check_without_status_calls():
    c = E2EChecker(timeout_s=0.01)
    c.check(0, True, True, 0.0)
    c.check(1, True, True, 1.0)  # a 1 s gap, never polled
    assert c.timeouts == 1


def test_repeated_frames_do_not_refresh_the_timeout():
    c = E2EChecker(timeout_s=0.030)
    c.check(0, True, True, 0.0)
    for k in range(1, 10):
        assert c.check(0, True, True, k * 0.01) == S.REPEATED
    assert c.status(0.09) == S.TIMEOUT


def test_status_reports_last_verdict_within_timeout():
    c = E2EChecker(timeout_s=1.0)
    c.check(0, True, True, 0.0)
    c.check(0, True, True, 0.1)
    assert c.status(0.2) == S.REPEATED
    c.check(1, False, True, 0.3)
    assert c.status(0.4) == S.ERROR


def test_message_without_counter_skips_sequence_check():
    c = E2EChecker(timeout_s=1.0)
    assert run(c, [(None, True, True, 0), (None, True, True, 0), (None, False, True, 0)]) == [S.OK, S.OK, S.ERROR]


@pytest.mark.parametrize("kwargs", [{"timeout_s": 0}, {"timeout_s": 1, "max_delta_counter": 0},
                                    {"timeout_s": 1, "max_delta_counter": 16}])
def test_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        E2EChecker(**kwargs)


def test_state_enum_order():
    assert [s.name for s in E2EState] == ["OK", "REPEATED", "WRONG_SEQUENCE", "ERROR", "TIMEOUT", "NODATA"]
