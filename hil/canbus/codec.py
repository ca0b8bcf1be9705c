"""DBC-driven frame codec: encode/decode with E2E counter and CRC, the in-process quantiser, RX supervision.

The DBC (default :data:`DEFAULT_DBC`) is the single source of truth; there is no hand-written bit packing
here. cantools packs and unpacks; this module adds, per message, the alive counter and CRC-8 (see
:mod:`hil.canbus.e2e`) and checks on load that the messages and signals the daemons use exist.

The CRC signal ``<P>_CRC`` must be an 8-bit, byte-aligned, unsigned Intel signal: the CRC is written into
that byte (its position comes from the DBC) after cantools has encoded the rest of the frame.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import can
import cantools
from cantools.database.conversion import IdentityConversion, LinearConversion

from hil.canbus.e2e import COUNTER_MODULO, E2EChecker, E2EState, crc8
from hil.errors import DbcError

__all__ = ["DEFAULT_DBC", "REQUIRED", "Codec", "Encoder", "Quantiser", "Decoded", "RxTracker"]

DEFAULT_DBC = Path(__file__).resolve().parents[2] / "dbc" / "hil_ev.dbc"

#: message name -> (signal prefix, payload signals) that the daemons rely on; each also has
#: ``<prefix>_Counter`` and ``<prefix>_CRC``.
REQUIRED: dict[str, tuple[str, tuple[str, ...]]] = {
    "MCU_CurrentCmd": ("CurrentCmd", ("IqRef", "IdRef", "Enable", "FbEcho")),
    "INV_Feedback": ("Fb", ("Speed", "Iq", "Id")),
    "VCU_SpeedRequest": ("SpeedReq", ("Speed", "Enable")),
    "INV_Status": ("InvSt", ("Vdc", "State", "Faults", "Torque")),
    "MCU_Status": ("CtrlSt", ("DistEst", "Sliding", "State")),
    "INV_Timing": ("InvTm", ("LatenessUs", "ComputeUs", "FrameAgeUs", "Misses")),
    "MCU_Timing": ("CtrlTm", ("LatenessUs", "ComputeUs", "FrameAgeUs", "Misses")),
    "SIM_GroundTruth": ("GT", ("LoadTorque", "VehicleSpeed", "Grade")),
    "INV_Diag": ("InvDg", ("E2EErrors", "Timeouts", "UnknownFrames", "Uptime")),
    "MCU_Diag": ("CtrlDg", ("E2EErrors", "Timeouts", "UnknownFrames", "Uptime")),
}

_IDENTITY, _LINEAR, _GENERIC = 0, 1, 2
_NUM_ERRORS = (ValueError, OverflowError, TypeError, KeyError)
_NUMBER = (int, float)


class Decoded(NamedTuple):
    """One received frame of a known message.

    ``values`` holds the physical payload values (counter and CRC excluded; choice signals as numbers) and
    is empty when the DLC is wrong. ``counter`` is None when the DLC is wrong or the message has no counter.
    """

    name: str
    values: dict[str, Any]
    counter: int | None
    crc_ok: bool
    dlc_ok: bool


def _display(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _fmt(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


class _Sig:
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
            self.kind = _IDENTITY
        elif type(conv) is LinearConversion and not conv.is_float:
            self.kind = _LINEAR
        else:
            self.kind = _GENERIC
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


class _MsgInfo:
    """A DBC message plus what the codec derived from it."""

    def __init__(self, codec: Codec, msg: Any) -> None:
        self.msg = msg
        self.name: str = msg.name
        self.frame_id: int = msg.frame_id
        self.dlc: int = msg.length
        where = f"{codec.display}: message {msg.name}"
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
        self.sigs = tuple(_Sig(s) for s in msg.signals if s.name not in e2e)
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
            except _NUM_ERRORS:
                raise DbcError(f"{self.name}: signal {s.name} cannot encode {v!r} "
                               f"(range {s.range_text()})") from None
            if s.choices and raw in s.choices:
                continue
            if not s.lo <= v <= s.hi:
                raise DbcError(f"{self.name}: signal {s.name} = {v!r}{s.unit} is outside its range "
                               f"{s.range_text()}")


class Encoder:
    """Builds the frames of one message and owns its alive counter.

    ``next_counter`` (0..15) is the counter the next normal :meth:`encode` call puts in the frame.
    """

    __slots__ = ("info", "next_counter", "_check", "_encode", "_id", "_dlc", "_cnt", "_crc", "_k", "_seed")

    def __init__(self, info: _MsgInfo) -> None:
        self.info = info
        self.next_counter = 0
        self._check = Quantiser(info).q
        self._encode = info.msg.encode
        self._id = info.frame_id
        self._dlc = info.dlc
        self._cnt = info.counter_name
        self._crc = info.crc_name
        self._k = info.crc_byte
        self._seed = info.crc_seed

    @property
    def name(self) -> str:
        return self.info.name

    def encode(self, values: Mapping[str, Any], timestamp: float = 0.0, *, counter: int | None = None,
               corrupt_crc: bool = False) -> can.Message:
        """Encode ``values`` (every payload signal, physical units) into a classical CAN frame.

        Counter and CRC are filled here and need not be in ``values`` (if present they are overwritten).
        ``counter`` forces the alive counter of this one frame (fault injection: repeat, skip) without
        changing ``next_counter``; otherwise the frame gets ``next_counter``, which then advances mod 16.
        ``corrupt_crc`` inverts the CRC byte. Raises DbcError for missing/unknown signals, non-numbers and
        out-of-range values: the same rules as cantools' ``strict=True``, checked by the :class:`Quantiser`
        code (tested equal to cantools), then packed by cantools with ``strict=False``, because the strict
        check alone costs cantools 6-8 us per frame.
        """
        if counter is None:
            c = self.next_counter
        elif type(counter) is int and 0 <= counter < COUNTER_MODULO:
            c = counter
        else:
            raise DbcError(f"{self.info.name}: forced counter must be 0..15, got {counter!r}")
        self._check(values)
        data = dict(values)
        cnt = self._cnt
        if cnt is not None:
            data[cnt] = c
            data[self._crc] = 0  # type: ignore[index]
        try:
            raw = self._encode(data, strict=False)
        except Exception as exc:  # not expected after the check; cantools raises several types
            raise DbcError(f"{self.info.name}: cannot encode {dict(values)!r}: {exc}") from None
        buf = bytearray(raw)
        if cnt is not None:
            k = self._k
            crc = crc8(raw[1:] if k == 0 else raw[:k] + raw[k + 1:], self._seed)
            buf[k] = crc ^ 0xFF if corrupt_crc else crc
            if counter is None:
                self.next_counter = (c + 1) % COUNTER_MODULO
        return can.Message(timestamp=timestamp, arbitration_id=self._id, data=buf, is_extended_id=False,
                           is_fd=False, dlc=self._dlc, check=False)


class Quantiser:
    """In-process stand-in for a bus round trip of one message: ``q(v) == codec.decode(enc.encode(v)).values``.

    Same arithmetic as cantools 45.1: raw = round((v - offset) / scale) (Python's round, ties to even;
    identity signals raw = round(v), integer-scaled signals via cantools' own conversion), decoded =
    raw * scale + offset; same range check (|scale| * 1e-6 tolerance, choice values exempt), raising
    DbcError where encode would. Values must be int or float (bool and numpy float64 are such; numpy
    float32/int64 are not, for cantools neither), or a choice name for choice signals. Counter/CRC keys
    in ``values`` are ignored, as encode overwrites them.
    """

    __slots__ = ("info", "_sigs", "_n")

    def __init__(self, info: _MsgInfo) -> None:
        self.info = info
        self._sigs = tuple((s.name, s.kind, s.scale, s.offset, s.lo, s.hi, s) for s in info.sigs)
        self._n = len(info.sigs)

    @property
    def name(self) -> str:
        return self.info.name

    def q(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """Quantise ``values`` exactly as the bus would (see the class docstring)."""
        out: dict[str, Any] = {}
        try:
            for name, kind, scale, offset, lo, hi, s in self._sigs:
                v = values[name]
                if not isinstance(v, _NUMBER):  # cantools encodes only int/float (and choice names)
                    if kind != _GENERIC or not isinstance(v, str):
                        raise TypeError
                if kind == _LINEAR:
                    raw = round((v - offset) / scale)
                    if not lo <= v <= hi:
                        raise ValueError
                    out[name] = raw * scale + offset
                elif kind == _IDENTITY:
                    raw = round(v)
                    if not lo <= v <= hi:
                        raise ValueError
                    out[name] = raw
                else:
                    conv = s.conv
                    if isinstance(v, str):
                        raw = conv.choice_to_number(v)
                    else:
                        raw = conv.numeric_scaled_to_raw(v)
                        if not (s.choices and raw in s.choices) and not lo <= v <= hi:
                            raise ValueError
                    out[name] = conv.raw_to_scaled(raw, False)
        except _NUM_ERRORS:
            self.info.check_values(values)
            raise DbcError(f"{self.info.name}: cannot encode {dict(values)!r}") from None
        if len(values) != self._n:
            self.info.check_values(values)  # raises for unknown keys; counter/CRC keys are allowed
        return out


class Codec:
    """The DBC, loaded strictly and checked against :data:`REQUIRED`.

    :param path: the DBC file (default :data:`DEFAULT_DBC`). Load errors, missing messages or signals and
        malformed counter/CRC signals raise DbcError naming the file and what is wrong.
    """

    def __init__(self, path: str | Path = DEFAULT_DBC) -> None:
        self.path = Path(path)
        self.display = _display(self.path)
        try:
            self.db = cantools.database.load_file(str(self.path), strict=True)
        except FileNotFoundError:
            raise DbcError(f"{self.display}: no such file") from None
        except Exception as exc:  # cantools raises several unrelated types (ParseError, UnsupportedDatabaseFormatError, ...)
            text = " ".join(str(exc).split())
            raise DbcError(f"{self.display}: cannot load DBC: {text}") from None
        self._by_name: dict[str, _MsgInfo] = {}
        self._by_id: dict[int, _MsgInfo] = {}
        for name, (prefix, sigs) in REQUIRED.items():
            try:
                msg = self.db.get_message_by_name(name)
            except KeyError:
                raise DbcError(f"{self.display}: message {name} is missing") from None
            have = {s.name for s in msg.signals}
            for sig in (*sigs, "Counter", "CRC"):
                if f"{prefix}_{sig}" not in have:
                    raise DbcError(f"{self.display}: message {name} lacks signal {prefix}_{sig}")
        for msg in self.db.messages:
            if msg.is_extended_frame or msg.is_fd or msg.length > 8:
                raise DbcError(f"{self.display}: message {msg.name} must be a classical CAN frame with an "
                               f"11-bit ID and DLC <= 8")
            info = _MsgInfo(self, msg)
            self._by_name[msg.name] = info
            self._by_id[msg.frame_id] = info

    def _info(self, name: str) -> _MsgInfo:
        try:
            return self._by_name[name]
        except KeyError:
            raise DbcError(f"{self.display}: no message named {name!r}") from None

    @property
    def message_names(self) -> list[str]:
        """All message names, in DBC order."""
        return list(self._by_name)

    def encoder(self, msg_name: str) -> Encoder:
        """A new :class:`Encoder` (with its own counter starting at 0) for ``msg_name``."""
        return Encoder(self._info(msg_name))

    def quantiser(self, msg_name: str) -> Quantiser:
        """A :class:`Quantiser` for ``msg_name``."""
        return Quantiser(self._info(msg_name))

    def decode(self, msg: can.Message) -> Decoded | None:
        """Decode a received frame; None for IDs not in the DBC (and for extended, remote or error frames).

        Never raises on a payload: a wrong length gives ``dlc_ok=False`` and empty values; a wrong CRC gives
        ``crc_ok=False`` with the values as decoded.
        """
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return None
        info = self._by_id.get(msg.arbitration_id)
        if info is None:
            return None
        data = msg.data
        if len(data) != info.dlc:
            return Decoded(info.name, {}, None, False, False)
        values = info.msg.decode(data, decode_choices=False)
        if info.counter_name is None:
            return Decoded(info.name, values, None, True, True)
        counter = values.pop(info.counter_name)
        crc = values.pop(info.crc_name)
        return Decoded(info.name, values, counter, info.crc_of(data) == crc, True)

    def frame_id(self, name: str) -> int:
        """The arbitration ID of ``name``."""
        return self._info(name).frame_id

    def name_of(self, frame_id: int) -> str | None:
        """The message name of ``frame_id``, or None if unknown."""
        info = self._by_id.get(frame_id)
        return None if info is None else info.name

    def cycle_time_s(self, msg_name: str) -> float:
        """``GenMsgCycleTime`` of ``msg_name`` in seconds; DbcError if the message is not cyclic."""
        info = self._info(msg_name)
        if not info.msg.cycle_time:
            raise DbcError(f"{self.display}: message {msg_name} has no GenMsgCycleTime")
        return info.msg.cycle_time / 1000.0

    def initial_values(self, msg_name: str) -> dict[str, Any]:
        """Physical ``GenSigStartValue`` of every payload signal (0 raw where unset), ready for ``encode``."""
        info = self._info(msg_name)
        out = {}
        for s in info.sigs:
            r = info.msg.get_signal_by_name(s.name).raw_initial or 0
            out[s.name] = s.conv.raw_to_scaled(r if s.conv.is_float else int(r), False)
        return out

    def senders(self, msg_name: str) -> list[str]:
        """The sending node(s) of ``msg_name``."""
        return list(self._info(msg_name).msg.senders)

    def tx_ids(self, *nodes: str) -> frozenset[int]:
        """IDs of all messages sent by any of ``nodes`` (e.g. ``tx_ids("PLANT", "VCU")`` for hil-plant)."""
        known = {n.name for n in self.db.nodes}
        for node in nodes:
            if node not in known:
                raise DbcError(f"{self.display}: no node {node!r} (known: {', '.join(sorted(known))})")
        return frozenset(i.frame_id for i in self._by_name.values() if set(i.msg.senders) & set(nodes))

    def clamp(self, msg_name: str, values: Mapping[str, Any]) -> dict[str, Any]:
        """Copy of ``values`` with every numeric payload signal saturated into its DBC [min, max].

        For producers whose quantities may exceed a frame's range (timing, counts, estimates). NaN and
        unknown keys pass through unchanged (encode then rejects them).
        """
        info = self._info(msg_name)
        out = dict(values)
        for k, v in values.items():
            s = info.sig_by_name.get(k)
            if s is None or isinstance(v, str):
                continue
            if s.minimum is not None and v < s.minimum:
                out[k] = s.minimum
            elif s.maximum is not None and v > s.maximum:
                out[k] = s.maximum
        return out


class RxTracker:
    """Receive-side supervision for one node. Pure: time is passed in.

    :param codec: the codec.
    :param supervise: names of the messages this node needs (reported by :meth:`statuses`).
    :param timeouts: per-message timeout override in seconds.
    :param timeout_cycles: default timeout as a multiple of the message's cycle time (default 3).
    :param max_delta_counter: passed to every :class:`E2EChecker`.

    Every message of the DBC gets a checker; only OK frames update :meth:`latest` and
    :meth:`latest_time`. Frames with IDs outside the DBC are counted in ``unknown_frames``.
    """

    def __init__(self, codec: Codec, supervise: Iterable[str], *, timeouts: Mapping[str, float] | None = None,
                 timeout_cycles: float = 3.0, max_delta_counter: int = 1) -> None:
        self.codec = codec
        self.supervised = tuple(supervise)
        timeouts = dict(timeouts or {})
        for name in (*self.supervised, *timeouts):
            codec._info(name)
        self.checkers: dict[str, E2EChecker] = {}
        for name in codec.message_names:
            t = timeouts.get(name)
            if t is None:
                ct = codec._info(name).msg.cycle_time
                t = timeout_cycles * ct / 1000.0 if ct else 1.0
            self.checkers[name] = E2EChecker(t, max_delta_counter)
        self._latest: dict[str, tuple[dict[str, Any], float]] = {}
        self.unknown_frames = 0

    def on_frame(self, msg: can.Message, now: float) -> tuple[Decoded | None, E2EState]:
        """Decode and check one received frame: (None, NODATA) for an unknown ID, else (decoded, verdict)."""
        d = self.codec.decode(msg)
        if d is None:
            self.unknown_frames += 1
            return None, E2EState.NODATA
        state = self.checkers[d.name].check(d.counter, d.crc_ok, d.dlc_ok, now)
        if state is E2EState.OK:
            self._latest[d.name] = (d.values, now)
        return d, state

    def status(self, name: str, now: float) -> E2EState:
        """The checker's status of ``name`` (TIMEOUT, NODATA, or the last frame's verdict)."""
        try:
            return self.checkers[name].status(now)
        except KeyError:
            raise DbcError(f"{self.codec.display}: no message named {name!r}") from None

    def statuses(self, now: float) -> dict[str, E2EState]:
        """Status of every supervised message."""
        return {n: self.checkers[n].status(now) for n in self.supervised}

    def latest(self, name: str) -> dict[str, Any] | None:
        """Payload values of the last OK frame of ``name`` (None before the first)."""
        entry = self._latest.get(name)
        return None if entry is None else entry[0]

    def latest_time(self, name: str) -> float | None:
        """The ``now`` at which the last OK frame of ``name`` arrived (None before the first)."""
        entry = self._latest.get(name)
        return None if entry is None else entry[1]
