"""Codec: DBC validation, encode/decode with counter and CRC, the quantiser against cantools, RxTracker."""

from __future__ import annotations

import math

import can
import cantools
import numpy as np
import pytest

from hil.canbus.codec import DEFAULT_DBC, REQUIRED, Codec, RxTracker
from hil.canbus.e2e import E2EState
from hil.errors import DbcError
from tests.reference import e2e_crc

S = E2EState
DBC_TEXT = DEFAULT_DBC.read_text()


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DEFAULT_DBC), strict=True)


def ref_crc(frame_id: int, data: bytes) -> int:
    """The E2E CRC of a frame whose CRC sits in byte 0 (our DBC), from the independent reference."""
    return e2e_crc(frame_id, data, 0)


def payload_signals(db, name):
    return [s for s in db.get_message_by_name(name).signals
            if not s.name.endswith(("_Counter", "_CRC"))]


def random_values(rng, sigs, edges=False):
    """Random in-range values; with ``edges`` also exact bounds, half steps (ties) and tolerance edges."""
    out = {}
    for s in sigs:
        lo, hi = s.minimum, s.maximum
        r = rng.random()
        if edges and r < 0.15:
            v = lo if rng.random() < 0.5 else hi
        elif edges and r < 0.3:
            k = int(rng.integers(round(lo / s.scale), round(hi / s.scale)))
            v = (k + 0.5) * s.scale  # a rounding tie (or close to one after float error)
        elif edges and r < 0.4:
            v = (hi + abs(s.scale) * 0.9e-6) if rng.random() < 0.5 else (lo - abs(s.scale) * 0.9e-6)
        else:
            v = lo + (hi - lo) * rng.random()
        if s.scale == 1 and not edges:
            v = int(round(v)) if rng.random() < 0.5 else v
        out[s.name] = float(v) if not isinstance(v, int) else v
    return out


# ---------------------------------------------------------------------------------------------- loading


def test_loads_and_knows_all_required_messages(codec):
    assert set(REQUIRED) <= set(codec.message_names)
    assert len(codec.message_names) == 10


def write_dbc(tmp_path, text):
    p = tmp_path / "x.dbc"
    p.write_text(text)
    return p


def test_missing_signal_names_file_message_and_signal(tmp_path):
    p = write_dbc(tmp_path, DBC_TEXT.replace("Fb_Speed", "Fb_Sped"))
    with pytest.raises(DbcError) as e:
        Codec(p)
    msg = str(e.value)
    assert "x.dbc" in msg and "INV_Feedback" in msg and "Fb_Speed" in msg and "\n" not in msg


def test_missing_message(tmp_path):
    p = write_dbc(tmp_path, DBC_TEXT.replace("MCU_Diag", "MCU_Diagnose"))
    with pytest.raises(DbcError, match=r"x\.dbc: message MCU_Diag is missing"):
        Codec(p)


def test_unparsable_and_missing_files(tmp_path):
    with pytest.raises(DbcError, match=r"x\.dbc: cannot load DBC"):
        Codec(write_dbc(tmp_path, DBC_TEXT.replace("BO_ 96 INV_Feedback: 8 PLANT", "BO_ 96 INV_Feedback 8")))
    with pytest.raises(DbcError, match="no such file"):
        Codec(tmp_path / "nope.dbc")


def test_strict_load_rejects_overlapping_signals(tmp_path):
    p = write_dbc(tmp_path, DBC_TEXT.replace("SG_ Fb_Iq : 32|14", "SG_ Fb_Iq : 30|14"))
    with pytest.raises(DbcError, match="cannot load DBC"):
        Codec(p)


def test_crc_must_be_a_whole_byte(tmp_path):
    text = DBC_TEXT.replace("SG_ Fb_CRC : 0|8@1+", "SG_ Fb_CRC : 0|7@1+")
    with pytest.raises(DbcError, match="Fb_CRC must be an unsigned 8-bit"):
        Codec(write_dbc(tmp_path, text))


# ---------------------------------------------------------------------------------------------- metadata


