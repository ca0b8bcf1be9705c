"""What both daemons share at the I/O edge: signals, outputs, bus accounting, the status summary."""

from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import can

from hil.canbus.busload import BusProfile
from hil.realtime.rt import RtOptions


class Stop(BaseException):
    """Raised in the loop by the SIGINT/SIGTERM handler: stop cleanly. A BaseException, so that no
    ``except Exception`` on the way (e.g. around an encode) turns a stop into an error."""


#: the stop signals' dispositions before :func:`install_stop_handlers` (for :func:`restore_stop_handlers`)
StopHandlers = dict[int, Any]
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def install_stop_handlers() -> StopHandlers:
    """SIGINT and SIGTERM raise :class:`Stop` (carrying the signal's name) in the main thread, once.
    Returns the handlers they replace, for :func:`restore_stop_handlers` when the daemon ends."""
    received: list[str] = []

    def handler(signum: int, _frame: FrameType | None) -> None:
        if not received:
            received.append(signal.Signals(signum).name)
            raise Stop(signal.Signals(signum).name)

    return {sig: signal.signal(sig, handler) for sig in _STOP_SIGNALS}


def block_stop_signals() -> None:
    """While writing outputs after a stop: ignore further SIGINT/SIGTERM so the files complete."""
    for sig in _STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


def restore_stop_handlers(previous: StopHandlers) -> None:
    """The daemon has ended: SIGINT/SIGTERM as they were before it (a daemon run inside another process
    must not leave them ignored there, nor in the children that process starts later: an ignored
    disposition survives exec). A handler not set from Python (None) goes back to the default."""
    for sig, handler in previous.items():
        signal.signal(sig, signal.SIG_DFL if handler is None else handler)


@dataclass
class TxCounter:
    """Frames this node put on the bus and the worst-case bus time they took (for the bus-load figure), at
    the bit rates of ``profile`` (the DBC's; classical or CAN FD frames as sent)."""

    profile: BusProfile
    frames: int = 0
    bus_time_s: float = 0.0
    errors: int = 0
    last_error: str = ""

    def count(self, msg: can.Message) -> None:
        self.frames += 1
        self.bus_time_s += self.profile.frame_time_s(len(msg.data), is_fd=msg.is_fd, brs=msg.bitrate_switch)

    def stats(self, wall_s: float) -> dict[str, Any]:
        """``tx_frames``, ``tx_bus_time_s``, ``tx_errors``, ``tx_last_error`` and ``bus_load_pct`` over
        ``wall_s``."""
        return {"tx_frames": self.frames, "tx_bus_time_s": self.bus_time_s, "tx_errors": self.errors,
                "tx_last_error": self.last_error or None,
                "bus_load_pct": 100.0 * self.bus_time_s / wall_s if wall_s else None}


@dataclass
class EventLog:
    """A daemon's faults and reactions: kept for its stats, said on stderr, logged to the recording."""

    say: Say
    rec: Any = None
    events: list[tuple[float, str]] = field(default_factory=list)

    def __call__(self, t: float, text: str) -> None:
        self.events.append((t, text))
        self.say(f"t={t:.3f} s: {text}")
        if self.rec is not None:
            self.rec.event(t, text)

    def stats(self) -> list[dict[str, Any]]:
        return [{"t": t, "text": x} for t, x in self.events]


class PeakHold:
    """The largest value of each column since the last row a decimating recorder keeps (every ``every``-th
    row, :data:`hil.record.layout.SLOW_GROUPS`): what a 100 Hz timing trace must show of a 1 kHz loop."""

    def __init__(self, width: int, every: int = 10) -> None:
        self.peaks = [0.0] * width
        self.every = every
        self.rows = 0

    def update(self, values: tuple[float, ...]) -> list[float]:
        """Fold one row in and return the peaks to log with it (reset after a kept row)."""
        out = [max(p, v) for p, v in zip(self.peaks, values)]
        self.peaks = [0.0] * len(out) if self.rows % self.every == 0 else out
        self.rows += 1
        return out


def send(bus: can.BusABC, msg: can.Message, tx: TxCounter, log: Any | None) -> bool:
    """Send one frame (non-blocking) and log it (direction T); a full transmit queue is counted, never raised."""
    msg.timestamp = time.time()
    msg.is_rx = False  # the CAN log's direction flag: sent by this node
    try:
        bus.send(msg, timeout=0.0005)
    except (can.CanError, OSError) as exc:
        tx.errors += 1
        tx.last_error = " ".join(str(exc).split())
        return False
    tx.count(msg)
    if log is not None:
        log.write(msg)
    return True


@dataclass
class DaemonOutputs:
    """Where a daemon writes what it measured (all optional)."""

    rrd: Path | None = None
    rerun_connect: str | None = None
    recording_id: str | None = None
    can_log: Path | None = None
    signals: Path | None = None
    stats: Path | None = None


@dataclass
class RtChoice:
    """The real-time set-up requested on the command line."""

    enabled: bool = True
    cpu: int | None = None
    keep_awake: str = "idle-spinner"
    dma_latency: bool = False
    mlock: bool = True
    fifo_priority: int = 50

    def options(self) -> RtOptions | None:
        if not self.enabled:
            return None
        import os

        cpu = self.cpu
        if cpu is None:
            cpus = sorted(os.sched_getaffinity(0))
            cpu = cpus[-1] if cpus else None
        return RtOptions(fifo_priority=self.fifo_priority, cpu=cpu, keep_awake=self.keep_awake,  # type: ignore[arg-type]
                         mlock=self.mlock,
                         dma_latency=self.dma_latency)


@dataclass
class Say:
    """Progress and status lines on stderr (the daemons' stdout stays free)."""

    prog: str
    quiet: bool = False
    lines: list[str] = field(default_factory=list)

    def __call__(self, text: str) -> None:
        self.lines.append(text)
        if not self.quiet:
            print(f"{self.prog}: {text}", file=sys.stderr, flush=True)
