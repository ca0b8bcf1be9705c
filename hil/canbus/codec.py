"""DBC-driven frame codec: encode/decode with E2E counter and CRC, the in-process quantiser, RX supervision.

The DBC (default :data:`DEFAULT_DBC`) is the single source of truth: cantools loads it, and the frame layout
(bit positions, scaling, ranges) comes from it; :mod:`hil.canbus.message` packs Intel integer signals from that
layout (tested byte-equal to cantools' strict encode), cantools packs the rest. This module adds, per
message, the alive counter and CRC-8 (see :mod:`hil.canbus.e2e`) and checks on load that the messages and
signals the daemons use exist.

The CRC signal ``<P>_CRC`` must be an 8-bit, byte-aligned, unsigned Intel signal: the CRC is written into
that byte (its position comes from the DBC) after cantools has encoded the rest of the frame.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import can
import cantools

from hil.canbus.busload import FD_LENGTHS, BusProfile, worst_case_load
from hil.canbus.e2e import COUNTER_MODULO, E2EChecker, E2EState, crc8
from hil.canbus.message import IDENTITY, LINEAR, MessageInfo, scaled
from hil.canbus.secoc import SecOC, Verifier, load_key
from hil.errors import ConfigError, DbcError

__all__ = ["DEFAULT_DBC", "FD_DBC", "SECOC_DBC", "FD_ENV", "REQUIRED", "Codec", "Encoder", "Quantiser", "Decoded", "RxTracker",
           "dbc_path", "open_codec"]

DEFAULT_DBC = Path(__file__).resolve().parents[2] / "dbc" / "hil_ev.dbc"
#: the CAN FD profile: the same messages as FD frames with the bit-rate switch (tools/make_fd_dbc.py)
FD_DBC = DEFAULT_DBC.with_name("hil_ev_fd.dbc")
#: the authenticated profile on CAN FD (hil/canbus/secoc.py), also written by tools/make_fd_dbc.py
SECOC_DBC = DEFAULT_DBC.with_name("hil_ev_fd_secoc.dbc")
#: ``HIL_CAN_FD=1`` makes the CAN FD profile the default of every command (``--fd`` / ``--no-fd`` decide)
FD_ENV = "HIL_CAN_FD"


def fd_default() -> bool:
    """The CAN FD profile's default from the environment (``HIL_CAN_FD``: 1/yes/true or 0/no/false/empty)."""
    text = os.environ.get(FD_ENV, "").strip().lower()
    if text in ("", "0", "no", "false"):
        return False
    if text in ("1", "yes", "true"):
        return True
    raise DbcError(f"environment {FD_ENV}={os.environ[FD_ENV]!r}: expected 1 or 0")


def dbc_path(dbc: str | Path | None = None, fd: bool | None = None, secoc: bool = False) -> Path:
    """The DBC of a run: ``dbc`` if given, else the authenticated profile's (``secoc``: a key was given), the
    CAN FD profile's (``fd``, default from ``HIL_CAN_FD``) or the classical one."""
    if dbc is not None:
        return Path(dbc)
    if secoc:
        return SECOC_DBC
    return FD_DBC if (fd_default() if fd is None else fd) else DEFAULT_DBC


def open_codec(dbc: str | Path, secoc_key: str | Path | None = None, fv_start: int = 0) -> Codec:
    """The codec of a node that sends: ``dbc``'s; with ``secoc_key`` (a key file, :func:`hil.canbus.secoc.load_key`) that of the
    authenticated profile, whose senders start their freshness values at ``fv_start``."""
    secoc = SecOC(load_key(secoc_key), fv_start) if secoc_key is not None else None
    codec = Codec(dbc, secoc)
    if secoc is None and codec.secured:
        raise DbcError(f"{codec.display}: the authenticated profile needs its key (--secoc-key FILE)")
    if secoc is not None and not codec.secured:
        raise ConfigError(f"--secoc-key: {codec.display} is not the authenticated profile (leave out --dbc, "
                          f"or give {SECOC_DBC.parent.name}/{SECOC_DBC.name})")
    return codec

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


