"""What both daemons do the same way: open bus and outputs, the real-time set-up, stop on a signal, send
and log frames, forward a node's events, finish (outputs and stats written, one summary line).

A daemon is a protocol node (:mod:`hil.node`) plus a loop; subclasses provide the loop (``_body``), the
announcement and the summary, and their part of the stats.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import can

from hil.canbus.bus import open_bus
from hil.canbus.codec import DEFAULT_DBC, open_codec
from hil.daemon.common import (DaemonOutputs, EventLog, RtChoice, Say, Stop, TxCounter, block_stop_signals,
                               install_stop_handlers, restore_stop_handlers, send)
from hil.app.lifecycle import release_stop_signals
from hil.daemon.outputs import finish_outputs, open_outputs
from hil.errors import BusError, PeerLostError, RecordingError


@dataclass
class DaemonSettings:
    """Options every daemon has (``hil.daemon.args.add_common_daemon_args``)."""

    bus: str
    lockstep: bool = False
    dbc: str | None = None
    secoc_key: str | None = None  # the authenticated profile's key file
    rt: RtChoice = field(default_factory=RtChoice)
    outputs: DaemonOutputs = field(default_factory=DaemonOutputs)


class DaemonBase:
    """The I/O edge around one node (``self.node``). Subclasses set ``node_name`` and implement ``_body``."""

    node_name = "node"
    node: Any

    def __init__(self, settings: DaemonSettings, say: Say) -> None:
        self.s = settings
        self.say = say
        # freshness values from the clock in µs: a restarted sender is ahead of every frame it sent before
        self.codec = open_codec(settings.dbc or DEFAULT_DBC, settings.secoc_key, int(time.time() * 1e6))
        self.tx = TxCounter(self.codec.profile)
        self.event = EventLog(say)
        self.bus: can.BusABC | None = None
        self.log: Any = None
        self.rec: Any = None
        self.rt_report: Any = None
        self.t_start = 0.0
        self.rx_frames = 0
        self.output_errors: list[str] = []  # outputs that could not be written (exit code 2)
        self.opened_errors: list[str] = []  # outputs that could not be opened
        self.kernel_drops: int | None = None  # frames the kernel dropped for our socket (full receive queue)

    # ------------------------------------------------------------------------------------------ edges
    def _open(self, tx_ids: frozenset[int], signals: tuple[str, ...], *, blueprint: bool) -> None:
        self.bus = open_bus(self.s.bus, own_tx_ids=tx_ids, fd=self.codec.profile.is_fd)
        self.rec, self.log = open_outputs(self.s.outputs, signals, blueprint=blueprint)
        release_stop_signals()  # outputs are open: a stop that came during start-up is handled now
        self.event.rec = self.rec

    def _apply_rt(self) -> None:
        """SCHED_FIFO, affinity, mlockall, keep-awake (real time only)."""
        opts = self.s.rt.options()
        if opts is None or self.s.lockstep:
            return
        from hil.realtime.rt import apply_rt

        self.rt_report = apply_rt(opts)
        self.say(self.rt_report.summary())

    def send_frames(self, msgs: Iterable[can.Message]) -> None:
        """Put a node's frames on the bus (non-blocking; a full queue is counted) and log them."""
        bus = self.bus
        assert bus is not None
        for msg in msgs:
            send(bus, msg, self.tx, self.log)

    def log_rx(self, msg: can.Message) -> None:
        """Log a received frame (direction R: python-can on socketcan marks frames from this host not rx)."""
        msg.is_rx = True
        if self.log is not None:
            self.log.write(msg)

    def _wait_for_peer(self, ready: Callable[[can.Message], bool], hello: can.Message | None,
                       wait_s: float) -> None:
        """Until a frame ``ready`` accepts arrives (sending ``hello`` every 50 ms, if any): other frames are
        counted and logged; PeerLostError after ``wait_s``."""
        from hil.daemon.lockstep import is_handshake

        assert self.bus is not None
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            if hello is not None:
                self.bus.send(hello)
            msg = self.bus.recv(timeout=0.05)
            if msg is None:
                continue
            if ready(msg):
                return
            if not is_handshake(msg):
                self.rx_frames += 1
                self.log_rx(msg)
        raise PeerLostError(f"no controller on --bus {self.s.bus!r} within {wait_s:g} s "
                            "(is hil-ctrl running on the same bus?)")

    def forward_events(self, node: Any) -> None:
        """Say and record the events the node added since the last call."""
        for t, text in node.events.take():
            self.event(t, text)

    # ------------------------------------------------------------------------------------------ life
    def run(self) -> int:
        previous = install_stop_handlers()
        result = "completed"
        try:
            self._start()
            self._body()
        except Stop as sig:
            result = f"stopped by {sig}"
        except PeerLostError:
            result = "peer lost"
            raise
        except BusError:
            result = "bus error"
            raise
        except RecordingError as exc:  # an output that cannot even be opened (a full disk)
            result = "output error"
            self.opened_errors.append(str(exc))
            raise
        finally:
            block_stop_signals()
            try:
                self._finish(result)
            finally:
                restore_stop_handlers(previous)
        return 2 if self.output_errors else 0

    def _start(self) -> None:
        raise NotImplementedError

    def _body(self) -> None:
        if self.s.lockstep:
            self._run_lockstep()
        else:
            self._run_realtime()

    def _run_lockstep(self) -> None:
        raise NotImplementedError

    def _run_realtime(self) -> None:
        raise NotImplementedError

    def node_stats(self) -> dict[str, Any]:
        raise NotImplementedError

    def summary(self, result: str) -> str:
        raise NotImplementedError

    def record(self) -> dict[str, Any]:
        return self.node.trimmed_record()

    def stats(self, result: str) -> dict[str, Any]:
        wall = max(1e-9, time.monotonic() - self.t_start) if self.t_start else 0.0
        return {"node": self.node_name, "result": result, "mode": "lockstep" if self.s.lockstep else "realtime",
                "bus": self.s.bus, "wall_s": wall,
                "rt": self.rt_report.summary() if self.rt_report is not None else "rt: not applied",
                **self.node_stats(), "events": self.event.stats(), **self.tx.stats(wall),
                "log_error": getattr(self.log, "error", None) and str(self.log.error)}

    def _finish(self, result: str) -> None:
        self.forward_events(self.node)
        drops = getattr(self.bus, "kernel_drops", None)  # read before the bus is shut down
        self.kernel_drops = drops() if drops is not None else None
        errors = self.output_errors = finish_outputs(self.s.outputs, self.record(), self.rec, self.log, self.bus,
                                                     self.rt_report, lambda: self.stats(result), self.opened_errors)
        if not self.t_start:  # never got going (bus or peer problem): the error line says it all
            return
        self.say(self.summary(result))
        for e in errors:
            self.say(f"error writing {e}")
