"""The authenticated profile, in the manner of AUTOSAR SecOC, on the CAN FD profile. Pure: no I/O but
:func:`load_key`, time is passed in.

E2E (alive counter + CRC-8, :mod:`hil.canbus.e2e`) protects against random faults; its polynomial is public,
so a malicious node sends frames E2E cannot tell from the genuine ones. This profile (DBC
``dbc/hil_ev_fd_secoc.dbc``, written by ``tools/make_fd_dbc.py``) makes every frame a *secured PDU* of 20
bytes::

    bytes 0..7    authentic PDU: the classical payload with its E2E counter and CRC, zero-padded
    bytes 8..11   <P>_Freshness: the sender's 32-bit freshness value, +1 per frame of the message
    bytes 12..19  <P>_MAC: AES-128 CMAC (NIST SP 800-38B) over data ID (2 bytes, big-endian) + bytes 0..11,
                  truncated to its first 64 bits

The receiver (:class:`Verifier`) acts on a frame only if its MAC verifies under the shared key and its
freshness value is newer than the last one it accepted for that ID (serial-number arithmetic over 2**32, so
the counter may wrap): a node without the key cannot make a frame that is acted on, and a replayed frame
carries a freshness value already used. Differences from AUTOSAR SecOC proper: the freshness value travels
whole (no truncated FV and no freshness value manager); a sender starts it from its clock in µs (the daemons),
so a restarted sender is ahead of everything it sent before; no key management (the key is a file).
"""

from __future__ import annotations

import hmac
from collections import Counter
from pathlib import Path

from cryptography.hazmat.primitives.ciphers.algorithms import AES128
from cryptography.hazmat.primitives.cmac import CMAC

from hil.errors import ConfigError

__all__ = ["KEY_BYTES", "MAC_BYTES", "FV_BYTES", "AUTHENTIC_BYTES", "SECURED_BYTES", "SecOC", "Verifier",
           "load_key", "is_fresh"]

KEY_BYTES = 16
AUTHENTIC_BYTES = 8
FV_BYTES = 4
MAC_BYTES = 8
SECURED_BYTES = AUTHENTIC_BYTES + FV_BYTES + MAC_BYTES
_FV_MOD = 1 << (8 * FV_BYTES)
_MAC_START = AUTHENTIC_BYTES + FV_BYTES


def load_key(path: str | Path) -> bytes:
    """The 128-bit key in ``path``: 32 hex digits (whitespace allowed) or 16 raw bytes; ConfigError (one
    line naming the file) if it is missing, unreadable or anything else."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"--secoc-key {p}: cannot read the key: {exc.strerror or exc}") from None
    text = b"".join(raw.split())
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = raw
    if len(key) != KEY_BYTES:
        raise ConfigError(f"--secoc-key {p}: expected a 128-bit AES key (32 hex digits or 16 bytes), got "
                          f"{len(raw)} bytes")
    return key


def is_fresh(fv: int, last: int | None) -> bool:
    """Whether freshness value ``fv`` is newer than ``last`` (None: nothing accepted yet): 1..2**31 - 1 ahead
    modulo 2**32."""
    return last is None or 0 < (fv - last) % _FV_MOD < _FV_MOD // 2


class SecOC:
    """The shared key of one run, and where each sender's freshness values start (``fv_start``)."""

    __slots__ = ("key", "fv_start")

    def __init__(self, key: bytes, fv_start: int = 0) -> None:
        if len(key) != KEY_BYTES:
            raise ConfigError(f"the authenticated profile needs a {8 * KEY_BYTES}-bit key, got {len(key)} bytes")
        self.key = bytes(key)
        self.fv_start = fv_start % _FV_MOD

    def mac(self, frame_id: int, data: bytes | bytearray) -> bytes:
        """The truncated MAC of a frame: CMAC over the ID (2 bytes, big-endian) and ``data[:12]``."""
        c = CMAC(AES128(self.key))
        c.update(frame_id.to_bytes(2, "big") + bytes(data[:_MAC_START]))
        return c.finalize()[:MAC_BYTES]

    def seal(self, frame_id: int, buf: bytearray, fv: int) -> None:
        """Write freshness value ``fv`` and the MAC into the secured PDU ``buf`` (20 bytes, E2E filled)."""
        buf[AUTHENTIC_BYTES:_MAC_START] = (fv % _FV_MOD).to_bytes(FV_BYTES, "little")
        buf[_MAC_START:SECURED_BYTES] = self.mac(frame_id, buf)


class Verifier:
    """The receive side of one node: MAC and freshness of every frame of the secured messages, with counts.

    :param secoc: the key.
    :param ids: the secured messages' IDs (ID -> name); frames with other IDs are not judged here.
    """

    def __init__(self, secoc: SecOC, ids: dict[int, str]) -> None:
        self.secoc = secoc
        self.ids = dict(ids)
        self.last_fv: dict[int, int] = {}
        self.ok = 0
        self.rejected: Counter[str] = Counter()  # "length", "mac", "freshness"
        self.rejected_by_message: Counter[str] = Counter()

    def accept(self, frame_id: int, data: bytes | bytearray) -> bool:
        """Whether a frame of a secured message is authentic and fresh (then its freshness value is taken as
        the newest); True for IDs this verifier does not judge."""
        name = self.ids.get(frame_id)
        if name is None:
            return True
        why = None
        if len(data) != SECURED_BYTES:
            why = "length"
        elif not hmac.compare_digest(self.secoc.mac(frame_id, data), bytes(data[_MAC_START:SECURED_BYTES])):
            why = "mac"
        else:
            fv = int.from_bytes(data[AUTHENTIC_BYTES:_MAC_START], "little")
            if not is_fresh(fv, self.last_fv.get(frame_id)):
                why = "freshness"
            else:
                self.last_fv[frame_id] = fv
                self.ok += 1
                return True
        self.rejected[why] += 1
        self.rejected_by_message[name] += 1
        return False

    def stats(self) -> dict[str, object]:
        return {"ok": self.ok, "rejected": dict(self.rejected), "rejected_by_message": dict(self.rejected_by_message)}