def test_metadata(codec):
    assert codec.frame_id("INV_Feedback") == 0x060
    assert codec.name_of(0x050) == "MCU_CurrentCmd" and codec.name_of(0x7FF) is None
    assert codec.cycle_time_s("MCU_CurrentCmd") == 0.001
    assert codec.cycle_time_s("INV_Status") == 0.010
    assert codec.cycle_time_s("INV_Diag") == 0.100
    assert codec.senders("VCU_SpeedRequest") == ["VCU"]
    assert codec.tx_ids("CTRL") == {0x050, 0x210, 0x230, 0x710}
    assert codec.tx_ids("PLANT") == {0x060, 0x200, 0x220, 0x300, 0x700}
    assert codec.tx_ids("PLANT", "VCU") == codec.tx_ids("PLANT") | {0x100}
    with pytest.raises(DbcError, match="no node 'ECU'"):
        codec.tx_ids("ECU")
    with pytest.raises(DbcError, match="no message named 'Nope'"):
        codec.encoder("Nope")


def test_initial_values_encode_and_exclude_e2e(codec):
    for name in codec.message_names:
        iv = codec.initial_values(name)
        assert not any(k.endswith(("_Counter", "_CRC")) for k in iv)
        assert all(v == 0 for v in iv.values())
        d = codec.decode(codec.encoder(name).encode(iv))
        assert d.values == iv
    assert codec.initial_values("INV_Status")["InvSt_State"] == 0  # a number, not the choice "INIT"


def test_clamp(codec):
    v = codec.clamp("INV_Timing", {"InvTm_LatenessUs": 1e6, "InvTm_ComputeUs": -5, "InvTm_FrameAgeUs": 80000,
                                   "InvTm_Misses": 3})
    assert v == {"InvTm_LatenessUs": 65535, "InvTm_ComputeUs": 0, "InvTm_FrameAgeUs": 65532, "InvTm_Misses": 3}
    codec.encoder("INV_Timing").encode(v)


def test_encode_with_clamp_is_the_encode_of_the_clamped_copy(codec, db):
    """encode(values, clamp=True) (the transmit path's one pass) gives the bytes of encode(codec.clamp(values)):
    values far outside each signal's range, inside it and at its edges; NaN is still refused by both."""
    rng = np.random.default_rng(77)
    for name in codec.message_names:
        sigs = payload_signals(db, name)
        a, b = codec.encoder(name), codec.encoder(name)
        for _ in range(300):
            v = random_values(rng, sigs, edges=True)
            for s in sigs:
                if rng.random() < 0.3:  # well outside [min, max], either side
                    span = (s.maximum - s.minimum) or 1.0
                    v[s.name] = (s.maximum + span * rng.random() * 3) if rng.random() < 0.5 \
                        else (s.minimum - span * rng.random() * 3)
            assert a.encode(v, clamp=True).data == b.encode(codec.clamp(name, v)).data, (name, v)
        bad = {**random_values(rng, sigs), sigs[0].name: math.nan}
        for enc, values in ((a, bad), (b, codec.clamp(name, bad))):
            with pytest.raises(DbcError):
                enc.encode(values, clamp=enc is a)


# ---------------------------------------------------------------------------------------------- encode


CMD = {"CurrentCmd_IqRef": 12.34, "CurrentCmd_IdRef": -1.5, "CurrentCmd_Enable": 1, "CurrentCmd_FbEcho": 7}


def test_frame_shape_and_crc(codec):
    enc = codec.encoder("MCU_CurrentCmd")
    m = enc.encode(CMD, timestamp=12.5)
    assert isinstance(m, can.Message)
    assert m.arbitration_id == 0x050 and not m.is_extended_id and not m.is_fd and m.dlc == 7 == len(m.data)
    assert m.timestamp == 12.5
    assert m.data[0] == ref_crc(0x050, m.data)
    assert m.data[1] & 0x0F == 0  # first counter
    assert m.data[1] >> 4 == 7  # FbEcho in the high nibble of byte 1
    assert int.from_bytes(m.data[2:4], "little", signed=True) == 1234  # IqRef 12.34 A / 0.01


def test_counter_increments_and_wraps(codec):
    enc = codec.encoder("INV_Feedback")
    v = {"Fb_Speed": 0.0, "Fb_Iq": 0.0, "Fb_Id": 0.0, "Fb_Slot": 0}
    counters = [codec.decode(enc.encode(v)).counter for _ in range(35)]
    assert counters == [k % 16 for k in range(35)]
    assert codec.encoder("INV_Feedback").next_counter == 0  # every encoder has its own counter


