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

Controller re-run (:func:`rerun_controller`, ``hil replay LOG --rerun-controller NAME``)
----------------------------------------------------------------------------------------
Offline regression: the log's frames are fed, in file order, into a fresh :class:`hil.node.ctrl.CtrlNode`
exactly as :mod:`hil.daemon.ctrl` handles them live: the controller's own frames (DBC sender ``CTRL``)
are not seen by it; every other frame goes through an :class:`hil.canbus.codec.RxTracker`; an E2E-OK
``VCU_SpeedRequest`` sets the reference; ``INV_Feedback`` advances the cycle index ``k`` (on any frame with
good CRC and DLC, by the counter step plus the wraps the clock implies; here the log's timestamps are the
clock, and ``k`` only labels the report) and, when E2E-OK, runs one controller step whose command gets
``CurrentCmd_FbEcho = feedback counter`` and goes through ``codec.clamp`` and the message's encoder (with
its own alive counter). Each new ``MCU_CurrentCmd`` is compared byte for byte with the logged command that
answered the same feedback (matched by ``CurrentCmd_FbEcho``, in order); on a difference the decoded
signals name what differs.

Time-dependent behaviour is taken from the log, not recomputed: when the live controller lost its feedback
(``--fb-timeout-ms``) it sent zero commands with ``CurrentCmd_Enable = 0`` (FAULT) and reset the controller
on the next valid feedback. Those FAULT commands are in the log in the controller's send order; before the
feedback whose logged answer follows them, the re-run calls ``on_feedback_lost()`` once per FAULT command
and encodes the same FAULT command, so the reset (and the alive counter) happen where they happened live.
A lock-step log has no FAULT commands (the live controller does not time out in lock-step).

Lost frames are inferred from the log and reported, not hidden (:class:`RerunResult`):

- a feedback frame the live controller did not answer while the re-run would accept it, with no gap in
  the logged commands' alive counters: it never reached the controller intact (lost or corrupted on the way);
  the re-run skips it, as the live controller did, so its E2E checker judges the next frame the same way
  (a counter jump: WRONG_SEQUENCE, not answered) - ``feedback_unseen``;
- a feedback frame without logged answer where the commands' alive counters show a gap: the controller
  answered but the answer did not reach the logger; the re-run computes it (it advances the controller
  state) but cannot compare it - ``answers_lost``;
- feedback frames at the very end of the log whose answer the log does not hold - ``trailing_unanswered``.

A logged command the re-run cannot pair with a new one is a divergence (exit 1 in the CLI).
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

from hil.canbus.codec import DEFAULT_DBC, Codec, Decoded, RxTracker
from hil.canbus.e2e import COUNTER_MODULO, MAX_DELTA_COUNTER, E2EState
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


# ================================================================================================ controller re-run
_CMD = "MCU_CurrentCmd"
_CMD_SIGNALS = ("CurrentCmd_IqRef", "CurrentCmd_IdRef", "CurrentCmd_Enable", "CurrentCmd_FbEcho",
                "CurrentCmd_Counter", "CurrentCmd_CRC")


@dataclass
class Divergence:
    """The first logged command the re-run disagrees with."""

    index: int  # of the logged frame in the log, 0-based (for a missing command: of the feedback)
    t_log_s: float  # its timestamp minus the log's first timestamp
    t_sim_s: float | None  # k * cycle of the feedback it answers
    k: int | None
    command: int  # n-th command (0-based) of the controller's output
    signal: str
    logged: Any
    new: Any

    def text(self) -> str:
        sim = f"t_sim {self.t_sim_s:.3f} s (k={self.k}), " if self.t_sim_s is not None else ""
        return (f"first divergence at {sim}log time +{self.t_log_s:.6f} s, frame index {self.index}, "
                f"command #{self.command}: {self.signal}: logged {_show(self.logged)}, new {_show(self.new)}")


def _show(v: Any) -> str:
    if isinstance(v, float):
        return format(v, ".10g")
    if isinstance(v, (bytes, bytearray)):
        return v.hex().upper()
    return str(v)


