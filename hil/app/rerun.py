"""Offline controller re-run against a CAN log (``hil replay LOG --rerun-controller NAME``).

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
Two parts: :class:`LogPairing` reads the log (which logged command answers which feedback, where the
alive counters show gaps, which FAULT commands were sent when); :class:`ControllerRerun` drives a fresh
:class:`hil.node.ctrl.CtrlNode` (the node every transport drives) with the log's frames at the log's times
and compares its commands with the logged ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hil.canbus.codec import DEFAULT_DBC, Codec, Decoded, RxTracker
from hil.canbus.e2e import COUNTER_MODULO
from hil.errors import LogError

__all__ = ["rerun_controller", "RerunResult", "Divergence", "LogPairing", "ControllerRerun"]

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
    repeat_commands: int = 0  # compared cyclic repeats of the newest command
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
        if self.repeat_commands:
            faults += f", {self.repeat_commands} cyclic repeats of the newest command"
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
    repeat: bool = False  # a cyclic repeat of the newest command (same FbEcho as the command before)

    @property
    def is_fault(self) -> bool:
        return self.dec.dlc_ok and self.dec.values.get("CurrentCmd_Enable") == 0

    @property
    def cyclic(self) -> bool:
        """Sent by the controller's own schedule, not in answer to a feedback (FAULT or repeat)."""
        return self.is_fault or self.repeat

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


def _is_id(m: can.Message, frame_id: int) -> bool:
    return not m.is_extended_id and not m.is_error_frame and not m.is_remote_frame and m.arbitration_id == frame_id


class LogPairing:
    """The controller's logged commands in its output order, and the feedback each one answers."""

    def __init__(self, frames: Sequence[can.Message], codec: Codec, path: Path) -> None:
        cmd_id, fb_id = codec.frame_id(_CMD), codec.frame_id("INV_Feedback")
        self.logged: list[_Logged] = []
        pos, last_c = -1, None
        for i, m in enumerate(frames):
            if not _is_id(m, cmd_id):
                continue
            d = codec.decode(m)
            assert d is not None
            c = d.counter
            pos += 1 if c is None or last_c is None else (c - last_c) % COUNTER_MODULO or COUNTER_MODULO
            if c is not None:
                last_c = c
            self.logged.append(_Logged(i, len(self.logged), m, d, pos))
        if not self.logged:
            raise LogError(f"{path}: no {_CMD} frames in the log: nothing to compare the re-run with")
        if not any(_is_id(m, fb_id) for m in frames):
            raise LogError(f"{path}: no INV_Feedback frames in the log: nothing to feed the controller")
        for prev, lc in zip(self.logged, self.logged[1:]):
            lc.repeat = not prev.is_fault and not lc.is_fault and lc.echo is not None and lc.echo == prev.echo
        self.answers_at = [j for j, lc in enumerate(self.logged) if not lc.cyclic]  # indices into logged
        self.n_frames = len(frames)
        # feedback frame index -> index of the next feedback with the same counter
        self.next_same: dict[int, int] = {}
        seen: dict[int, int] = {}
        for j in range(len(frames) - 1, -1, -1):
            m = frames[j]
            if _is_id(m, fb_id) and len(m.data) >= 1:
                d = codec.decode(m)
                if d is not None and d.counter is not None:
                    if d.counter in seen:
                        self.next_same[j] = seen[d.counter]
                    seen[d.counter] = j
        self.p = 0  # the next logged command to pair
        self._a = 0  # the next index into answers_at

    def next_answer(self) -> _Logged | None:
        """The next logged answer (a command with Enable = 1) not yet paired."""
        while self._a < len(self.answers_at) and self.answers_at[self._a] < self.p:
            self._a += 1
        return self.logged[self.answers_at[self._a]] if self._a < len(self.answers_at) else None

    def answered_by(self, j: int, d: Decoded, accept: bool) -> _Logged | None:
        """The logged answer to the feedback frame ``j`` (decoded ``d``), if the log holds one.

        A frame the controller's E2E check rejects is never answered: a later answer with the same echo
        belongs to a later feedback with the same counter (mod 16) - unless none comes before it."""
        ans = self.next_answer()
        if ans is None or d.counter is None or ans.echo != d.counter or ans.index <= j:
            return None
        return ans if accept or ans.index < self.next_same.get(j, self.n_frames) else None

    def room_before(self, ans: _Logged, out: int) -> int:
        """Output positions before ``ans`` that no logged command fills: answers the log lost."""
        logged_cyclic = sum(1 for lc in self.logged[self.p:ans.n] if lc.cyclic)
        return ans.pos - out - logged_cyclic

    def fault_at(self, out: int) -> tuple[bool, _Logged | None]:
        """Is output position ``out`` a FAULT command (logged: returned; lost: None)? (False if an answer.)"""
        lc = self.logged[self.p] if self.p < len(self.logged) and self.logged[self.p].pos == out else None
        return (lc is None or lc.cyclic), lc