def test_forced_counter_and_corrupt_crc(codec):
    enc = codec.encoder("MCU_CurrentCmd")
    enc.encode(CMD)
    enc.encode(CMD)
    rep = codec.decode(enc.encode(CMD, counter=1))  # a repeat, out of band
    assert rep.counter == 1 and rep.crc_ok and enc.next_counter == 2
    bad = codec.decode(enc.encode(CMD, corrupt_crc=True))
    assert bad.counter == 2 and not bad.crc_ok and enc.next_counter == 3
    with pytest.raises(DbcError, match="forced counter must be 0..15"):
        enc.encode(CMD, counter=16)


def test_counter_and_crc_in_values_are_overwritten(codec):
    enc = codec.encoder("MCU_CurrentCmd")
    d = codec.decode(enc.encode({**CMD, "CurrentCmd_Counter": 9, "CurrentCmd_CRC": 0}))
    assert d.counter == 0 and d.crc_ok


def test_out_of_range_names_message_signal_value_and_range(codec):
    enc = codec.encoder("MCU_CurrentCmd")
    with pytest.raises(DbcError) as e:
        enc.encode({**CMD, "CurrentCmd_IqRef": 400.0})
    msg = str(e.value)
    for part in ("MCU_CurrentCmd", "CurrentCmd_IqRef", "400.0", "[-320, 320] A"):
        assert part in msg
    assert enc.next_counter == 0  # a rejected frame does not use a counter value


@pytest.mark.parametrize("bad, match", [
    ({k: v for k, v in CMD.items() if k != "CurrentCmd_Enable"}, "missing signal.*CurrentCmd_Enable"),
    ({**CMD, "CurrentCmd_Bogus": 1}, "unknown signal.*CurrentCmd_Bogus"),
    ({**CMD, "CurrentCmd_IqRef": math.nan}, "CurrentCmd_IqRef cannot encode nan"),
    ({**CMD, "CurrentCmd_IqRef": math.inf}, "CurrentCmd_IqRef cannot encode inf"),
    ({**CMD, "CurrentCmd_IqRef": "x"}, "CurrentCmd_IqRef"),
    ({**CMD, "CurrentCmd_FbEcho": 16}, "CurrentCmd_FbEcho = 16 is outside"),
])
def test_encode_errors_are_one_line(codec, bad, match):
    for f in (codec.encoder("MCU_CurrentCmd").encode, codec.quantiser("MCU_CurrentCmd").q):
        with pytest.raises(DbcError, match=match) as e:
            f(bad)
        assert "\n" not in str(e.value)


def test_choice_names_encode(codec):
    v = {"InvSt_Vdc": 400.0, "InvSt_State": "RUN", "InvSt_Faults": 0b100001, "InvSt_Torque": 10.0}
    d = codec.decode(codec.encoder("INV_Status").encode(v))
    assert d.values["InvSt_State"] == 1 and d.values["InvSt_Faults"] == 33
    assert codec.quantiser("INV_Status").q(v) == d.values
    with pytest.raises(DbcError):
        codec.encoder("INV_Status").encode({**v, "InvSt_State": "BOGUS"})


# ---------------------------------------------------------------------------------------------- decode


def test_round_trip_every_message(codec, db):
    rng = np.random.default_rng(7)
    for name in codec.message_names:
        enc = codec.encoder(name)
        sigs = payload_signals(db, name)
        for _ in range(200):
            v = random_values(rng, sigs)
            m = enc.encode(v)
            d = codec.decode(m)
            assert d.name == name and d.crc_ok and d.dlc_ok
            assert m.data[0] == ref_crc(m.arbitration_id, m.data)
            for s in sigs:
                assert abs(d.values[s.name] - v[s.name]) <= s.scale / 2 * (1 + 1e-9), (name, s.name)


def test_crc_detects_every_single_bit_flip(codec):
    for name in codec.message_names:
        m = codec.encoder(name).encode(codec.initial_values(name))
        for byte in range(len(m.data)):
            for bit in range(8):
                data = bytearray(m.data)
                data[byte] ^= 1 << bit
                d = codec.decode(can.Message(arbitration_id=m.arbitration_id, data=data, is_extended_id=False))
                assert d is not None and not d.crc_ok, (name, byte, bit)