@dataclass
class RerunResult:
    """Outcome of :func:`rerun_controller`."""

    log: str
    controller: str
    feedback_frames: int = 0
    compared: int = 0
    matched: int = 0
    answers: int = 0  # compared commands that answered a feedback
    fault_commands: int = 0  # compared FAULT commands
    fault_episodes: int = 0
    logged_commands: int = 0
    feedback_rejected: int = 0  # E2E not OK for the live controller and the re-run alike
    feedback_unseen: list[int] = field(default_factory=list)  # log indices
    answers_lost: list[int] = field(default_factory=list)  # log indices of the feedback answered
    fault_commands_lost: int = 0
    trailing_unanswered: int = 0
    mismatches: int = 0
    first: Divergence | None = None

    @property
    def ok(self) -> bool:
        return self.mismatches == 0 and self.compared > 0

    def losses(self) -> str:
        parts = []
        if self.feedback_unseen:
            parts.append(f"{len(self.feedback_unseen)} feedback frame(s) never reached the controller intact "
                         f"(no answer, no counter gap; first at frame index {self.feedback_unseen[0]}): "
                         f"skipped as live")
        if self.answers_lost:
            parts.append(f"{len(self.answers_lost)} answer(s) missing from the log (alive-counter gap; first "
                         f"for the feedback at frame index {self.answers_lost[0]}): computed, not compared")
        if self.fault_commands_lost:
            parts.append(f"{self.fault_commands_lost} FAULT command(s) missing from the log (counter gap)")
        return "; ".join(parts)

    def summary(self) -> str:
        faults = (f", {self.fault_commands} FAULT commands in {self.fault_episodes} feedback outage(s)"
                  if self.fault_commands else "")
        tail = (f"; {self.trailing_unanswered} feedback frame(s) at the end of the log have no answer in it"
                if self.trailing_unanswered else "")
        rejected = f"; {self.feedback_rejected} feedback frame(s) E2E-rejected" if self.feedback_rejected else ""
        losses = self.losses()
        losses = f"; frames lost: {losses}" if losses else ""
        if self.ok:
            return (f"{self.matched} commands match ({self.answers} answers to {self.feedback_frames} feedback "
                    f"frames{faults}); controller {self.controller}{rejected}{tail}{losses}")
        head = (f"{self.mismatches} of {self.compared} commands differ (controller {self.controller})"
                if self.compared else f"no command could be compared (controller {self.controller})")
        return f"{head}{rejected}{tail}{losses}"


@dataclass
class _Logged:
    index: int  # in the log
    n: int  # in the list of logged commands
    msg: can.Message
    dec: Decoded
    pos: int  # position in the controller's output stream (alive counter, unwrapped)

    @property
    def is_fault(self) -> bool:
        return self.dec.dlc_ok and self.dec.values.get("CurrentCmd_Enable") == 0

    @property
    def echo(self) -> int | None:
        v = self.dec.values.get("CurrentCmd_FbEcho")
        return None if v is None else int(v)


def _would_accept(tracker: RxTracker, d: Decoded) -> bool:
    """The E2E verdict the tracker would give ``d`` is OK (without recording anything)."""
    ch = tracker.checkers[d.name]
    if not (d.crc_ok and d.dlc_ok):
        return False
    if d.counter is None or ch.last_counter is None:
        return True
    return 1 <= (d.counter - ch.last_counter) % COUNTER_MODULO <= ch.max_delta_counter


