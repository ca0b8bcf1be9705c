"""One DBC message as the codec uses it: the facts about its signals, its E2E layout, the value checks.

:class:`MessageInfo` is built once per message when a :class:`~hil.canbus.codec.Codec` loads its DBC.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from cantools.database.conversion import IdentityConversion, LinearConversion

from hil.canbus.e2e import crc8
from hil.errors import DbcError

__all__ = ["IDENTITY", "LINEAR", "GENERIC", "NUM_ERRORS", "SignalInfo", "MessageInfo"]

#: how a signal converts: raw = round(v) / round((v - offset) / scale) / through its cantools conversion
IDENTITY, LINEAR, GENERIC = 0, 1, 2
NUM_ERRORS = (ValueError, OverflowError, TypeError, KeyError)


def _fmt(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


class SignalInfo:
    """Precomputed facts about one payload signal (the quantiser's and the range check's fast path)."""

    __slots__ = ("name", "kind", "scale", "offset", "lo", "hi", "minimum", "maximum", "unit", "conv",
                 "choices", "raw_min", "raw_max")

    def __init__(self, sig: Any) -> None:
        conv = sig.conversion
        self.name: str = sig.name
        self.conv = conv
        self.choices = conv.choices
        self.scale = conv.scale
        self.offset = conv.offset
        if type(conv) is IdentityConversion and not conv.is_float:
            self.kind = IDENTITY
        elif type(conv) is LinearConversion and not conv.is_float:
            self.kind = LINEAR
        else:
            self.kind = GENERIC
        self.minimum = sig.minimum
        self.maximum = sig.maximum
        # exactly cantools' tolerance (Message._assert_signal_values_valid)
        tol = abs(conv.scale) * 1e-6
        self.lo = -math.inf if sig.minimum is None else sig.minimum - tol
        self.hi = math.inf if sig.maximum is None else sig.maximum + tol
        self.unit = f" {sig.unit}" if sig.unit else ""
        bits = sig.length
        self.raw_min = -(1 << (bits - 1)) if sig.is_signed else 0
        self.raw_max = (1 << (bits - 1)) - 1 if sig.is_signed else (1 << bits) - 1

    def range_text(self) -> str:
        return f"[{_fmt(self.minimum)}, {_fmt(self.maximum)}]{self.unit}"


class MessageInfo:
    """A DBC message plus what the codec derived from it."""

    def __init__(self, display: str, msg: Any) -> None:
        self.msg = msg
        self.name: str = msg.name
        self.frame_id: int = msg.frame_id
        self.dlc: int = msg.length
        self.is_fd: bool = bool(msg.is_fd)
        brs = msg.dbc.attributes.get("CANFD_BRS") if msg.dbc is not None else None
        self.brs: bool = self.is_fd and (brs is None or int(brs.value) == 1)
        where = f"{display}: message {msg.name}"
        counters = [s for s in msg.signals if s.name.endswith("_Counter")]
        crcs = [s for s in msg.signals if s.name.endswith("_CRC")]
        if msg.cycle_time and (len(counters) != 1 or len(crcs) != 1):
            raise DbcError(f"{where} is cyclic but lacks exactly one <Prefix>_Counter and one <Prefix>_CRC")
        self.counter_name: str | None = counters[0].name if counters else None
        self.crc_name: str | None = crcs[0].name if crcs else None
        self.crc_byte = -1
        if crcs:
            c = crcs[0]
            if (c.length != 8 or c.start % 8 or c.byte_order != "little_endian" or c.is_signed
                    or c.scale != 1 or c.offset != 0):
                raise DbcError(f"{where}: {c.name} must be an unsigned 8-bit Intel signal on a byte boundary")
            self.crc_byte = c.start // 8
        if counters and (counters[0].length != 4 or counters[0].is_signed or counters[0].scale != 1
                         or counters[0].offset != 0):
            raise DbcError(f"{where}: {counters[0].name} must be an unsigned 4-bit signal with scale 1")
        # CRC register after the data ID bytes (low, high): the constant prefix of every CRC of this message
        self.crc_seed = crc8(bytes((self.frame_id & 0xFF, self.frame_id >> 8))) ^ 0xFF
        e2e = {self.counter_name, self.crc_name}
        self.sigs = tuple(SignalInfo(s) for s in msg.signals if s.name not in e2e)
        self.sig_by_name = {s.name: s for s in self.sigs}
        for s in self.sigs:
            for bound in (s.minimum, s.maximum):
                if bound is None:
                    continue
                raw = s.conv.numeric_scaled_to_raw(bound)
                if not s.raw_min <= raw <= s.raw_max:
                    raise DbcError(f"{where}: signal {s.name} range {s.range_text()} does not fit its "
                                   f"raw range [{s.raw_min}, {s.raw_max}]")

    def crc_of(self, data: bytes | bytearray) -> int:
        k = self.crc_byte
        return crc8(data[1:] if k == 0 else data[:k] + data[k + 1:], self.crc_seed)

    def check_values(self, values: Mapping[str, Any]) -> None:
        """Raise DbcError naming the problem if cantools' strict encode would reject ``values``."""
        if not isinstance(values, Mapping):
            raise DbcError(f"{self.name}: signal values must be a mapping, got {type(values).__name__}")
        missing = [s.name for s in self.sigs if s.name not in values]
        if missing:
            raise DbcError(f"{self.name}: missing signal(s) {', '.join(missing)}")
        extra = sorted(k for k in values if k not in self.sig_by_name and k not in (self.counter_name,
                                                                                   self.crc_name))
        if extra:
            raise DbcError(f"{self.name}: unknown signal(s) {', '.join(map(str, extra))}")
        for s in self.sigs:
            v = values[s.name]
            if not isinstance(v, (int, float, str)):
                raise DbcError(f"{self.name}: signal {s.name} needs an int or float (or a choice name), "
                               f"got {type(v).__module__}.{type(v).__qualname__} {v!r}")
            try:
                if isinstance(v, str):
                    s.conv.choice_to_number(v)
                    continue
                raw = s.conv.numeric_scaled_to_raw(v)
            except NUM_ERRORS:
                raise DbcError(f"{self.name}: signal {s.name} cannot encode {v!r} "
                               f"(range {s.range_text()})") from None
            if s.choices and raw in s.choices:
                continue
            if not s.lo <= v <= s.hi:
                raise DbcError(f"{self.name}: signal {s.name} = {v!r}{s.unit} is outside its range "
                               f"{s.range_text()}")