def test_crc_depends_on_the_data_id(codec):
    m = codec.encoder("MCU_Timing").encode(codec.initial_values("MCU_Timing"))
    moved = can.Message(arbitration_id=codec.frame_id("INV_Timing"), data=m.data, is_extended_id=False)
    assert not codec.decode(moved).crc_ok  # same layout, different ID: rejected


def test_unknown_extended_remote_frames_are_not_ours(codec):
    assert codec.decode(can.Message(arbitration_id=0x123, data=b"\x00" * 8, is_extended_id=False)) is None
    assert codec.decode(can.Message(arbitration_id=0x060, data=b"\x00" * 8, is_extended_id=True)) is None
    assert codec.decode(can.Message(arbitration_id=0x060, is_remote_frame=True, dlc=8,
                                    is_extended_id=False)) is None


@pytest.mark.parametrize("n", [0, 1, 7, 9, 64])
def test_wrong_dlc(codec, n):
    d = codec.decode(can.Message(arbitration_id=0x060, data=bytes(range(n)), is_extended_id=False,
                                 is_fd=n > 8, check=False))
    assert d == ("INV_Feedback", {}, None, False, False)


def test_garbage_payloads_never_raise(codec):
    rng = np.random.default_rng(3)
    bad = 0
    for name in codec.message_names:
        fid, n = codec.frame_id(name), len(codec.encoder(name).encode(codec.initial_values(name)).data)
        for _ in range(300):
            data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
            d = codec.decode(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            assert d.dlc_ok and isinstance(d.values, dict) and 0 <= d.counter <= 15
            assert d.crc_ok == (data[0] == ref_crc(fid, data))
            bad += not d.crc_ok
    assert bad > 0.95 * 300 * len(codec.message_names)


def test_decode_equals_cantools_decode_on_any_payload(codec, db):
    """The codec unpacks Intel integer signals itself: every value and counter as cantools' decode has them."""
    rng = np.random.default_rng(5)
    for name in codec.message_names:
        msg = db.get_message_by_name(name)
        assert codec.encoder(name).info.unpack is not None  # this DBC is all Intel integers
        prefix = REQUIRED[name][0]
        for _ in range(500):
            data = rng.integers(0, 256, msg.length, dtype=np.uint8).tobytes()
            d = codec.decode(can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False))
            want = msg.decode(data, decode_choices=False)
            assert d.counter == want.pop(f"{prefix}_Counter")
            want.pop(f"{prefix}_CRC")
            assert d.values == want and [type(v) for v in d.values.values()] == [type(v) for v in want.values()]


def test_motorola_messages_go_through_cantools(tmp_path):
    """A message the codec does not pack itself (a big-endian signal) is packed and unpacked by cantools."""
    text = DBC_TEXT.replace("SG_ Fb_Id : 46|14@1-", "SG_ Fb_Id : 55|14@0-").replace(
        "SG_ Fb_Slot : 60|4@1+ (1,0) [0|15]", "SG_ Fb_Slot : 46|2@1+ (1,0) [0|3]")
    c = Codec(write_dbc(tmp_path, text))
    db = cantools.database.load_file(str(tmp_path / "x.dbc"), strict=True)
    enc = c.encoder("INV_Feedback")
    assert enc.info.pack is None and enc.info.unpack is None
    v = {"Fb_Speed": 1234.5, "Fb_Iq": -100.25, "Fb_Id": 3.0, "Fb_Slot": 2}
    m = enc.encode(v)
    assert bytes(m.data) == db.encode_message("INV_Feedback", {**v, "Fb_Counter": 0, "Fb_CRC": m.data[0]},
                                              strict=True)
    assert m.data[0] == ref_crc(0x060, m.data)
    d = c.decode(m)
    assert d.crc_ok and d.counter == 0 and d.values == c.quantiser("INV_Feedback").q(v)


# ---------------------------------------------------------------------------------------------- quantiser


def cantools_round_trip(db, name, values):
    """Independent: cantools strict encode + decode of the same values, E2E signals set to 0."""
    msg = db.get_message_by_name(name)
    full = {s.name: 0 for s in msg.signals if s.name.endswith(("_Counter", "_CRC"))}
    full.update(values)
    out = msg.decode(msg.encode(full, strict=True), decode_choices=False)
    return {k: v for k, v in out.items() if k in values}