def rerun_controller(path: Path | str, controller: Any, *, codec: Codec | None = None,
                     cycle_s: float = 0.001, frames: Sequence[can.Message] | None = None) -> RerunResult:
    """Re-run ``controller`` (a fresh :class:`hil.control.base.SpeedController`) against the log at ``path``.

    See the module docstring. Raises LogError for an unreadable log or one without feedback or commands.
    """
    from hil.node.ctrl import ControllerState, CtrlNode

    p = Path(path)
    codec = codec or Codec(DEFAULT_DBC)
    frames = load_frames(p) if frames is None else frames
    ctrl_ids = codec.tx_ids("CTRL")
    cmd_id = codec.frame_id(_CMD)
    fb_id = codec.frame_id("INV_Feedback")
    t_first = frames[0].timestamp

    logged: list[_Logged] = []
    pos = -1
    last_c: int | None = None
    for i, m in enumerate(frames):
        if m.is_extended_id or m.is_error_frame or m.is_remote_frame or m.arbitration_id != cmd_id:
            continue
        d = codec.decode(m)
        assert d is not None
        c = d.counter
        if c is None or last_c is None:
            pos += 1
        else:
            pos += (c - last_c) % COUNTER_MODULO or COUNTER_MODULO
        if c is not None:
            last_c = c
        logged.append(_Logged(i, len(logged), m, d, pos))
    if not logged:
        raise LogError(f"{p}: no {_CMD} frames in the log: nothing to compare the re-run with")
    if not any(not m.is_extended_id and m.arbitration_id == fb_id for m in frames):
        raise LogError(f"{p}: no INV_Feedback frames in the log: nothing to feed the controller")

    res = RerunResult(log=str(p), controller=getattr(controller, "name", str(controller)),
                      logged_commands=len(logged))
    node = CtrlNode(controller, capacity=len(frames) + 16)
    tracker = RxTracker(codec, ["INV_Feedback", "VCU_SpeedRequest"], timeouts={"INV_Feedback": 1.0},
                        max_delta_counter=MAX_DELTA_COUNTER)
    enc = codec.encoder(_CMD)
    first_counter = logged[0].dec.counter
    enc.next_counter = first_counter if first_counter is not None else 0
    answers_at = [j for j, lc in enumerate(logged) if not lc.is_fault]  # indices into logged
    state = {"p": 0, "out": 0, "a": 0}  # next logged command, next output position, next index in answers_at
    k = -1
    last_fb_counter: int | None = None
    last_fb_time: float | None = None

    def diverge(lc: _Logged, kk: int | None, signal: str, old: Any, new: Any) -> None:
        res.mismatches += 1
        if res.first is None:
            res.first = Divergence(lc.index, lc.msg.timestamp - t_first, None if kk is None else kk * cycle_s,
                                   kk, lc.pos, signal, old, new)

    def compare(new: can.Message, lc: _Logged, kk: int | None) -> None:
        res.compared += 1
        if bytes(new.data) == bytes(lc.msg.data):
            res.matched += 1
            return
        nd = codec.decode(new)
        assert nd is not None
        new_vals = {**nd.values, "CurrentCmd_Counter": nd.counter}
        old_vals = {**lc.dec.values, "CurrentCmd_Counter": lc.dec.counter}
        for s in _CMD_SIGNALS[:-1]:
            if old_vals.get(s) != new_vals.get(s):
                diverge(lc, kk, s, old_vals.get(s), new_vals.get(s))
                return
        diverge(lc, kk, "payload bytes", bytes(lc.msg.data), bytes(new.data))

    def emit(values: dict[str, Any]) -> can.Message:
        msg = enc.encode(codec.clamp(_CMD, values))
        state["out"] += 1
        return msg

    def fault_command(lc: _Logged | None) -> None:
        was = node.state
        cmd = node.on_feedback_lost()
        cmd["CurrentCmd_FbEcho"] = 0
        if was != ControllerState.FAULT:
            res.fault_episodes += 1
        new = emit(cmd)
        if lc is None:
            res.fault_commands_lost += 1
        else:
            res.fault_commands += 1
            compare(new, lc, None)

    def catch_up_faults(until_pos: int) -> None:
        """Replay the FAULT commands (logged or lost) the controller sent before output position until_pos."""
        while state["out"] < until_pos:
            p_ = state["p"]
            lc = logged[p_] if p_ < len(logged) and logged[p_].pos == state["out"] else None
            if lc is not None and not lc.is_fault:
                return
            fault_command(lc)
            if lc is not None:
                state["p"] += 1

    def next_answer() -> _Logged | None:
        while state["a"] < len(answers_at) and answers_at[state["a"]] < state["p"]:
            state["a"] += 1
        return logged[answers_at[state["a"]]] if state["a"] < len(answers_at) else None

    next_same: dict[int, int] = {}  # feedback frame index -> index of the next feedback with its counter
    seen: dict[int, int] = {}
    for j in range(len(frames) - 1, -1, -1):
        m = frames[j]
        if not m.is_extended_id and m.arbitration_id == fb_id and len(m.data) >= 1:
            d = codec.decode(m)
            if d is not None and d.counter is not None:
                if d.counter in seen:
                    next_same[j] = seen[d.counter]
                seen[d.counter] = j

    for j, m in enumerate(frames):
        if not m.is_extended_id and m.arbitration_id in ctrl_ids:
            continue
        d = codec.decode(m)
        if d is None or d.name != "INV_Feedback":
            _, verdict = tracker.on_frame(m, m.timestamp)
            if d is not None and d.name == "VCU_SpeedRequest" and verdict is E2EState.OK:
                node.on_speed_request(d.values)
            continue
        res.feedback_frames += 1
        ans = next_answer()
        echo_ok = ans is not None and d.counter is not None and ans.echo == d.counter and ans.index > j
        accept = _would_accept(tracker, d)
        # a frame the controller's E2E check rejects is never answered: a later answer with the same echo
        # belongs to a later feedback with the same counter (mod 16) - unless none comes before it
        answered = echo_ok and (accept or (ans is not None and ans.index < next_same.get(j, len(frames))))
        if answered:
            assert ans is not None
            catch_up_faults(ans.pos)
        elif accept:
            if ans is None:  # no later answer in the log at all: it ends before this one's
                res.trailing_unanswered += 1
                continue
            logged_faults = sum(1 for lc in logged[state["p"]:ans.n] if lc.is_fault)
            room = ans.pos - state["out"] - logged_faults
            if room <= 0:
                res.feedback_unseen.append(j)
                continue
            res.answers_lost.append(j)
        # the live controller saw this frame: same k tracking, E2E verdict and command as hil-ctrl
        if d.crc_ok and d.dlc_ok and d.counter is not None:
            # hil-ctrl's cycle tracking (CtrlDaemon._track_cycle) on the log's clock: the counter step,
            # plus whole wraps of 16 when the time since the last feedback says slots were skipped. (k only
            # labels the record and the report: the commands do not depend on it.)
            if last_fb_counter is None or last_fb_time is None:
                k = 0
            else:
                step = (d.counter - last_fb_counter) % COUNTER_MODULO
                elapsed = (m.timestamp - last_fb_time) / cycle_s
                step += COUNTER_MODULO * max(0, round((elapsed - step) / COUNTER_MODULO))
                k += step
            last_fb_counter = d.counter
            last_fb_time = m.timestamp
        _, verdict = tracker.on_frame(m, m.timestamp)
        if verdict is not E2EState.OK:
            res.feedback_rejected += 1
            if answered:
                assert ans is not None
                diverge(ans, k, f"E2E verdict on the feedback at frame index {j}",
                        "answered (OK)", verdict.name)
                state["p"] = ans.n + 1
            continue
        cmd = node.on_feedback(d.values, k)
        cmd["CurrentCmd_FbEcho"] = d.counter
        new = emit(cmd)
        if answered:
            assert ans is not None
            res.answers += 1
            compare(new, ans, k)
            state["p"] = ans.n + 1
    # FAULT commands after the last feedback (the controller timed out when the feedback stopped)
    catch_up_faults(logged[-1].pos + 1)
    for lc in logged[state["p"]:]:
        diverge(lc, None, "logged command without a counterpart in the re-run",
                f"FbEcho={lc.echo} Enable={lc.dec.values.get('CurrentCmd_Enable')}", "none")
    return res