class Encoder:
    """Builds the frames of one message and owns its alive counter.

    ``next_counter`` (0..15) is the counter the next normal :meth:`encode` call puts in the frame.
    """

    __slots__ = ("info", "next_counter", "next_fv", "_encode", "_id", "_dlc", "_fd", "_brs", "_cnt", "_crc",
                 "_k", "_seed", "_secoc", "_auth", "_keyless")

    def __init__(self, info: MessageInfo, secoc: SecOC | None = None) -> None:
        self.info = info
        self.next_counter = 0
        #: the authenticated profile: the freshness value of the next frame (+1 per frame)
        self._secoc = secoc if info.secured else None
        self._keyless = info.secured and secoc is None
        self.next_fv = secoc.fv_start if self._secoc is not None else 0
        self._auth = info.auth_len
        self._encode = info.msg.encode
        self._id = info.frame_id
        self._dlc = info.dlc
        self._fd = info.is_fd
        self._brs = info.brs
        self._cnt = info.counter_name
        self._crc = info.crc_name
        self._k = info.crc_byte
        self._seed = info.crc_seed

    @property
    def name(self) -> str:
        return self.info.name

    def encode(self, values: Mapping[str, Any], timestamp: float = 0.0, *, counter: int | None = None,
               corrupt_crc: bool = False, clamp: bool = False) -> can.Message:
        """Encode ``values`` (every payload signal, physical units) into a frame (CAN FD if the DBC says so).

        Counter and CRC are filled here and need not be in ``values`` (if present they are overwritten).
        ``counter`` forces the alive counter of this one frame (fault injection: repeat, skip) without
        changing ``next_counter``; otherwise the frame gets ``next_counter``, which then advances mod 16.
        ``corrupt_crc`` inverts the CRC byte. ``clamp``: encode :meth:`Codec.clamp`'s copy of ``values``
        (saturated into the DBC's ranges) without building it. Raises DbcError for missing/unknown signals, non-numbers and
        out-of-range values: the same rules as cantools' ``strict=True``, checked by
        :meth:`MessageInfo.raws` (tested equal to cantools), then packed from the DBC's layout by
        :meth:`MessageInfo.pack` (bytes tested equal to cantools' strict encode; cantools itself packs what
        that does not cover), because cantools' strict encode costs 6-9 us per frame.
        """
        if self._keyless:
            raise DbcError(f"{self.info.name}: the authenticated profile cannot send without its key")
        if counter is None:
            c = self.next_counter
        elif type(counter) is int and 0 <= counter < COUNTER_MODULO:
            c = counter
        else:
            raise DbcError(f"{self.info.name}: forced counter must be 0..15, got {counter!r}")
        info = self.info
        raws = info.raws(values, clamp)  # the checks of cantools' strict encode
        cnt = self._cnt
        if info.pack is not None:
            buf = info.pack(raws, c if cnt is not None else 0)
        else:
            buf = self._cantools_encode(info.clamped(values) if clamp else values, c)
        if cnt is not None:
            k, auth = self._k, buf[:self._auth]
            crc = crc8(auth[1:] if k == 0 else auth[:k] + auth[k + 1:], self._seed)
            buf[k] = crc ^ 0xFF if corrupt_crc else crc
            if counter is None:
                self.next_counter = (c + 1) % COUNTER_MODULO
        if self._secoc is not None:
            self._secoc.seal(self._id, buf, self.next_fv)
            self.next_fv += 1
        return can.Message(timestamp=timestamp, arbitration_id=self._id, data=buf, is_extended_id=False,
                           is_fd=self._fd, bitrate_switch=self._brs, dlc=self._dlc, check=False)

    def _cantools_encode(self, values: Mapping[str, Any], counter: int) -> bytearray:
        """cantools packs a message that :meth:`MessageInfo.pack` does not (Motorola, float, multiplexed)."""
        data = dict(values)
        if self._cnt is not None:
            data[self._cnt] = counter
            data[self._crc] = 0  # type: ignore[index]
        try:
            return bytearray(self._encode(data, strict=False))
        except Exception as exc:  # not expected after the check; cantools raises several types
            raise DbcError(f"{self.info.name}: cannot encode {dict(values)!r}: {exc}") from None


