"""Open the CAN bus named by ``--bus``; drop a node's own frames echoed back by the transport.

Spec syntax (:func:`parse_bus_spec`)::

    vcan0, can0                        bare name = socketcan channel
    socketcan:vcan0                    any python-can interface, then ':', then its channel
    udp_multicast:239.74.163.2[:port]  (fd=False added, open_bus(fd=True) overrides; only inside a private
                                       netns, see netns.py)
    virtual:name                       in-process
    pcan:PCAN_USBBUS1, ...
    ""                                 python-can's own config (~/can.conf, CAN_INTERFACE, CAN_CHANNEL...)
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import os
import socket
import struct
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import can.interfaces
import can.util

from hil.canbus import netns
from hil.errors import BusError, ConfigError

__all__ = ["BusSpec", "parse_bus_spec", "open_bus", "FilteredBus", "vcan_available", "socketcan_supported",
           "DEFAULT_MULTICAST_GROUP", "MAX_RX_PER_CYCLE"]

DEFAULT_MULTICAST_GROUP = "239.74.163.2"
#: frames a daemon handles at most per cycle (the plant between waking and its tick, hil-ctrl per cycle); a
#: flood beyond it waits for the next cycle, so rogue traffic cannot delay a safe-state check (issue 11)
MAX_RX_PER_CYCLE = 64
#: and for at most this share of a cycle (the plant's pre-tick drain: wall time; hil-ctrl: CPU time): 64 frames
#: can take longer than a cycle, and hil-ctrl (one priority above the plant on the same CPU) handling them back
#: to back would starve the plant
RX_BUDGET_CYCLES = 0.25
_SO_MEMINFO, _SK_MEMINFO_VARS, _SK_MEMINFO_DROPS = 55, 9, 8  # linux/sock_diag.h
_ALLOW_ENV = "HIL_ALLOW_MULTICAST"
_SYSFS_NET = Path("/sys/class/net")

@dataclass(frozen=True)
class BusSpec:
    """A parsed ``--bus``: python-can ``interface``, ``channel`` and extra constructor ``kwargs``."""

    interface: str
    channel: Any
    kwargs: dict[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        port = self.kwargs.get("port")
        if port is None:
            return f"{self.interface}:{self.channel}"
        group = f"[{self.channel}]" if ":" in str(self.channel) else self.channel
        return f"{self.interface}:{group}:{port}"

def _known() -> str:
    return ", ".join(sorted(can.interfaces.VALID_INTERFACES))

def _multicast_channel(spec: str, rest: str) -> tuple[str, dict[str, Any]]:
    """Split ``group[:port]`` (IPv6: ``group`` or ``[group]:port``) and check it is a multicast group."""
    kwargs: dict[str, Any] = {"fd": False}
    group, port = rest or DEFAULT_MULTICAST_GROUP, None
    if group.startswith("["):
        group, _, tail = group[1:].partition("]")
        port = tail[1:] if tail.startswith(":") else (tail or None)
    elif group.count(":") == 1:
        group, port = group.split(":")
    try:
        if not ipaddress.ip_address(group).is_multicast:
            raise ValueError
    except ValueError:
        raise ConfigError(f"--bus {spec!r}: {group!r} is not an IP multicast group "
                          f"(e.g. udp_multicast:{DEFAULT_MULTICAST_GROUP})") from None
    if port is not None:
        if not port.isdigit() or not 0 < int(port) < 65535:
            raise ConfigError(f"--bus {spec!r}: port {port!r} must be a number 1..65534")
        kwargs["port"] = int(port)
    return group, kwargs

def parse_bus_spec(spec: str) -> BusSpec:
    """Parse a ``--bus`` value (syntax in the module docstring). Bad specs raise one-line ConfigError."""
    spec = spec.strip()
    if not spec:
        try:
            cfg = dict(can.util.load_config())
        except Exception as exc:  # CanInterfaceNotImplementedError, ValueError from bad port/state
            if '"None"' not in str(exc):  # python-can: 'Unknown interface type "None"' = none configured
                raise ConfigError(f"--bus '': python-can config is unusable: {exc}") from None
            cfg = {}
        interface = cfg.pop("interface", None)
        if not interface:
            raise ConfigError("--bus '': no interface in python-can's config (set CAN_INTERFACE or "
                              "~/can.conf [default] interface=...), or pass e.g. --bus vcan0")
        return BusSpec(interface, cfg.pop("channel", None), cfg)
    if spec == "auto":
        raise ConfigError("--bus 'auto' is resolved by `hil run` (vcan0 if present, else udp_multicast in "
                          "a private network namespace); daemons need a concrete bus")
    interface, sep, channel = spec.partition(":")
    if not sep:
        return BusSpec("socketcan", spec)
    if interface not in can.interfaces.VALID_INTERFACES:
        raise ConfigError(f"--bus {spec!r}: unknown python-can interface {interface!r} (known: {_known()})")
    if interface == "udp_multicast":
        group, kwargs = _multicast_channel(spec, channel)
        return BusSpec(interface, group, kwargs)
    if interface == "socketcan" and not channel:
        raise ConfigError(f"--bus {spec!r}: socketcan needs a channel, e.g. socketcan:vcan0")
    return BusSpec(interface, channel or None)

def _probe_af_can() -> None:
    """Open and close a raw CAN socket; raises OSError/AttributeError where SocketCAN is unavailable."""
    socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()

def socketcan_supported() -> bool:
    """True if the kernel accepts raw CAN sockets."""
    try:
        _probe_af_can()
    except (OSError, AttributeError):
        return False
    return True

def vcan_available(channel: str = "vcan0") -> bool:
    """True if raw CAN sockets work and ``channel`` exists in this network namespace."""
    if not socketcan_supported():
        return False
    try:
        socket.if_nametoindex(channel)
    except OSError:
        return False
    return True

def _check_socketcan(spec: str, channel: str) -> None:
    try:
        _probe_af_can()
    except AttributeError:
        raise BusError(f"--bus {spec!r}: this platform has no SocketCAN (Linux only)") from None
    except OSError as exc:
        if exc.errno in (errno.EAFNOSUPPORT, errno.EPROTONOSUPPORT):
            missing = f"{channel} does not exist" if channel.startswith("vcan") else f"no {channel}"
            raise BusError(
                f"--bus {spec!r}: {missing}: this kernel has no SocketCAN support (socket(AF_CAN): "
                f"{exc.strerror}); on a kernel with CAN create it with `sudo tools/vcan-up.sh` "
                f"(modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0), or here use "
                f"`hil run --bus auto` (udp_multicast in a private network namespace)") from None
        raise BusError(f"--bus {spec!r}: cannot open a CAN socket: {exc}") from None
    try:
        socket.if_nametoindex(channel)
    except OSError:
        if channel.startswith("vcan"):
            raise BusError(f"{channel} does not exist: create it with `sudo tools/vcan-up.sh {channel}` "
                           f"(modprobe vcan; ip link add dev {channel} type vcan; ip link set up {channel})"
                           ) from None
        raise BusError(f"{channel} does not exist (no such network interface; see `ip link`)") from None
    if not _interface_up(channel):
        raise BusError(f"{channel} is down: bring it up with `sudo ip link set up {channel}`"
                       + (f" (or `sudo tools/vcan-up.sh {channel}`)" if channel.startswith("vcan") else ""))

def _interface_up(channel: str) -> bool:
    """IFF_UP of the interface (sysfs); True where that cannot be read (the bind then tells)."""
    try:
        flags = int((_SYSFS_NET / channel / "flags").read_text(), 16)
    except (OSError, ValueError):
        return True
    return bool(flags & 0x1)

class FilteredBus(can.BusABC):
    """Wraps a bus and drops the echoes of this node's own transmissions (11-bit IDs in ``own_ids``).

    udp_multicast delivers every frame back to its sender; a node passes its TX IDs here so that it only
    sees the peers' frames, the same as on socketcan. A received frame with an own ID that is *not* the
    echo of one of this node's recent transmissions (``echoes``: the transport echoes; without it, as on
    socketcan, no own-ID frame is an echo) comes from another transmitter: it is counted in
    ``own_id_foreign`` and delivered, so the node can raise an intrusion. Everything else is delegated to
    the wrapped bus (``inner``), including periodic sending (so socketcan keeps its kernel BCM tasks) and
    filters. ``own_dropped`` counts the dropped echoes, ``malformed`` the received datagrams that were no
    valid CAN frame (dropped: a third node cannot stop a receiver with them).
    """

    #: transmissions remembered for matching their echoes: a receiver draining a backlog (a loaded host, a
    #: stall) reads an echo hundreds of its own frames late, and an echo taken for a foreign frame is a false
    #: intrusion (measured: 267 log lines late, with 64 remembered). ~1.6 s of the plant's own traffic.
    ECHO_WINDOW = 4096

    def __init__(self, inner: can.BusABC, own_ids: Iterable[int], *, echoes: bool = True) -> None:
        self.inner = inner
        self.own_ids = frozenset(own_ids)
        self.echoes = echoes
        self.own_dropped = 0
        self.own_id_foreign = 0
        self.malformed = 0  # received datagrams that were no valid CAN frame (dropped)
        # the transmissions awaiting their echo, oldest first, and for each frame the serials still pending
        self._sent: deque[tuple[tuple[int, bytes], int]] = deque()
        self._pending: dict[tuple[int, bytes], deque[int]] = {}
        self._serial = 0
        self._ready = False
        super().__init__(channel=getattr(inner, "channel", None))
        self._ready = True
        self.channel_info = f"{inner.channel_info} (own IDs dropped: {sorted(self.own_ids)})"
        self._can_protocol = inner.protocol

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Next frame with a foreign ID, or None after ``timeout`` seconds (None: wait forever)."""
        inner_recv, own = self.inner.recv, self.own_ids
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                msg = inner_recv(timeout)
            except can.CanOperationError as exc:
                if exc.__cause__ is None:  # the interface itself failed
                    raise
                # a datagram that is no valid CAN frame (udp_multicast: "could not unpack"; e.g. a third node's
                # 20 bytes without the FD flag): consumed, counted, never a reason to stop the node
                self.malformed += 1
                msg = None
                if deadline is None or deadline > time.monotonic():
                    timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
                    continue
            if msg is None or msg.arbitration_id not in own or msg.is_extended_id:
                return msg
            if not self._is_echo(msg):
                self.own_id_foreign += 1
                return msg
            self.own_dropped += 1
            if deadline is not None:
                timeout = max(0.0, deadline - time.monotonic())

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True

    def _is_echo(self, msg: can.Message) -> bool:
        """Whether ``msg`` is the echo of a remembered transmission of the same frame (its oldest one)."""
        key = (msg.arbitration_id, bytes(msg.data))
        pending = self._pending.get(key) if self.echoes else None
        if not pending:
            return False
        pending.popleft()
        if not pending:
            del self._pending[key]
        return True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        if self.echoes and msg.arbitration_id in self.own_ids:
            key = (msg.arbitration_id, bytes(msg.data))
            self._serial += 1
            self._pending.setdefault(key, deque()).append(self._serial)
            self._sent.append((key, self._serial))
            if len(self._sent) > self.ECHO_WINDOW:  # forget the oldest, if its echo never came
                old, serial = self._sent.popleft()
                pending = self._pending.get(old)
                if pending and pending[0] == serial:
                    pending.popleft()
                    if not pending:
                        del self._pending[old]

    def _send_periodic_internal(self, msgs: Any, period: float, duration: float | None = None,
                                autostart: bool = True, modifier_callback: Any = None) -> Any:
        return self.inner._send_periodic_internal(msgs, period, duration, autostart, modifier_callback)

    def set_filters(self, filters: Any = None) -> None:
        if self._ready:
            self.inner.set_filters(filters)

    @property
    def filters(self) -> Any:  # type: ignore[override]
        return self.inner.filters

    @filters.setter
    def filters(self, filters: Any) -> None:
        self.inner.set_filters(filters)

    @property
    def state(self) -> can.BusState:  # type: ignore[override]
        return self.inner.state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self.inner.state = new_state

    def fileno(self) -> int:
        return self.inner.fileno()

    def kernel_drops(self) -> int | None:
        """Frames the kernel dropped for this node's socket because its receive queue was full (SO_MEMINFO's
        drop count: a flood the process never saw), or None where the transport has no such socket."""
        try:
            fd = self.inner.fileno()
            if fd < 0:
                return None
            with socket.fromfd(fd, socket.AF_INET, socket.SOCK_DGRAM) as s:  # a duplicate of the descriptor
                raw = s.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO, 4 * _SK_MEMINFO_VARS)
        except (OSError, NotImplementedError, AttributeError, ValueError):
            return None
        if len(raw) < 4 * (_SK_MEMINFO_DROPS + 1):
            return None
        return struct.unpack_from("I", raw, 4 * _SK_MEMINFO_DROPS)[0]

    def flush_tx_buffer(self) -> None:
        self.inner.flush_tx_buffer()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.inner.shutdown()