def test_quantiser_is_bit_identical_to_cantools_and_to_the_bus_path(codec, db):
    rng = np.random.default_rng(2024)
    for name in codec.message_names:
        q, enc = codec.quantiser(name), codec.encoder(name)
        sigs = payload_signals(db, name)
        for _ in range(1500):
            v = random_values(rng, sigs, edges=True)
            got = q.q(v)
            want = cantools_round_trip(db, name, v)
            assert got == want, (name, v)
            assert [type(x) for x in got.values()] == [type(want[k]) for k in got]
            assert got == codec.decode(enc.encode(v)).values


def test_quantiser_raises_exactly_when_cantools_does(codec, db):
    rng = np.random.default_rng(99)
    raised = 0
    for name in codec.message_names:
        q = codec.quantiser(name)
        sigs = payload_signals(db, name)
        for _ in range(400):
            v = random_values(rng, sigs, edges=True)
            s = sigs[int(rng.integers(len(sigs)))]
            span = s.maximum - s.minimum
            v[s.name] = float(s.minimum + span * rng.uniform(-0.2, 1.2))
            try:
                cantools_round_trip(db, name, v)
                ok = True
            except Exception:  # noqa: BLE001 - cantools raises EncodeError/ValueError/...
                ok = False
            if ok:
                assert q.q(v) == cantools_round_trip(db, name, v)
            else:
                raised += 1
                with pytest.raises(DbcError):
                    q.q(v)
                with pytest.raises(DbcError):
                    codec.encoder(name).encode(v)
    assert raised > 300


def test_encoder_payload_equals_cantools_strict_encode(codec, db):
    rng = np.random.default_rng(11)
    for name in codec.message_names:
        msg, enc = db.get_message_by_name(name), codec.encoder(name)
        sigs = payload_signals(db, name)
        for k in range(300):
            v = random_values(rng, sigs, edges=True)
            m = enc.encode(v)
            prefix = REQUIRED[name][0]
            want = msg.encode({**v, f"{prefix}_Counter": k % 16, f"{prefix}_CRC": m.data[0]}, strict=True)
            assert bytes(m.data) == want, (name, v)


def test_quantiser_tolerance_edge_matches_cantools(codec, db):
    s = db.get_message_by_name("MCU_CurrentCmd").get_signal_by_name("CurrentCmd_IqRef")
    q = codec.quantiser("MCU_CurrentCmd")
    inside = {**CMD, "CurrentCmd_IqRef": 320 + 0.5e-8}  # within cantools' |scale|*1e-6 tolerance
    outside = {**CMD, "CurrentCmd_IqRef": 320 + 2e-8}
    assert s.scale * 1e-6 == pytest.approx(1e-8)
    assert q.q(inside)["CurrentCmd_IqRef"] == 320.0 == cantools_round_trip(db, "MCU_CurrentCmd", inside)[
        "CurrentCmd_IqRef"]
    with pytest.raises(DbcError):
        q.q(outside)


def test_quantiser_rounds_ties_like_python_round(codec, db):
    q = codec.quantiser("INV_Timing")
    base = {"InvTm_LatenessUs": 0, "InvTm_ComputeUs": 0, "InvTm_FrameAgeUs": 0, "InvTm_Misses": 0}
    for v in (2.5, 3.5, 0.5, 10.5):
        got = q.q({**base, "InvTm_LatenessUs": v})["InvTm_LatenessUs"]
        assert got == round(v) == cantools_round_trip(db, "INV_Timing", {**base, "InvTm_LatenessUs": v})[
            "InvTm_LatenessUs"]
    for v in (2.0, 6.0, 10.0, 65530.0):  # 4 us/bit: ties at odd multiples of 2
        got = q.q({**base, "InvTm_ComputeUs": v})["InvTm_ComputeUs"]
        assert got == cantools_round_trip(db, "INV_Timing", {**base, "InvTm_ComputeUs": v})["InvTm_ComputeUs"]


def test_quantiser_rejects_numpy_float32_like_cantools(codec):
    v = {"Fb_Speed": np.float32(1.0), "Fb_Iq": 0.0, "Fb_Id": 0.0, "Fb_Slot": 0}
    with pytest.raises(DbcError, match="needs an int or float"):
        codec.quantiser("INV_Feedback").q(v)
    with pytest.raises(DbcError, match="needs an int or float"):
        codec.encoder("INV_Feedback").encode(v)
    ok = {"Fb_Speed": np.float64(1.03), "Fb_Iq": 0.0, "Fb_Id": 0.0, "Fb_Slot": 0}  # a float subclass: accepted by both
    assert codec.quantiser("INV_Feedback").q(ok) == codec.decode(codec.encoder("INV_Feedback").encode(ok)).values


