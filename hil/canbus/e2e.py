"""End-to-end protection of CAN frames, AUTOSAR E2E profile 1 style. Pure: no I/O, time is passed in.

Sender side (done by :class:`hil.canbus.codec.Encoder`): every cyclic frame carries a 4-bit alive
counter (+1 mod 16 per frame) and a CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF, not reflected)
computed over

    data ID low byte, data ID high byte, then every payload byte except the CRC byte

(the CRC byte is *excluded*, not zeroed). The data ID is the 11-bit arbitration ID. Differences from
AUTOSAR profile 1 proper: the CRC uses the J1850 init/xor-out 0xFF (profile 1 chains with start value 0,
net init 0x00), and the counter uses all 16 values 0..15 (profile 1 skips 15).

Receiver side: one :class:`E2EChecker` per received message turns (counter, CRC ok, DLC ok, time) into
an :class:`E2EState` and keeps counts.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["crc8", "e2e_crc", "E2EState", "E2EChecker", "COUNTER_MODULO"]

COUNTER_MODULO = 16
_POLY = 0x1D


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table(_POLY)


def crc8(data: bytes | bytearray, register: int = 0xFF) -> int:
    """CRC-8 SAE J1850 of ``data`` (poly 0x1D, init 0xFF, xor-out 0xFF); ``crc8(b"123456789") == 0x4B``.

    ``register`` is the shift register before the first byte (0xFF = the standard init). To continue a
    CRC over a second chunk, pass ``crc8(first) ^ 0xFF``: ``crc8(b, crc8(a) ^ 0xFF) == crc8(a + b)``.
    """
    table = _TABLE
    for b in data:
        register = table[register ^ b]
    return register ^ 0xFF


def e2e_crc(data_id: int, payload: bytes | bytearray, crc_byte: int) -> int:
    """The E2E CRC of a frame: over ``data_id`` (low byte, high byte) and ``payload`` minus byte ``crc_byte``."""
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data ID {data_id:#x} does not fit 16 bits")
    seed = crc8(bytes((data_id & 0xFF, data_id >> 8))) ^ 0xFF
    return crc8(payload[:crc_byte] + payload[crc_byte + 1 :], seed)


#: MaxDeltaCounter of the rig's receivers (daemons and replay): a frame whose alive counter moved by 1..3 is
#: valid (the newest data; up to two frames were lost or slots skipped before it); a larger jump is
#: WRONG_SEQUENCE. :class:`E2EChecker` itself defaults to 1.
MAX_DELTA_COUNTER = 3


class E2EState(IntEnum):
    """Receiver verdict for one message (per frame from :meth:`E2EChecker.check`, overall from ``status``)."""

    OK = 0  #: counter advanced by 1..max_delta_counter (or first frame), CRC and DLC good
    REPEATED = 1  #: same counter as the last accepted frame: stale data
    WRONG_SEQUENCE = 2  #: counter jumped by more than max_delta_counter (or went back)
    ERROR = 3  #: CRC or DLC wrong: the frame is garbage
    TIMEOUT = 4  #: no OK frame for longer than the timeout
    NODATA = 5  #: nothing checked yet


class E2EChecker:
    """Counter/CRC/DLC/timeout supervision of one received message.

    :param timeout_s: ``status`` reports TIMEOUT when the last OK frame is older than this.
    :param max_delta_counter: largest accepted counter step; 1 (default) means any lost frame is a
        WRONG_SEQUENCE.

    Rules: a CRC or DLC failure is ERROR and leaves the counter history untouched. Otherwise the counter
    is compared with the last good frame's counter: step 0 → REPEATED, step 1..max_delta_counter → OK,
    anything else → WRONG_SEQUENCE, after which the new counter is taken as the reference so the next
    in-sequence frame is OK again (re-synchronisation). The very first good frame is OK. Only OK frames
    refresh the timeout. Counts: ``ok``, ``repeated``, ``wrong_sequence``, ``error``, ``timeouts`` (the
    number of times the message went into TIMEOUT, counted once per outage).
    """

    __slots__ = ("timeout_s", "max_delta_counter", "ok", "repeated", "wrong_sequence", "error",
                 "timeouts", "last_counter", "last_ok_time", "last_state", "_timed_out")

    def __init__(self, timeout_s: float, max_delta_counter: int = 1) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        if not 1 <= max_delta_counter < COUNTER_MODULO:
            raise ValueError(f"max_delta_counter must be 1..{COUNTER_MODULO - 1}, got {max_delta_counter}")
        self.timeout_s = timeout_s
        self.max_delta_counter = max_delta_counter
        self.ok = self.repeated = self.wrong_sequence = self.error = self.timeouts = 0
        self.last_counter: int | None = None
        self.last_ok_time: float | None = None
        self.last_state: E2EState | None = None
        self._timed_out = False

    def _note_timeout(self, now: float) -> None:
        if (not self._timed_out and self.last_ok_time is not None
                and now - self.last_ok_time > self.timeout_s):
            self._timed_out = True
            self.timeouts += 1

    def check(self, counter: int | None, crc_ok: bool, dlc_ok: bool, now: float) -> E2EState:
        """Judge one received frame; ``counter`` None (message without E2E) skips the sequence check."""
        self._note_timeout(now)
        if not (crc_ok and dlc_ok):
            self.error += 1
            state = E2EState.ERROR
        elif counter is None or self.last_counter is None:
            state = E2EState.OK
        else:
            delta = (counter - self.last_counter) % COUNTER_MODULO
            if delta == 0:
                state = E2EState.REPEATED
            elif delta <= self.max_delta_counter:
                state = E2EState.OK
            else:
                state = E2EState.WRONG_SEQUENCE
        if state is E2EState.OK:
            self.ok += 1
            self.last_counter = counter
            self.last_ok_time = now
            self._timed_out = False
        elif state is E2EState.REPEATED:
            self.repeated += 1
        elif state is E2EState.WRONG_SEQUENCE:
            self.wrong_sequence += 1
            self.last_counter = counter
        self.last_state = state
        return state

    def counts(self) -> dict[str, int]:
        """Verdicts so far: ``{"ok", "repeated", "wrong_sequence", "error"}`` (for stats and reports)."""
        return {"ok": self.ok, "repeated": self.repeated, "wrong_sequence": self.wrong_sequence,
                "error": self.error}

    def status(self, now: float) -> E2EState:
        """TIMEOUT if the last OK frame is older than ``timeout_s``; NODATA before any frame was checked;
        otherwise the verdict on the last checked frame."""
        self._note_timeout(now)
        if self._timed_out:
            return E2EState.TIMEOUT
        if self.last_state is None:
            return E2EState.NODATA
        return self.last_state
