"""The authenticated profile (hil/canbus/secoc.py): the MAC against an independent CMAC (NIST SP 800-38B built
here from the AES block cipher, checked on RFC 4493's vectors), the frame layout read back with cantools from
dbc/hil_ev_fd_secoc.dbc, freshness, and the key file."""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest
from cryptography.hazmat.primitives.ciphers import Cipher, algorithms, modes

from hil.canbus.codec import SECOC_DBC, Codec, RxTracker, open_codec
from hil.canbus.secoc import SecOC, is_fresh, load_key
from hil.errors import ConfigError, DbcError

RFC4493_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
RFC4493_MSG = bytes.fromhex("6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e51"
                            "30c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710")
RFC4493 = {0: "bb1d6929e95937287fa37d129b756746", 16: "070a16b46b4d4144f79bdd9dd04a287c",
           40: "dfa66747de9ae63030ca32611497c827", 64: "51f0bebf7e3b9d92fc49741779363cfe"}
KEY = bytes(range(16))
CMD = {"CurrentCmd_IqRef": 12.5, "CurrentCmd_IdRef": -1.0, "CurrentCmd_Enable": 1, "CurrentCmd_FbEcho": 7}


def _xor(a: bytes, b: bytes) -> bytes:
    return bytes(x ^ y for x, y in zip(a, b))


def _dbl(block: bytes) -> bytes:
    n = int.from_bytes(block, "big") << 1
    if n >> 128:
        n = (n & ((1 << 128) - 1)) ^ 0x87
    return n.to_bytes(16, "big")


def reference_cmac(key: bytes, msg: bytes) -> bytes:
    """AES-CMAC from its definition (SP 800-38B, RFC 4493 section 2.4) on the raw AES block cipher."""
    aes = Cipher(algorithms.AES(key), modes.ECB()).encryptor()
    k1 = _dbl(aes.update(bytes(16)))
    k2 = _dbl(k1)
    blocks = [msg[i:i + 16] for i in range(0, len(msg), 16)] or [b""]
    last = blocks[-1]
    last = _xor(last, k1) if len(last) == 16 else _xor(last + b"\x80" + bytes(15 - len(last)), k2)
    x = bytes(16)
    for block in (*blocks[:-1], last):
        x = aes.update(_xor(x, block))
    return x


@pytest.mark.parametrize("n", sorted(RFC4493))
def test_the_reference_cmac_reproduces_rfc_4493(n):
    assert reference_cmac(RFC4493_KEY, RFC4493_MSG[:n]).hex() == RFC4493[n]


@pytest.fixture()
def codec():
    return Codec(SECOC_DBC, SecOC(KEY, fv_start=1000))


def test_a_secured_frame_is_the_dbc_layout_with_the_truncated_cmac_over_id_authentic_pdu_and_freshness(codec):
    enc = codec.encoder("MCU_CurrentCmd")
    frames = [enc.encode(CMD) for _ in range(3)]
    db = cantools.database.load_file(str(SECOC_DBC), strict=True)
    for i, msg in enumerate(frames):
        assert msg.is_fd and len(msg.data) == 20
        values = db.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
        assert values["CurrentCmd_Freshness"] == 1000 + i  # +1 per frame from the sender's start
        assert values["CurrentCmd_IqRef"] == 12.5 and values["CurrentCmd_Counter"] == i
        assert msg.data[7] == 0  # the 7-byte payload padded to the 8-byte authentic PDU
        mac = reference_cmac(KEY, msg.arbitration_id.to_bytes(2, "big") + bytes(msg.data[:12]))[:8]
        assert bytes(msg.data[12:20]) == mac
        assert values["CurrentCmd_MAC"] == int.from_bytes(mac, "little")
        d = codec.decode(msg)
        assert d.crc_ok and d.dlc_ok and d.values == CMD  # E2E inside the authentic PDU


def test_the_receiver_accepts_each_genuine_frame_once_and_nothing_without_the_key(codec):
    rx = RxTracker(codec, ["MCU_CurrentCmd"])
    enc = codec.encoder("MCU_CurrentCmd")
    first, second = enc.encode(CMD), enc.encode(CMD)
    assert rx.authentic(first) and rx.authentic(second)
    assert not rx.authentic(first)  # a replay: its freshness value was used
    rogue = Codec(SECOC_DBC, SecOC(bytes(16), fv_start=5000)).encoder("MCU_CurrentCmd").encode(CMD)
    assert not rx.authentic(rogue)  # fresh, but no valid MAC without the key
    tampered = enc.encode(CMD)
    tampered.data[2] ^= 0x01  # iq* changed after the MAC (and the CRC) were computed
    assert not rx.authentic(tampered)
    short = Codec().encoder("MCU_CurrentCmd").encode(CMD)  # a classical 7-byte frame on a secured ID
    assert not rx.authentic(short)
    assert rx.authentic(enc.encode(CMD))  # the genuine sender goes on
    assert rx.secoc_stats()["secoc"] == {"ok": 3, "rejected": {"freshness": 1, "mac": 2, "length": 1},
                                         "rejected_by_message": {"MCU_CurrentCmd": 4}}


def test_freshness_is_serial_number_arithmetic_over_32_bits():
    assert is_fresh(5, None) and is_fresh(6, 5) and not is_fresh(5, 5) and not is_fresh(4, 5)
    assert is_fresh(2, 2**32 - 3)  # the counter wrapped
    assert not is_fresh(2**32 - 3, 2)  # old, from before the wrap
    assert not is_fresh(5 + 2**31, 5)  # half the range ahead is not newer


def test_key_files(tmp_path: Path):
    hexkey = tmp_path / "hex.key"
    hexkey.write_text("0001 0203 0405 0607\n08090a0b0c0d0e0f\n")
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(16)))
    assert load_key(hexkey) == load_key(raw) == KEY
    for bad, needle in ((tmp_path / "none.key", "cannot read"), (tmp_path, "cannot read")):
        with pytest.raises(ConfigError, match=needle):
            load_key(bad)
    short = tmp_path / "short.key"
    short.write_text("00112233")
    with pytest.raises(ConfigError, match="128-bit"):
        load_key(short)


def test_the_profile_needs_its_key_to_send_not_to_read():
    codec = Codec(SECOC_DBC)  # reading frames and bus load need no key
    assert codec.secured and 0.25 < codec.worst_case_load() < 0.30
    with pytest.raises(DbcError, match="without its key"):
        codec.encoder("MCU_CurrentCmd").encode(CMD)
    with pytest.raises(DbcError, match="--secoc-key"):
        open_codec(SECOC_DBC)