class ControllerRerun:
    """A fresh controller node fed with a log's frames, its commands compared with the logged ones."""

    def __init__(self, node: Any, pairing: LogPairing, res: RerunResult, codec: Codec, t_first: float,
                 cycle_s: float) -> None:
        self.node, self.pairing, self.res, self.codec = node, pairing, res, codec
        self.t_first, self.cycle_s = t_first, cycle_s
        self.out = 0  # the next position in the controller's output stream
        self.enc = node.tx.enc[_CMD]
        first = pairing.logged[0].dec.counter
        self.enc.next_counter = first if first is not None else 0

    def diverge(self, lc: _Logged, k: int | None, signal: str, old: Any, new: Any) -> None:
        res = self.res
        res.mismatches += 1
        if res.first is None:
            res.first = Divergence(lc.index, lc.msg.timestamp - self.t_first,
                                   None if k is None else k * self.cycle_s, k, lc.pos, signal, old, new)

    def compare(self, new: can.Message, lc: _Logged, k: int | None) -> None:
        self.res.compared += 1
        if bytes(new.data) == bytes(lc.msg.data):
            self.res.matched += 1
            return
        nd = self.codec.decode(new)
        assert nd is not None
        new_vals = {**nd.values, "CurrentCmd_Counter": nd.counter}
        old_vals = {**lc.dec.values, "CurrentCmd_Counter": lc.dec.counter}
        for s in _CMD_SIGNALS[:-1]:
            if old_vals.get(s) != new_vals.get(s):
                self.diverge(lc, k, s, old_vals.get(s), new_vals.get(s))
                return
        self.diverge(lc, k, "payload bytes", bytes(lc.msg.data), bytes(new.data))

    def catch_up_faults(self, until_pos: int) -> None:
        """Replay the cyclic commands (FAULT or repeats; logged or lost) the controller sent before output
        position until_pos."""
        from hil.node.ctrl import ControllerState

        while self.out < until_pos:
            is_cyclic, lc = self.pairing.fault_at(self.out)
            if not is_cyclic:
                return
            if lc is not None and lc.repeat:
                new = self.node.repeat_command()
                self.out += len(new)
                self.res.repeat_commands += 1
                self.compare(new[0], lc, None)
                self.pairing.p += 1
                continue
            if self.node.state != ControllerState.FAULT:
                self.res.fault_episodes += 1
            new = self.node.fault_command()
            self.out += len(new)
            if lc is None:
                self.res.fault_commands_lost += 1
            else:
                self.res.fault_commands += 1
                self.compare(new[0], lc, None)
                self.pairing.p += 1

    def feedback(self, j: int, m: can.Message, d: Decoded) -> None:
        """One INV_Feedback frame of the log (index ``j``)."""
        res, pairing, node = self.res, self.pairing, self.node
        res.feedback_frames += 1
        accept = _would_accept(node.tracker, d)
        ans = pairing.answered_by(j, d, accept)
        if ans is not None:
            self.catch_up_faults(ans.pos)
        elif accept:
            later = pairing.next_answer()
            if later is None:  # no later answer in the log at all: it ends before this one's
                res.trailing_unanswered += 1
                return
            if pairing.room_before(later, self.out) <= 0:
                res.feedback_unseen.append(j)
                return
            res.answers_lost.append(j)
        # the live controller saw this frame: the node does what it did live (cycle tracking, E2E, answer)
        new = node.on_frame(m, m.timestamp)
        self.out += len(new)
        if not new:
            res.feedback_rejected += 1
            if ans is not None:
                verdict = node.tracker.checkers["INV_Feedback"].last_state
                self.diverge(ans, node.cycles.k, f"E2E verdict on the feedback at frame index {j}", "answered (OK)",
                             getattr(verdict, "name", str(verdict)))
                pairing.p = ans.n + 1
            return
        if ans is not None:
            res.answers += 1
            self.compare(new[-1], ans, node.cycles.k)
            pairing.p = ans.n + 1

    def finish(self) -> None:
        """FAULT commands after the last feedback; logged commands left unpaired are divergences."""
        logged = self.pairing.logged
        self.catch_up_faults(logged[-1].pos + 1)
        for lc in logged[self.pairing.p:]:
            self.diverge(lc, None, "logged command without a counterpart in the re-run",
                         f"FbEcho={lc.echo} Enable={lc.dec.values.get('CurrentCmd_Enable')}", "none")


def rerun_controller(path: Path | str, controller: Any, *, codec: Codec | None = None,
                     cycle_s: float = 0.001, frames: Sequence[can.Message] | None = None) -> RerunResult:
    """Re-run ``controller`` (a fresh :class:`hil.control.base.SpeedController`) against the log at ``path``.

    See the module docstring. Raises LogError for an unreadable log or one without feedback or commands.
    """
    from hil.app.replay import load_frames
    from hil.node.ctrl import CtrlNode

    p = Path(path)
    codec = codec or Codec(DEFAULT_DBC)
    frames = load_frames(p) if frames is None else frames
    pairing = LogPairing(frames, codec, p)
    res = RerunResult(log=str(p), controller=getattr(controller, "name", str(controller)),
                      logged_commands=len(pairing.logged))
    node = CtrlNode(controller, codec, cycle_s=cycle_s, capacity=len(frames) + 16)
    rerun = ControllerRerun(node, pairing, res, codec, frames[0].timestamp, cycle_s)
    ctrl_ids = codec.tx_ids("CTRL")
    for j, m in enumerate(frames):
        if not m.is_extended_id and m.arbitration_id in ctrl_ids:
            continue
        d = codec.decode(m)
        if d is not None and d.name == "INV_Feedback":
            rerun.feedback(j, m, d)
        else:
            node.on_frame(m, m.timestamp)
    rerun.finish()
    return res
