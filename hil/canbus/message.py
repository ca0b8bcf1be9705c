"""One DBC message as the codec uses it: the facts about its signals, its E2E layout, the value checks, and
the packing of the raw values.

:class:`MessageInfo` is built once per message when a :class:`~hil.canbus.codec.Codec` loads its DBC.

Raw values are computed as cantools 45.1 computes them (raw = round((v - offset) / scale), Python's round,
identity signals round(v), every other conversion through cantools' own conversion object), with cantools'
range check (|scale| * 1e-6 tolerance, choice values exempt). For messages whose signals are all Intel
(little-endian) integers, not multiplexed, :meth:`MessageInfo.pack` and :meth:`MessageInfo.unpack` put the raw
values into / take them out of the frame as one little-endian integer (shift and mask): the layout comes from
the DBC, and tests hold the bytes equal to cantools' strict encode and the values to its decode. That costs
~1.5 us per frame where cantools' encode call costs ~2-3 us and its decode ~2 us (with the DBC checks they do
per call). Other messages go through cantools (``pack``/``unpack`` are None for them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from cantools.database.conversion import IdentityConversion, LinearConversion

from hil.canbus.e2e import crc8
from hil.canbus.secoc import AUTHENTIC_BYTES, FV_BYTES, MAC_BYTES, SECURED_BYTES
from hil.errors import DbcError

__all__ = ["IDENTITY", "LINEAR", "GENERIC", "NUM_ERRORS", "SignalInfo", "MessageInfo", "scaled"]

#: how a signal converts: raw = round(v) / round((v - offset) / scale) / through its cantools conversion
IDENTITY, LINEAR, GENERIC = 0, 1, 2
NUM_ERRORS = (ValueError, OverflowError, TypeError, KeyError)
_NUMBER = (int, float)
_SECOC_SUFFIXES = ("_Freshness", "_MAC")


def scaled(raw: int, kind: int, scale: float, offset: float, conv: Any) -> Any:
    """The physical value of a raw signal value (the DBC's linear scaling, or cantools' conversion)."""
    if kind == LINEAR:
        return raw * scale + offset
    if kind == IDENTITY:
        return raw
    return conv.raw_to_scaled(raw, False)


def _fmt(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


class SignalInfo:
    """Precomputed facts about one payload signal (the quantiser's and the range check's fast path)."""

    __slots__ = ("name", "kind", "scale", "offset", "lo", "hi", "minimum", "maximum", "unit", "conv",
                 "choices", "raw_min", "raw_max", "start", "mask", "signed", "intel_int")

    def __init__(self, sig: Any) -> None:
        conv = sig.conversion
        self.name: str = sig.name
        self.start: int = sig.start
        self.mask: int = (1 << sig.length) - 1
        self.signed: bool = sig.is_signed
        self.intel_int: bool = sig.byte_order == "little_endian" and not conv.is_float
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
        self.secured, self.auth_len = self._secured(where, msg)
        e2e = {self.counter_name, self.crc_name, *(s.name for s in msg.signals
                                                   if self.secured and s.name.endswith(_SECOC_SUFFIXES))}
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

        #: (name, minimum, maximum) of every payload signal, for Codec.clamp (no bound: +-inf, never hit)
        self.bounds = tuple((x.name, -math.inf if x.minimum is None else x.minimum,
                             math.inf if x.maximum is None else x.maximum) for x in self.sigs)
        self._raw_plan = tuple((x.name, x.kind, x.scale, x.offset, x.lo, x.hi, x, bmin, bmax)
                               for x, (_n, bmin, bmax) in zip(self.sigs, self.bounds))
        self._n = len(self.sigs)
        packable = (not msg.is_multiplexed() and all(
            sig.byte_order == "little_endian" and not sig.conversion.is_float for sig in msg.signals))
        self.pack = self._pack if packable else None
        self.unpack = self._unpack if packable else None
        self.counter_start = next((c.start for c in counters), 0)
        self._pack_plan = tuple((x.start, x.mask) for x in self.sigs)
        self._unpack_plan = tuple((x.name, x.kind, x.scale, x.offset, x.start, x.mask,
                                   (1 << (x.mask.bit_length() - 1)) if x.signed else 0, x.conv)
                                  for x in self.sigs)

    def clamped(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """Copy of ``values`` with every numeric payload signal saturated into its DBC [min, max] (NaN, strings
        and unknown keys pass through unchanged: encode then rejects what it must)."""
        out = dict(values)
        for name, lo, hi in self.bounds:
            v = out.get(name)
            if v is None or type(v) is str:
                continue
            if v < lo:
                out[name] = lo
            elif v > hi:
                out[name] = hi
        return out

    def raws(self, values: Mapping[str, Any], clamp: bool = False) -> list[int]:
        """The raw value of every payload signal (DBC order) as cantools' strict encode computes it; raises
        DbcError naming the problem where strict encode would raise. Counter/CRC keys are allowed (ignored).
        ``clamp``: of ``clamped(values)``, without building the copy."""
        out: list[int] = []
        append = out.append
        try:
            for name, kind, scale, offset, lo, hi, s, bmin, bmax in self._raw_plan:
                v = values[name]
                if not isinstance(v, _NUMBER):  # cantools encodes only int/float (and choice names)
                    if kind != GENERIC or not isinstance(v, str):
                        raise TypeError
                elif clamp:
                    if v < bmin:
                        v = bmin
                    elif v > bmax:
                        v = bmax
                if kind == LINEAR:
                    if not lo <= v <= hi:
                        raise ValueError
                    append(round((v - offset) / scale))
                elif kind == IDENTITY:
                    if not lo <= v <= hi:
                        raise ValueError
                    append(round(v))
                elif isinstance(v, str):
                    append(s.conv.choice_to_number(v))
                else:
                    raw = s.conv.numeric_scaled_to_raw(v)
                    if not (s.choices and raw in s.choices) and not lo <= v <= hi:
                        raise ValueError
                    append(raw)
        except NUM_ERRORS:
            self.check_values(self.clamped(values) if clamp else values)
            raise DbcError(f"{self.name}: cannot encode {dict(values)!r}") from None
        if len(values) != self._n:
            self.check_values(values)  # raises for unknown keys; counter/CRC keys are allowed
        return out

    def _pack(self, raws: list[int], counter: int) -> bytearray:
        """The frame's bytes for payload ``raws`` (from :meth:`raws`) and ``counter``, CRC byte still 0."""
        x = counter << self.counter_start
        for raw, (start, mask) in zip(raws, self._pack_plan):
            x |= (raw & mask) << start
        return bytearray(x.to_bytes(self.dlc, "little"))

    def _unpack(self, data: bytes | bytearray) -> tuple[dict[str, Any], int]:
        """(physical payload values as cantools' decode gives them without choice names, alive counter) of a
        frame of the right length (the counter is 0 for a message without one)."""
        x = int.from_bytes(data, "little")
        out: dict[str, Any] = {}
        for name, kind, scale, offset, start, mask, sign, conv in self._unpack_plan:
            raw = (x >> start) & mask
            if sign and raw & sign:
                raw -= sign << 1
            out[name] = scaled(raw, kind, scale, offset, conv)
        return out, (x >> self.counter_start) & 0xF

    def _secured(self, where: str, msg: Any) -> tuple[bool, int]:
        """(whether the message is a secured PDU of the authenticated profile, its authentic bytes)."""
        fv = [s for s in msg.signals if s.name.endswith("_Freshness")]
        mac = [s for s in msg.signals if s.name.endswith("_MAC")]
        if not fv and not mac:
            return False, self.dlc
        layout = [(s.start, s.length, s.byte_order, s.is_signed) for s in (*fv, *mac)]
        want = [(8 * AUTHENTIC_BYTES, 8 * FV_BYTES, "little_endian", False),
                (8 * (AUTHENTIC_BYTES + FV_BYTES), 8 * MAC_BYTES, "little_endian", False)]
        if self.dlc != SECURED_BYTES or layout != want or self.crc_byte < 0:
            raise DbcError(f"{where}: a secured PDU is {SECURED_BYTES} bytes with E2E, <P>_Freshness at bits "
                           f"{want[0][0]}..{want[1][0] - 1} and <P>_MAC at {want[1][0]}..{8 * SECURED_BYTES - 1}"
                           " (unsigned Intel)")
        return True, AUTHENTIC_BYTES

    def crc_of(self, data: bytes | bytearray) -> int:
        """The E2E CRC of a frame: over the data ID and the authentic bytes but the CRC byte."""
        k = self.crc_byte
        data = data[:self.auth_len]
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
