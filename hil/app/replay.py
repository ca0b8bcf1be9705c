"""Replay of CAN logs: frames back onto a bus with their logged timing, and an offline controller re-run.

Timed replay (:class:`Replayer`, ``hil replay LOG --bus SPEC``)
--------------------------------------------------------------
Like can-utils' ``canplayer``: frames go out in file order at absolute deadlines
``start + (t_i - t_0) / speed``, ``t_0`` being the first replayed frame's timestamp. The wait sleeps to
``spin_margin_s`` before the deadline and spins the rest (:class:`hil.realtime.clock.MonotonicClock`). A frame
whose timestamp is *earlier* than a preceding frame's (a log that stamps received frames with the sender's
clock, as ``hil-plant`` does over udp_multicast) is due together with that predecessor: the schedule never
runs backwards; such frames are counted in ``out_of_order``.

No bursts after a stall: a frame sent more than ``late_after_s`` (default one 1 ms bus cycle of the
replayed timeline, i.e. ``1 ms / speed``) after its deadline is counted ``late`` and the schedule is
re-anchored on it (every later deadline moves back by the same amount, ``slip_s``), so the frames after
a stall keep their logged spacing instead of being sent back to back. Every frame is sent; none is dropped.

The timing error of each frame is ``send time - deadline`` (the moment ``bus.send`` is called, on
``time.monotonic``); :class:`ReplayStats` keeps its percentiles. While waiting, frames received on the
replaying bus (a peer's traffic on a ``virtual:`` bus, whose queue would otherwise grow) are discarded.

Controller re-run: :mod:`hil.app.rerun` (re-exported here).
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hil.canbus.codec import Codec
from hil.record.canlog import read_log
from hil.realtime.clock import Clock, MonotonicClock
from hil.errors import ConfigError, DbcError, LogError
from hil.realtime.stats import LatencyStats

__all__ = ["CYCLE_S", "load_frames", "parse_ids", "sender_ids", "select_frames", "Replayer", "ReplayStats",
           "ReplayStopped", "stop_signals", "rerun_controller", "RerunResult", "Divergence"]

#: the bus's base cycle (the DBC's shortest GenMsgCycleTime): lateness beyond one cycle is "late"
CYCLE_S = 0.001
_DRAIN_IF_REST_S = 0.0005  # only drain received frames when the next deadline is this far away
_SEND_TIMEOUT_S = 0.005


# ================================================================================================ loading
def load_frames(path: Path | str) -> list[can.Message]:
    """Every frame of a CAN log (format by suffix), read up front so a bad line fails before any send.

    Raises LogError naming the file and line (text) or byte (BLF), or saying the log holds no frames.
    """
    p = Path(path)
    frames = list(read_log(p))
    if not frames:
        raise LogError(f"{p}: no CAN frames in the log")
    return frames


def parse_ids(text: str, codec: Codec) -> frozenset[int]:
    """``--only``: comma-separated IDs (``0x60``, ``96``, ``0o140``) or DBC message names (``INV_Feedback``)."""
    ids = set()
    for item in text.split(","):
        s = item.strip()
        if not s:
            continue
        try:
            value = int(s, 0)
        except ValueError:
            try:
                value = codec.frame_id(s)
            except DbcError:
                raise ConfigError(f"--only {text!r}: {s!r} is neither a CAN ID (e.g. 0x60) nor a message of "
                                  f"{codec.display} (known: {', '.join(codec.message_names)})") from None
        if not 0 <= value <= 0x1FFFFFFF:
            raise ConfigError(f"--only {text!r}: {s!r} is not a CAN ID (0..0x1FFFFFFF)")
        ids.add(value)
    if not ids:
        raise ConfigError(f"--only {text!r}: no IDs given")
    return frozenset(ids)


def sender_ids(text: str, codec: Codec) -> frozenset[int]:
    """``--sender``: IDs of every DBC message sent by any of the comma-separated nodes (``PLANT,VCU``)."""
    nodes = [n.strip() for n in text.split(",") if n.strip()]
    if not nodes:
        raise ConfigError(f"--sender {text!r}: no node given")
    known = {n.name for n in codec.db.nodes}
    for n in nodes:
        if n not in known:
            raise ConfigError(f"--sender {text!r}: no node {n!r} in {codec.display} "
                              f"(known: {', '.join(sorted(known))})")
    return codec.tx_ids(*nodes)


def select_frames(frames: Sequence[can.Message], ids: frozenset[int] | None) -> list[can.Message]:
    """The frames whose (standard or extended) ID is in ``ids`` (all of them for None), in file order."""
    if ids is None:
        return list(frames)
    return [m for m in frames if not m.is_error_frame and m.arbitration_id in ids]


# ================================================================================================ timed replay
class ReplayStopped(Exception):
    """Raised by :func:`stop_signals` handlers inside a replay: stop, report what was sent."""


@contextmanager
def stop_signals() -> Iterator[None]:
    """While inside: SIGINT and SIGTERM raise :class:`ReplayStopped`; the previous handlers come back after."""
    def handler(signum: int, _frame: Any) -> None:
        raise ReplayStopped(signal.Signals(signum).name)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@dataclass
class ReplayStats:
    """What a timed replay did: frames sent, timing error (µs, ``send time - deadline``), lateness."""

    frames_sent: int = 0
    passes: int = 0
    late: int = 0
    slip_s: float = 0.0
    out_of_order: int = 0
    send_errors: int = 0
    last_send_error: str = ""
    wall_s: float = 0.0
    span_s: float = 0.0
    stopped_by: str | None = None
    error_us: LatencyStats = field(default_factory=lambda: LatencyStats(capacity=1 << 20))

    def to_dict(self) -> dict[str, Any]:
        e = self.error_us.to_dict()
        return {"frames_sent": self.frames_sent, "passes": self.passes, "late": self.late,
                "slip_s": self.slip_s, "out_of_order": self.out_of_order, "send_errors": self.send_errors,
                "last_send_error": self.last_send_error, "wall_s": self.wall_s, "span_s": self.span_s,
                "stopped_by": self.stopped_by,
                "timing_error_us": {"p50": e["p50"], "p99": e["p99"], "max": e["max"], "n": e["n"]}}

    def summary(self) -> str:
        e = self.error_us.to_dict()

        def us(x: float) -> str:
            return "n/a" if x != x else f"{x:.0f}"

        text = (f"{self.frames_sent} frames sent in {self.passes} pass{'es' if self.passes != 1 else ''}, "
                f"{self.wall_s:.3f} s; timing error p50/p99/max {us(e['p50'])}/{us(e['p99'])}/{us(e['max'])} us; "
                f"{self.late} late by more than a cycle (schedule slipped {self.slip_s * 1e3:.1f} ms)")
        if self.out_of_order:
            text += f"; {self.out_of_order} out of timestamp order (sent with their predecessor)"
        if self.send_errors:
            text += f"; {self.send_errors} send errors (last: {self.last_send_error})"
        if self.stopped_by:
            text += f"; stopped by {self.stopped_by}"
        return text


def _for_sending(m: can.Message) -> can.Message:
    return can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                       is_remote_frame=m.is_remote_frame, is_error_frame=m.is_error_frame, is_fd=m.is_fd,
                       bitrate_switch=m.bitrate_switch, error_state_indicator=m.error_state_indicator,
                       dlc=m.dlc, data=bytes(m.data or b""), check=False)


class Replayer:
    """Put ``frames`` on ``bus`` at their logged times (see the module docstring).

    :param speed: time scale F: the log's spacing is divided by F (2 = twice as fast).
    :param passes: how many times to play the log; None = until stopped (SIGINT/SIGTERM via
        :func:`stop_signals`, or ``should_stop()`` returning True). Pass n+1 starts one cycle after the last
        frame of pass n (on that frame's deadline). Counters in the frames repeat, so a receiver with E2E
        checks sees one counter jump per wrap.
    :param clock: where time comes from (default: :class:`MonotonicClock` with ``spin_margin_s``).
    :param late_after_s: lateness that counts as "late" and re-anchors the schedule (default ``CYCLE_S / speed``).
    :param lead_s: delay from :meth:`run` to the first frame's deadline.
    :param on_sent: called as ``on_sent(index, message, deadline, send_time)`` after each send (tests).
    """

    def __init__(self, frames: Sequence[can.Message], bus: can.BusABC, *, speed: float = 1.0,
                 passes: int | None = 1, clock: Clock | None = None, late_after_s: float | None = None,
                 lead_s: float = 0.002, spin_margin_s: float = 300e-6,
                 on_sent: Callable[[int, can.Message, float, float], None] | None = None,
                 should_stop: Callable[[], bool] | None = None) -> None:
        if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
            raise ConfigError(f"--speed must be a positive number, got {speed!r}")
        if passes is not None and passes < 1:
            raise ConfigError(f"--count must be >= 1, got {passes}")
        if not frames:
            raise ConfigError("nothing to replay: no frame passes the filter")
        self.bus = bus
        self.speed = float(speed)
        self.passes = passes
        self.clock: Clock = clock if clock is not None else MonotonicClock(spin_margin_s=spin_margin_s)
        self.late_after_s = CYCLE_S / self.speed if late_after_s is None else late_after_s
        self.lead_s = lead_s
        self.on_sent = on_sent
        self.should_stop = should_stop
        self.msgs = [_for_sending(m) for m in frames]
        t0 = frames[0].timestamp
        hi = t0
        rel = []
        self.out_of_order = 0
        for m in frames:
            if m.timestamp < hi:
                self.out_of_order += 1
            else:
                hi = m.timestamp
            rel.append((hi - t0) / self.speed)
        self.rel = rel
        self.span_s = rel[-1]
        self.pass_gap_s = CYCLE_S / self.speed

    def _drain(self) -> None:
        recv = self.bus.recv
        try:
            for _ in range(1000):
                if recv(0.0) is None:
                    return
        except (can.CanError, OSError):
            return

    def run(self) -> ReplayStats:
        """Replay; returns the statistics (also when stopped by :class:`ReplayStopped` or KeyboardInterrupt)."""
        st = ReplayStats(out_of_order=0, span_s=self.span_s)
        clock, bus, msgs, rel = self.clock, self.bus, self.msgs, self.rel
        now_f, sleep_until = clock.now, clock.sleep_until
        late_after = self.late_after_s
        stop = self.should_stop
        add = st.error_us.add
        wall = time.time
        started = now_f()
        base = started + self.lead_s
        try:
            while self.passes is None or st.passes < self.passes:
                for i, msg in enumerate(msgs):
                    due = base + rel[i]
                    if due - now_f() > _DRAIN_IF_REST_S:
                        self._drain()
                    if stop is not None and stop():
                        raise ReplayStopped("request")
                    sleep_until(due)
                    t = now_f()
                    msg.timestamp = wall()
                    try:
                        bus.send(msg, timeout=_SEND_TIMEOUT_S)
                    except (can.CanError, OSError) as exc:
                        st.send_errors += 1
                        st.last_send_error = " ".join(str(exc).split()) or type(exc).__name__
                    else:
                        st.frames_sent += 1
                    err = t - due
                    add(err * 1e6)
                    if err > late_after:
                        st.late += 1
                        st.slip_s += err
                        base += err
                    if self.on_sent is not None:
                        self.on_sent(i, msg, due, t)
                st.passes += 1
                st.out_of_order += self.out_of_order
                base += self.span_s + self.pass_gap_s
        except ReplayStopped as exc:
            st.stopped_by = str(exc)
        except KeyboardInterrupt:
            st.stopped_by = "SIGINT"
        st.wall_s = now_f() - started
        return st


from hil.app.rerun import Divergence, RerunResult, rerun_controller  # noqa: E402 - re-exported