class _CanWarnings(logging.Handler):
    """Holds what python-can logs while a backend opens (e.g. "Kvaser canlib is unavailable."), so that a
    failed open is one line that includes it; after a good open the lines go out as python-can meant."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []
        self.records: list[logging.LogRecord] = []
        self._logger = logging.getLogger("can")

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)
        self.lines.append(" ".join(record.getMessage().split()))

    def __enter__(self) -> _CanWarnings:
        self._propagate = self._logger.propagate
        self._logger.addHandler(self)
        self._logger.propagate = False
        return self

    def __exit__(self, *_exc: object) -> None:
        self._logger.removeHandler(self)
        self._logger.propagate = self._propagate

    def replay(self) -> None:
        for record in self.records:
            self._logger.handle(record)


def open_bus(spec: str | BusSpec, *, receive_own: bool = False, own_tx_ids: Iterable[int] = (),
             fd: bool = False) -> can.BusABC:
    """Open the bus ``spec`` (a ``--bus`` string or a :class:`BusSpec`).

    :param receive_own: deliver this bus's own transmissions back to it (socketcan/virtual
        ``receive_own_messages``; udp_multicast echoes anyway). When True, ``own_tx_ids`` is ignored.
    :param own_tx_ids: IDs this node sends; received frames with these IDs are dropped
        (:class:`FilteredBus`), which removes udp_multicast's echo and gives every transport the same view.
    :param fd: open it for CAN FD frames (python-can ``fd=True``: socketcan CAN_RAW_FD_FRAMES, where a vcan
        needs ``mtu 72``; udp_multicast carries FD frames). A classical bus (the default) refuses to send FD
        frames and udp_multicast drops received ones, as a classical CAN controller would not take them.

    Refuses udp_multicast outside a private network namespace (:func:`hil.canbus.netns.is_private_netns`)
    unless the environment sets ``HIL_ALLOW_MULTICAST=1``. Failures raise one-line BusError/ConfigError.
    """
    bs = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    text = spec if isinstance(spec, str) else str(bs)
    kwargs = dict(bs.kwargs)
    if fd:
        kwargs["fd"] = True
    if bs.interface == "socketcan":
        _check_socketcan(text, str(bs.channel))
    if bs.interface == "udp_multicast":
        if not netns.is_private_netns() and os.environ.get(_ALLOW_ENV) != "1":
            raise BusError(f"--bus {text!r}: refusing udp_multicast outside a private network namespace "
                           f"(this one has interfaces besides lo, so multicast could leave the machine); run "
                           f"inside `unshare -n` with lo set up (tools/run-tests.sh, `hil run --bus auto`) "
                           f"or set {_ALLOW_ENV}=1 if you really mean it")
    elif receive_own:
        kwargs["receive_own_messages"] = True
    warnings = _CanWarnings()
    try:
        with warnings:
            bus = can.Bus(interface=bs.interface, channel=bs.channel, **kwargs)
    except Exception as exc:  # noqa: BLE001 - a backend can fail any way (kvaser without canlib: NameError)
        text_exc = " ".join(str(exc).split()) or type(exc).__name__
        if not isinstance(exc, (can.CanError, OSError, ImportError, ValueError, TypeError)):
            text_exc = f"{type(exc).__name__}: {text_exc}"  # a backend's bug, e.g. kvaser without canlib
        said = f" ({'; '.join(warnings.lines)})" if warnings.lines else ""
        raise BusError(f"--bus {text!r}: cannot open {bs.interface} channel {bs.channel!r}: "
                       f"{text_exc}{said}") from None
    warnings.replay()
    own = frozenset(own_tx_ids)
    if receive_own or not own:
        return bus
    return FilteredBus(bus, own, echoes=bs.interface == "udp_multicast")