class Quantiser:
    """In-process stand-in for a bus round trip of one message: ``q(v) == codec.decode(enc.encode(v)).values``.

    Same arithmetic as cantools 45.1: raw = round((v - offset) / scale) (Python's round, ties to even;
    identity signals raw = round(v), integer-scaled signals via cantools' own conversion), decoded =
    raw * scale + offset; same range check (|scale| * 1e-6 tolerance, choice values exempt), raising
    DbcError where encode would. Values must be int or float (bool and numpy float64 are such; numpy
    float32/int64 are not, for cantools neither), or a choice name for choice signals. Counter/CRC keys
    in ``values`` are ignored, as encode overwrites them.
    """

    __slots__ = ("info", "_plan")

    def __init__(self, info: MessageInfo) -> None:
        self.info = info
        self._plan = tuple((s.name, s.kind, s.scale, s.offset, s.conv) for s in info.sigs)

    @property
    def name(self) -> str:
        return self.info.name

    def linear_terms(self, signal: str) -> tuple[float, float, float, float] | None:
        """(scale, offset, lo, hi) of a linear or identity payload signal, for a compiled :meth:`q`:
        ``raw = round-half-even((v - offset) / scale)``, decoded ``raw * scale + offset``, DbcError unless
        ``lo <= v <= hi``. None for a signal with any other conversion (choices, float signals)."""
        for s in self.info.sigs:
            if s.name == signal:
                if s.kind not in (LINEAR, IDENTITY):
                    return None
                return float(s.scale), float(s.offset), float(s.lo), float(s.hi)
        raise DbcError(f"{self.info.name}: no payload signal {signal!r}")

    def q(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """Quantise ``values`` exactly as the bus would (see the class docstring)."""
        out: dict[str, Any] = {}
        for raw, (name, kind, scale, offset, conv) in zip(self.info.raws(values), self._plan):
            out[name] = scaled(raw, kind, scale, offset, conv)
        return out


class Codec:
    """The DBC, loaded strictly and checked against :data:`REQUIRED`.

    :param path: the DBC file (default :data:`DEFAULT_DBC`; :data:`FD_DBC` is the CAN FD profile). Load errors,
        missing messages or signals, malformed counter/CRC signals and a missing bit rate raise DbcError naming
        the file and what is wrong.

    ``profile`` is the bus the DBC describes (:class:`~hil.canbus.busload.BusProfile`): the nominal bit rate
    from ``Baudrate``; with ``BusType "CAN FD"`` also the data-phase rate from ``BaudrateCANFD``.
    Messages may be CAN FD frames (``VFrameFormat StandardCAN_FD``, lengths up to 64 bytes) only on an FD bus.
    """

    def __init__(self, path: str | Path = DEFAULT_DBC, secoc: SecOC | None = None) -> None:
        self.path = Path(path)
        self.secoc = secoc
        self.display = _display(self.path)
        try:
            self.db = cantools.database.load_file(str(self.path), strict=True)
        except FileNotFoundError:
            raise DbcError(f"{self.display}: no such file") from None
        except Exception as exc:  # cantools raises several unrelated types (ParseError, UnsupportedDatabaseFormatError, ...)
            text = " ".join(str(exc).split())
            raise DbcError(f"{self.display}: cannot load DBC: {text}") from None
        self._by_name: dict[str, MessageInfo] = {}
        self._by_id: dict[int, MessageInfo] = {}
        for name, (prefix, sigs) in REQUIRED.items():
            try:
                msg = self.db.get_message_by_name(name)
            except KeyError:
                raise DbcError(f"{self.display}: message {name} is missing") from None
            have = {s.name for s in msg.signals}
            for sig in (*sigs, "Counter", "CRC"):
                if f"{prefix}_{sig}" not in have:
                    raise DbcError(f"{self.display}: message {name} lacks signal {prefix}_{sig}")
        self.profile = self._profile()
        for msg in self.db.messages:
            if msg.is_extended_frame:
                raise DbcError(f"{self.display}: message {msg.name} must have an 11-bit ID")
            if msg.is_fd and not self.profile.is_fd:
                raise DbcError(f"{self.display}: message {msg.name} is a CAN FD frame on a classical CAN bus "
                               f"(BusType is not \"CAN FD\")")
            if msg.length not in (FD_LENGTHS if msg.is_fd else range(9)):
                kind = f"CAN FD frame: one of {', '.join(map(str, FD_LENGTHS))}" if msg.is_fd \
                    else "classical CAN frame: 0..8"
                raise DbcError(f"{self.display}: message {msg.name} has {msg.length} bytes ({kind})")
            info = MessageInfo(self.display, msg)
            self._by_name[msg.name] = info
            self._by_id[msg.frame_id] = info
        self.secured = any(i.secured for i in self._by_name.values())  # the authenticated profile

    def _profile(self) -> BusProfile:
        attrs = self.db.dbc.attributes if self.db.dbc is not None else {}

        def rate(name: str) -> int:
            attr = attrs.get(name)
            try:
                value = int(attr.value) if attr is not None else 0
            except (TypeError, ValueError):
                value = 0
            if value <= 0:
                raise DbcError(f"{self.display}: needs the bus attribute {name} (bit/s, e.g. BA_ \"{name}\" "
                               f"{500000 if name == 'Baudrate' else 2000000};)")
            return value

        bus_type = attrs.get("BusType")
        is_fd = bus_type is not None and bus_type.value == "CAN FD"
        return BusProfile(rate("Baudrate"), rate("BaudrateCANFD") if is_fd else None)

    def _info(self, name: str) -> MessageInfo:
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
        return Encoder(self._info(msg_name), self.secoc)

    def verifier(self) -> Verifier | None:
        """The authenticated profile's receive check for one node (None without the profile)."""
        if self.secoc is None:
            return None
        return Verifier(self.secoc, {i.frame_id: i.name for i in self._by_name.values() if i.secured})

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
        if info.unpack is not None:
            values, counter = info.unpack(data)
            if info.counter_name is None:
                return Decoded(info.name, values, None, True, True)
            return Decoded(info.name, values, counter, info.crc_of(data) == data[info.crc_byte], True)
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

    def worst_case_load(self) -> float:
        """Worst-case load (0..1) of the DBC's cyclic messages on its bus (:mod:`hil.canbus.busload`)."""
        return worst_case_load(self.profile, ((i.dlc, i.msg.cycle_time / 1000.0, i.is_fd, i.brs, False)
                                              for i in self._by_name.values() if i.msg.cycle_time))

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
        return self._info(msg_name).clamped(values)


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
        self.verifier = codec.verifier()

    def authentic(self, msg: can.Message) -> bool:
        """The authenticated profile: whether ``msg`` carries a valid MAC and a fresh freshness value (always
        True without the profile, and for IDs outside the DBC); a node acts on no frame for which it is
        False (counted in :meth:`secoc_stats`)."""
        v = self.verifier
        return v is None or msg.is_extended_id or v.accept(msg.arbitration_id, msg.data)

    def secoc_stats(self) -> dict[str, Any]:
        """``{"secoc": {...}}`` of the authenticated profile's checks, or {} without it."""
        return {} if self.verifier is None else {"secoc": self.verifier.stats()}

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