# ---------------------------------------------------------------------------------------------- RxTracker


FB = {"Fb_Speed": 1000.0, "Fb_Iq": 5.0, "Fb_Id": 0.0, "Fb_Slot": 0}
REQ = {"SpeedReq_Speed": 1500.0, "SpeedReq_Enable": 1}


def test_tracker_accepts_good_frames_and_times_out(codec):
    rx = RxTracker(codec, ["INV_Feedback", "VCU_SpeedRequest"])
    enc = codec.encoder("INV_Feedback")
    assert rx.status("INV_Feedback", 0.0) == S.NODATA and rx.latest("INV_Feedback") is None
    t = 0.0
    for k in range(5):
        t = k * 0.001
        d, st = rx.on_frame(enc.encode({**FB, "Fb_Speed": 1000.0 + k}), t)
        assert st == S.OK and d.counter == k
    assert rx.latest("INV_Feedback")["Fb_Speed"] == 1004.0 and rx.latest_time("INV_Feedback") == t
    assert rx.status("INV_Feedback", t + 0.003) == S.OK  # default 3 x 1 ms
    assert rx.status("INV_Feedback", t + 0.0031) == S.TIMEOUT
    assert rx.statuses(t + 0.0031) == {"INV_Feedback": S.TIMEOUT, "VCU_SpeedRequest": S.NODATA}
    assert rx.checkers["INV_Feedback"].timeouts == 1


def test_tracker_rejected_frames_keep_last_good_values(codec):
    rx = RxTracker(codec, ["INV_Feedback"])
    enc = codec.encoder("INV_Feedback")
    rx.on_frame(enc.encode(FB), 0.0)
    assert rx.on_frame(enc.encode({**FB, "Fb_Iq": 99.0}, corrupt_crc=True), 0.001)[1] == S.ERROR
    # the corrupt frame used counter 1 but was not taken: the last good counter is still 0
    assert rx.on_frame(enc.encode({**FB, "Fb_Iq": 98.0}, counter=0), 0.002)[1] == S.REPEATED
    enc.next_counter = 9
    assert rx.on_frame(enc.encode({**FB, "Fb_Iq": 97.0}), 0.003)[1] == S.WRONG_SEQUENCE
    assert rx.latest("INV_Feedback")["Fb_Iq"] == 5.0 and rx.latest_time("INV_Feedback") == 0.0
    d, st = rx.on_frame(enc.encode({**FB, "Fb_Iq": 96.0}), 0.004)
    assert st == S.OK and rx.latest("INV_Feedback")["Fb_Iq"] == 96.0
    short = can.Message(arbitration_id=0x060, data=b"\x00\x01", is_extended_id=False)
    assert rx.on_frame(short, 0.005) == (("INV_Feedback", {}, None, False, False), S.ERROR)
    c = rx.checkers["INV_Feedback"]
    assert (c.ok, c.error, c.repeated, c.wrong_sequence) == (2, 2, 1, 1)


def test_tracker_counts_unknown_frames_and_custom_timeouts(codec):
    rx = RxTracker(codec, ["VCU_SpeedRequest"], timeouts={"VCU_SpeedRequest": 0.1})
    assert rx.on_frame(can.Message(arbitration_id=0x555, data=b"", is_extended_id=False), 0.0) == (None, S.NODATA)
    assert rx.on_frame(can.Message(arbitration_id=0x060, data=b"\0" * 8, is_extended_id=True), 0.0)[0] is None
    assert rx.unknown_frames == 2
    rx.on_frame(codec.encoder("VCU_SpeedRequest").encode(REQ), 0.0)
    assert rx.status("VCU_SpeedRequest", 0.09) == S.OK and rx.status("VCU_SpeedRequest", 0.11) == S.TIMEOUT
    rx2 = RxTracker(codec, ["VCU_SpeedRequest"], timeout_cycles=10)
    assert rx2.checkers["VCU_SpeedRequest"].timeout_s == pytest.approx(0.1)
    with pytest.raises(DbcError):
        RxTracker(codec, ["Nope"])
