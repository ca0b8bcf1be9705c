"""What both daemons share at the I/O edge: signals, outputs, bus accounting, the status summary."""

from __future__ import annotations

import json
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import can

from hil.canbus.busload import BusProfile
from hil.cli.common import add_dbc_args
from hil.realtime.rt import RtOptions


class Stop(BaseException):
    """Raised in the loop by the SIGINT/SIGTERM handler: stop cleanly. A BaseException, so that no
    ``except Exception`` on the way (e.g. around an encode) turns a stop into an error."""


def install_stop_handlers() -> None:
    """SIGINT and SIGTERM raise :class:`Stop` (carrying the signal's name) in the main thread, once."""
    received: list[str] = []

    def handler(signum: int, _frame: FrameType | None) -> None:
        if not received:
            received.append(signal.Signals(signum).name)
            raise Stop(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def block_stop_signals() -> None:
    """While writing outputs after a stop: ignore further SIGINT/SIGTERM so the files complete."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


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
    """Send one frame (non-blocking) and log it; a full transmit queue is counted, never raised."""
    msg.timestamp = time.time()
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


def add_common_daemon_args(p: Any, *, fifo_priority: int = 50) -> None:
    p.add_argument("--bus", required=True, metavar="SPEC",
                   help="CAN bus: vcan0 (socketcan), socketcan:can0, udp_multicast:239.74.163.2 (inside a "
                        "private netns), virtual:NAME, pcan:PCAN_USBBUS1, ... ('' = python-can's own config)")
    add_dbc_args(p)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--realtime", dest="lockstep", action="store_false", default=False,
                      help="run on the wall clock, 1 kHz absolute deadlines (default)")
    mode.add_argument("--lockstep", dest="lockstep", action="store_true",
                      help="deterministic: the plant advances cycle k only once command k has arrived")
    p.add_argument("--no-rt", dest="rt", action="store_false", default=True,
                   help="skip the real-time set-up (SCHED_FIFO, affinity, mlockall, keep-awake)")
    p.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="CPU to pin the loop to (default: the highest allowed CPU; both daemons share it)")
    p.add_argument("--fifo-priority", type=int, default=fifo_priority, metavar="N",
                   help=f"SCHED_FIFO priority of the loop (default: {fifo_priority}; hil-ctrl sits one above "
                        "hil-plant so that its answer preempts the plant's remaining cycle work on a shared CPU)")
    p.add_argument("--keep-awake", choices=("idle-spinner", "none"), default="idle-spinner",
                   help="keep the vCPU out of idle between cycles with a SCHED_IDLE spinner (default) or not")
    p.add_argument("--no-mlock", dest="mlock", action="store_false", default=True,
                   help="do not lock the process's memory (mlockall)")
    p.add_argument("--dma-latency", action="store_true",
                   help="hold /dev/cpu_dma_latency at 0 while running")
    p.add_argument("--rrd", metavar="FILE", type=Path, default=None, help="record to this Rerun .rrd file")
    p.add_argument("--rerun-connect", metavar="ADDR", default=None,
                   help="also stream live to a Rerun viewer at ADDR (host:port, or 'serve[:PORT]' to serve "
                        "on 127.0.0.1)")
    p.add_argument("--recording-id", metavar="ID", default=None,
                   help="Rerun recording id shared by both daemons of a run (default: a new one)")
    p.add_argument("--can-log", metavar="FILE", type=Path, default=None,
                   help="log the bus traffic this daemon sees (.log candump, .asc, .blf, .csv, .mf4)")
    p.add_argument("--signals", metavar="FILE", type=Path, default=None,
                   help="write this daemon's per-cycle record (.npz) on exit")
    p.add_argument("--stats", metavar="FILE", type=Path, default=None,
                   help="write timing and health statistics (.json) on exit")
    p.add_argument("--quiet", "-q", action="store_true", help="only errors on stderr")


def outputs_from_args(args: Any) -> DaemonOutputs:
    return DaemonOutputs(rrd=args.rrd, rerun_connect=args.rerun_connect, recording_id=args.recording_id,
                         can_log=args.can_log, signals=args.signals, stats=args.stats)


def rt_from_args(args: Any) -> RtChoice:
    return RtChoice(enabled=args.rt, cpu=args.cpu, keep_awake=args.keep_awake, dma_latency=args.dma_latency,
                    mlock=args.mlock, fifo_priority=args.fifo_priority)


def write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=float))
    tmp.replace(path)


def open_outputs(out: DaemonOutputs, signals: tuple[str, ...], *, blueprint: bool) -> tuple[Any, Any]:
    """(recorder, CAN log writer) for a daemon's outputs; None where not asked for."""
    import uuid

    log = rec = None
    if out.can_log is not None:
        from hil.record.canlog import CanLogWriter

        log = CanLogWriter(out.can_log)
    if out.rrd is not None or out.rerun_connect is not None:
        from hil.record.recorder_proc import RecorderProcess
        from hil.record.layout import SLOW_GROUPS

        rec = RecorderProcess(signals=signals, recording_id=out.recording_id or str(uuid.uuid4()),
                              rrd_path=out.rrd, connect=out.rerun_connect, blueprint=blueprint,
                              decimation=SLOW_GROUPS)
    return rec, log


def finish_outputs(out: DaemonOutputs, record: dict[str, Any], rec: Any, log: Any, bus: can.BusABC | None,
                   rt_report: Any, stats: Callable[[], dict[str, Any]]) -> list[str]:
    """A daemon's last act: release the RT set-up, save and close everything, write the stats JSON.
    Returns what could not be written (also in the stats as ``output_errors``)."""
    if rt_report is not None:
        rt_report.release()
    errors = close_outputs(out, record, rec, log, bus)
    data = stats()
    if errors:
        data["output_errors"] = errors
    if out.stats is not None:
        try:
            write_json(out.stats, data)
        except OSError as exc:
            errors.append(f"stats {out.stats}: {exc.strerror}")
    return errors


def close_outputs(out: DaemonOutputs, record: dict[str, Any], rec: Any, log: Any,
                  bus: can.BusABC | None) -> list[str]:
    """Save the per-cycle record, close recording, log and bus; return what could not be written."""
    from hil.record.signals import save

    errors: list[str] = []
    if out.signals is not None:
        try:
            save(out.signals, record)
        except OSError as exc:
            errors.append(f"signals {out.signals}: {exc.strerror}")
    for closer, what in ((rec, "recording"), (log, "CAN log")):
        if closer is not None:
            try:
                closer.close()
            except Exception as exc:  # noqa: BLE001 - report, keep closing the rest
                errors.append(f"{what}: {exc}")
    if bus is not None:
        bus.shutdown()
    return errors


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


class Transmitter:
    """One node's way onto the bus: clamp + encode (counter, CRC) + scenario faults + send + log.

    Every frame of a daemon goes through :meth:`send`; delayed frames (fault ``delay``) wait in a queue
    that :meth:`flush_delayed` empties when their time has come.
    """

    def __init__(self, bus: can.BusABC, codec: Any, names: Any, faults: Any, tx: TxCounter, log: Any) -> None:
        self.bus = bus
        self.codec = codec
        self.enc = {n: codec.encoder(n) for n in names}
        self.faults = faults
        self.tx = tx
        self.log = log
        self.delayed: list[tuple[float, can.Message]] = []

    def send(self, name: str, values: dict[str, Any], t_sim: float) -> tuple[can.Message | None, int]:
        """Send ``name``; returns (the frame, or None if a fault swallowed it, and its alive counter)."""
        enc = self.enc[name]
        counter = enc.next_counter
        act = self.faults.action(name, t_sim, counter) if self.faults else None
        clamped = self.codec.clamp(name, values)
        if act is None:
            msg = enc.encode(clamped)
            send(self.bus, msg, self.tx, self.log)
            return msg, counter
        if not act.send:
            if act.advance_counter:
                enc.next_counter = (counter + 1) % 16
            return None, counter
        if act.extra_counter_step:
            enc.next_counter = (enc.next_counter + act.extra_counter_step) % 16
            counter = enc.next_counter
        if act.counter is not None:
            counter = act.counter
        msg = enc.encode(clamped, counter=act.counter, corrupt_crc=act.corrupt_crc)
        if act.corrupt_payload:
            from hil.node.faults import flip_payload_bit

            flip_payload_bit(msg.data)
        if act.delay_s > 0:
            self.delayed.append((time.monotonic() + act.delay_s, msg))
            return msg, counter
        send(self.bus, msg, self.tx, self.log)
        return msg, counter

    def flush_delayed(self) -> None:
        if not self.delayed:
            return
        now = time.monotonic()
        due = [m for when, m in self.delayed if when <= now]
        if due:
            self.delayed = [(w, m) for w, m in self.delayed if w > now]
            for msg in due:
                send(self.bus, msg, self.tx, self.log)
