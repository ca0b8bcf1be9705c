"""The controller's protocol node (the motor control unit), pure: frames and time in, frames out.

Every transport drives it the same way (``hil sim`` in-process, ``hil-ctrl`` in lock-step and in real
time, ``hil replay --rerun-controller`` from a log)::

    frames = node.on_frame(frame, t)   # every received frame with its arrival time: the one receive path
    frames = node.tick(t)              # between frames: supervision and the node's own cyclic frames

Reactions, all here: the E2E verdict of INV_Feedback and VCU_SpeedRequest
(:class:`hil.canbus.codec.RxTracker`); which plant cycle a feedback belongs to (:class:`CycleTracker`); one
speed-loop step per valid feedback, answered at once with MCU_CurrentCmd whose ``CurrentCmd_FbEcho`` is the
feedback's counter (set here and nowhere else); a cyclic sender all the same: when no answer went out for a
period (``GenMsgCycleTime``), the tick sends the newest command again, or the safe command (zero current,
gates disabled) without valid feedback, whether or not a plant is there; FAULT after ``fb_timeout_s``
without valid feedback, and the bumpless recovery on the next valid one; MCU_Status / MCU_Timing /
MCU_Diag at their ``GenMsgCycleTime``; transmit fault injection (:mod:`hil.node.faults`).

Time ``t`` is the node's clock in seconds; nothing here reads a clock. In-process and in lock-step it is
the plant's cycle time exactly (``answer_slack_s`` 0); in real time the monotonic clock, with slack for
the feedback's jitter before a repeat goes out.
"""

from __future__ import annotations

from typing import Any

import can

from hil.canbus.codec import Codec, RxTracker
from hil.canbus.e2e import COUNTER_MODULO, MAX_DELTA_COUNTER, E2EState
from hil.config import FaultEvent
from hil.control.base import SpeedController
from hil.node.faults import TxFaults
from hil.node.intrusion import IntrusionMonitor
from hil.node.speed_loop import CTRL_RECORD_FIELDS, ControllerState, SpeedLoop
from hil.node.tx import EventList, TxPath, WindowMax

__all__ = ["CtrlNode", "CycleTracker", "ControllerState", "SpeedLoop", "CTRL_RECORD_FIELDS", "CTRL_MESSAGES"]

CTRL_MESSAGES = ("MCU_CurrentCmd", "MCU_Status", "MCU_Timing", "MCU_Diag")
#: what a controller commands without valid feedback: zero current, gates disabled
SAFE_COMMAND = {"CurrentCmd_IqRef": 0.0, "CurrentCmd_IdRef": 0.0, "CurrentCmd_Enable": 0}
_TIME_EPS = 1e-9
#: until this many sure frames set the origin, it may be late by up to ORIGIN_SLACK_CYCLES slots
ORIGIN_SETTLED_FRAMES, ORIGIN_SLACK_CYCLES = 8, 3


class CycleTracker:
    """Which plant cycle k a feedback frame belongs to, and where the plant's cycle 0 is on this node's clock.

    Each INV_Feedback carries ``Fb_Slot`` = k mod 16 (the slot it belongs to) and ``Fb_Counter`` (+1 per
    transmitted frame), so k is known up to a multiple of 16 from the frame alone: the smallest k after the
    previous one (one slot per frame, the counter's step when in sequence) with k = slot (mod 16), exact
    however late the frame arrives, as long as fewer than 16 slots were skipped. The clock chooses the
    multiple: the plant's cycle k goes out at ``origin + k * cycle_s`` or later, where ``origin`` is the
    earliest ``t - k * cycle_s`` seen on a frame whose k was sure; when the arrival puts the frame 16 or more
    slots past that k, the largest candidate not after the arrival is taken if the frame landed in that
    candidate's slot or the next one (the plant slept through the skipped slots and sent promptly), otherwise
    the counter's candidate stands (the frame itself was held back between the plant's wake and its send).
    Until a few frames have set the origin (the first feedback may itself have gone out late), the arrival
    is allowed to lie up to ``ORIGIN_SLACK_CYCLES`` slots short of the candidate's.
    """

    def __init__(self, cycle_s: float, *, use_clock: bool) -> None:
        self.cycle_s = cycle_s
        self.use_clock = use_clock
        self.k = -1
        self.last_counter: int | None = None
        self.origin: float | None = None  # node time of the plant's cycle 0 (this node's cycle count)
        self.anchors = 0  # frames the origin was taken from (the earliest of them counts)

    def on_feedback(self, counter: int, t: float, *, slot: int = 0, in_sequence: bool = True) -> int:
        """Fold in a feedback frame with good CRC and DLC that arrived at ``t``; returns k.

        ``in_sequence`` False (the E2E check found the counter out of sequence): the counter's step cannot be
        trusted, only that the frame is in a later slot."""
        slot %= COUNTER_MODULO
        if self.last_counter is None:  # the plant's first frame: the scenario starts at cycle 0
            self.k = slot
            sure = True
        else:
            step = (counter - self.last_counter) % COUNTER_MODULO
            if step == 0:  # a repeated counter (stale frame): no cycle passed as far as we can tell
                return self.k
            lo = self.k + (step if in_sequence else 1)
            k = lo + (slot - lo) % COUNTER_MODULO
            sure = in_sequence
            k_clock = self._clock_cycle(t)
            if k_clock is not None and k_clock >= k + COUNTER_MODULO:
                # the origin may still be late by a few slots (the first feedback itself sent late):
                # the clock's cycle then lies up to ORIGIN_SLACK slots short of the frame's
                slack = ORIGIN_SLACK_CYCLES if self.anchors < ORIGIN_SETTLED_FRAMES else 0
                late = k + (k_clock + slack - k) // COUNTER_MODULO * COUNTER_MODULO
                if k_clock - late <= 1 or not in_sequence:
                    k = late
                sure = False
            self.k = k
        self.last_counter = counter
        if sure:
            self._anchor(t)
        return self.k

    def _clock_cycle(self, t: float) -> int | None:
        """The plant's cycle whose slot ``t`` lies in, by this node's clock (None without a clock)."""
        if not self.use_clock or self.origin is None:
            return None
        return int((t - self.origin) / self.cycle_s + _TIME_EPS)

    def _anchor(self, t: float) -> None:
        self.anchors += 1
        origin = t - self.k * self.cycle_s
        if self.origin is None or origin < self.origin:
            self.origin = origin


class CtrlNode:
    """One motor control unit: speed loop + receive supervision + transmit path; no sockets, no clock."""

    def __init__(self, controller: SpeedController, codec: Codec | None = None, *, fb_timeout_s: float = 0.005,
                 cycle_s: float = 0.001, faults: tuple[FaultEvent, ...] = (), answer_slack_s: float = 0.0,
                 capacity: int = 3_600_000, record_store: Any = None) -> None:
        self.loop = SpeedLoop(controller, capacity=capacity, record_store=record_store)  # see SpeedLoop
        self.codec = codec if codec is not None else Codec()
        self.fb_timeout_s = fb_timeout_s
        self.cycle_s = cycle_s
        self.tracker = RxTracker(self.codec, ["INV_Feedback", "VCU_SpeedRequest"],
                                 timeouts={"INV_Feedback": fb_timeout_s}, max_delta_counter=MAX_DELTA_COUNTER)
        self.cycles = CycleTracker(cycle_s, use_clock=True)
        self.faults = TxFaults(faults, "ctrl")
        self.tx = TxPath(self.codec, CTRL_MESSAGES, self.faults)
        self.cmd_period_s = self.codec.cycle_time_s("MCU_CurrentCmd")
        self.answer_slack_s = answer_slack_s
        self.next_cmd: float | None = None  # the next cyclic command, unless an answer comes first
        self.newest: tuple[dict[str, Any], int] | None = None  # the newest command, the feedback it answers
        self.answered = False
        self.cmd_misses = 0
        self.status_period_s = self.codec.cycle_time_s("MCU_Status")
        self.diag_every = round(self.codec.cycle_time_s("MCU_Diag") / self.status_period_s)
        self.timing = WindowMax(2)  # lateness, compute (fed by the driver, in µs)
        self.frame_age_us = 0.0  # age of the newest feedback when handled (fed by the driver)
        self.next_status: float | None = None
        self.t_first = 0.0  # the first tick
        self.t_last = 0.0  # the last frame or tick
        self.t_ticked = float("-inf")  # the last tick
        self.status_phased = False
        self.status_ticks = self.status_misses = 0
        self.fb_frames = self.e2e_errors = 0
        self.fault_times: list[float] = []
        self.recoveries: list[float] = []
        self.events = EventList()
        self.own_ids = {self.codec.frame_id(name): name for name in CTRL_MESSAGES}
        watched = ("INV_Feedback", "VCU_SpeedRequest")
        self.request_doubtful = False  # an intrusion on VCU_SpeedRequest: wait for a request after it
        self.intrusion = IntrusionMonitor(periods_s={n: self.codec.cycle_time_s(n) for n in watched})

    # ------------------------------------------------------------------------------------------ facts
    @property
    def state(self) -> ControllerState:
        return self.loop.state

    def scenario_time(self, t: float) -> float:
        """Node time ``t`` on the plant's scenario clock (cycle k at ``k * cycle_s``; k counted from the first
        feedback this node heard, the plant's cycle 0 when it was there from the start). The origin is the
        earliest arrival less k cycles (:class:`CycleTracker`): a frame is never early, only late, so
        anchoring on the first feedback alone put this clock early by that frame's lateness (measured 1.3 ms
        when the plant's first cycle ran late: an event of the plant's cycle 1050 stamped 1.0488 s). Every
        event, fault window and delay of this node uses it; it never runs backwards."""
        origin = self.cycles.origin
        return t - origin if origin is not None else 0.0

    def _event(self, t: float, text: str) -> None:
        """An event at node time ``t``, or at the last tick if that came later: a frame that arrived before a
        tick but was handled after it (the tick found no valid feedback and said FAULT) changes the state
        when it is handled, so its event is never stamped before the FAULT it ends (one clock, in order)."""
        self.events.add(self.scenario_time(max(t, self.t_ticked)), text)

    # ------------------------------------------------------------------------------------------ receive
    def on_frame(self, msg: can.Message, t: float) -> list[can.Message]:
        """Every received frame goes through here (arrival time ``t``); returns the frames to send now
        (the command answering a valid feedback). This is the controller's one receive path. A second
        transmitter (one of the controller's own IDs from the bus, or two sequences on INV_Feedback or
        VCU_SpeedRequest: :mod:`hil.node.intrusion`) means FAULT with a zero command at once, and neither
        message is acted on while the intrusion lasts. The authenticated profile drops (and counts) a frame
        without a valid MAC and a fresh freshness value first."""
        if not self.tracker.authentic(msg):
            return []
        own = self.own_ids.get(msg.arbitration_id) if not msg.is_extended_id else None
        if own is not None:
            return self._intrusion(self.intrusion.on_own_id(own, t, self.scenario_time(t), bytes(msg.data), msg.timestamp), t)
        decoded, state = self.tracker.on_frame(msg, t)
        if decoded is None:
            return []
        if decoded.name in ("VCU_SpeedRequest", "INV_Feedback"):
            finding = self.intrusion.on_checked(decoded.name, state, decoded.counter, bytes(msg.data), t,
                                                self.scenario_time(t), msg.timestamp)
            if finding is not None and decoded.name == "VCU_SpeedRequest":
                self.request_doubtful = True  # the held reference may be the rogue's
            out = self._intrusion(finding, t)
            if self.intrusion.active(t):
                return out
        if decoded.name == "VCU_SpeedRequest":
            if state is E2EState.OK:
                self.loop.on_speed_request(decoded.values)
                self.request_doubtful = False
                return self._standby(t)
            return []
        if decoded.name == "INV_Status":
            if state is E2EState.OK:
                self.loop.on_status(decoded.values)  # the envelope at the measured DC voltage
            return []
        if self.request_doubtful:  # no answer (FAULT holds) until a speed request after the intrusion
            return []
        if decoded.name != "INV_Feedback":
            return []
        self.fb_frames += 1
        self.t_last = t
        if decoded.crc_ok and decoded.dlc_ok and decoded.counter is not None:
            self.cycles.on_feedback(decoded.counter, t, slot=int(decoded.values.get("Fb_Slot", 0)),
                                    in_sequence=state is not E2EState.WRONG_SEQUENCE)
        if state is not E2EState.OK:
            self.e2e_errors += 1
            return []
        return self._answer(decoded.values, decoded.counter or 0, t)

    def _standby(self, t: float) -> list[can.Message]:
        """A speed request that disables the drive (the plant's VCU announces the scenario's end with one):
        stand-by with the safe command, and the feedback that stops then is no fault. One that enables it
        again: INIT, and the next valid feedback starts the loop (bumpless)."""
        loop = self.loop
        if not loop.enabled and loop.state != ControllerState.STANDBY:
            loop.state = ControllerState.STANDBY
            self._event(t, "drive disabled by VCU_SpeedRequest: STANDBY, safe command")
            return self._status_frames(t)
        if loop.enabled and loop.state == ControllerState.STANDBY:
            loop.state = ControllerState.INIT
            self._event(t, "drive enabled by VCU_SpeedRequest: INIT")
        return []

    def _answer(self, values: dict[str, Any], fb_counter: int, t: float) -> list[can.Message]:
        if self.loop.state == ControllerState.STANDBY:  # answered with the safe command, no loop step
            self.newest = (SAFE_COMMAND, fb_counter)
            out = self.tx.release(self.scenario_time(t))
            self._command(out, SAFE_COMMAND, fb_counter, self.scenario_time(t))
            self.answered = True
            return out
        was_fault = self.loop.state == ControllerState.FAULT
        cmd = self.loop.on_feedback(values, self.cycles.k)
        t_sim = self.scenario_time(t)
        for text in self.faults.newly_active(t_sim):
            self._event(t, text)
        out = self.tx.release(t_sim)
        self._command(out, cmd, fb_counter, t_sim)
        self.newest = (cmd, fb_counter)
        self.answered = True  # the next tick re-anchors the cyclic schedule on this answer
        self._phase_status(t)
        if was_fault:
            self.recoveries.append(self.scenario_time(max(t, self.t_ticked)))
            self._event(t, "valid feedback again: RUN")
        return out

    def _command(self, out: list[can.Message], values: dict[str, Any], echo: int, t_sim: float) -> None:
        """Append the MCU_CurrentCmd frame of ``values`` answering the feedback with counter ``echo``."""
        msg, _ = self.tx.frame("MCU_CurrentCmd", {**values, "CurrentCmd_FbEcho": echo}, t_sim)  # FbEcho's one owner
        if msg is not None:
            out.append(msg)

    def _phase_status(self, t: float) -> None:
        """Keep the 10 ms frames half a cycle away from the plant's deadlines: a status tick due within the
        next cycle is moved to half a cycle after this feedback (at this node's higher priority, a tick
        landing on the plant's deadline would make the plant wake late)."""
        if self.status_phased or self.next_status is None:
            return  # shift at most once per tick
        if self.next_status - t < self.cycle_s:
            self.next_status = t + 0.5 * self.cycle_s
            self.status_phased = True

    # ------------------------------------------------------------------------------------------ cycle
    def next_due(self) -> float | None:
        """Node time of the next scheduled frame (None before the first tick): a driver may sleep until it."""
        if self.next_status is None or self.next_cmd is None:
            return None
        return min(self.next_status, self.next_cmd)

    def tick(self, t: float) -> list[can.Message]:
        """At node time ``t``: the status frames when due (missed slots skipped, never sent in a burst),
        then the feedback timeout (FAULT, zero command, a status frame saying so)."""
        out: list[can.Message] = []
        self.t_ticked = max(self.t_ticked, t)
        if self.next_status is None:
            self.next_status = self.t_first = t
        if t >= self.next_status:
            out += self._status_frames(t)
            self.next_status += self.status_period_s
            if self.next_status <= t:
                missed = int((t - self.next_status) // self.status_period_s) + 1
                self.status_misses += missed
                self.next_status += missed * self.status_period_s
        out += self._supervise(t)
        if self.answered or self.next_cmd is None:
            # an answer was this cycle's command: the cyclic one waits a period from now (plus, in real
            # time, slack for the next feedback's jitter, so an answer is not doubled by a repeat)
            self.next_cmd = t + (self.cmd_period_s + self.answer_slack_s if self.answered else 0.0)
            self.answered = False
        if t >= self.next_cmd - _TIME_EPS:
            out += self._cyclic_command(t)
            self.next_cmd += self.cmd_period_s
            if self.next_cmd <= t - _TIME_EPS:  # missed slots: skip, never burst
                missed = int((t - self.next_cmd) // self.cmd_period_s) + 1
                self.cmd_misses += missed
                self.next_cmd += missed * self.cmd_period_s
        return out

    def _cyclic_command(self, t: float) -> list[can.Message]:
        """MCU_CurrentCmd on the node's own 1 ms schedule when no answer went out: the newest command (RUN,
        while the newest feedback frame was valid), or the safe command (no valid feedback yet, the newest
        frame invalid, FAULT, stand-by), answering the newest valid feedback."""
        t_sim = self.scenario_time(t)
        out = self.tx.release(t_sim)
        echo = self.newest[1] if self.newest is not None else 0
        newest_valid = self.tracker.checkers["INV_Feedback"].last_state in (None, E2EState.OK)
        if self.loop.state == ControllerState.RUN and self.newest is not None and newest_valid:
            self._command(out, self.newest[0], echo, t_sim)
        else:
            self._command(out, SAFE_COMMAND, echo, t_sim)
        return out

    def _supervise(self, t: float) -> list[can.Message]:
        if self.loop.state != ControllerState.RUN:
            return []
        if self.tracker.status("INV_Feedback", t) is not E2EState.TIMEOUT:
            return []
        self.loop.on_feedback_lost()
        self.fault_times.append(self.scenario_time(t))
        self._event(t, f"no valid feedback for {self.fb_timeout_s * 1e3:g} ms: FAULT, zero command")
        return self._status_frames(t)

    def _intrusion(self, finding: str | None, t: float) -> list[can.Message]:
        """A new intrusion (``finding``): an event, and FAULT with its zero command at once."""
        if finding is None:
            return []
        self._event(t, finding)
        if self.loop.state != ControllerState.RUN:
            return []
        self.loop.on_feedback_lost()
        self.fault_times.append(self.scenario_time(t))
        self._event(t, "intrusion: FAULT, zero command")
        return self._status_frames(t)

    def _status_frames(self, t: float) -> list[can.Message]:
        self.status_phased = False
        t_sim = self.scenario_time(t)
        out = self.tx.release(t_sim)
        loop = self.loop
        late, comp = self.timing.take()
        frames: list[tuple[str, dict[str, Any]]] = [
            ("MCU_Status", {"CtrlSt_DistEst": loop.last_d_hat, "CtrlSt_Sliding": loop.last_sliding,
                            "CtrlSt_State": int(loop.state)}),
            ("MCU_Timing", {"CtrlTm_LatenessUs": late, "CtrlTm_ComputeUs": comp,
                            "CtrlTm_FrameAgeUs": self.frame_age_us, "CtrlTm_Misses": self.status_misses % 256})]
        self.status_ticks += 1
        if self.status_ticks % self.diag_every == 0:
            fb = self.tracker.checkers["INV_Feedback"]
            frames.append(("MCU_Diag", {
                "CtrlDg_E2EErrors": fb.repeated + fb.wrong_sequence + fb.error,
                "CtrlDg_Timeouts": len(self.fault_times), "CtrlDg_UnknownFrames": self.tracker.unknown_frames,
                "CtrlDg_Uptime": int(max(0.0, t - self.t_first))}))
        for name, values in frames:
            msg, _ = self.tx.frame(name, values, t_sim)
            if msg is not None:
                out.append(msg)
        return out

    def fault_command(self) -> list[can.Message]:
        """FAULT now (as a feedback timeout would do) and the cyclic safe command it sends (offline re-run)."""
        self.loop.on_feedback_lost()
        return self._cyclic_command(self.t_last)

    def repeat_command(self) -> list[can.Message]:
        """The cyclic repeat of the newest command, as sent when no feedback came in time (offline re-run)."""
        return self._cyclic_command(self.t_last)

    # ------------------------------------------------------------------------------------------ results
    def trimmed_record(self) -> dict[str, Any]:
        return self.loop.trimmed_record()

    def stats(self) -> dict[str, Any]:
        """The protocol's part of the controller's stats JSON (keys read by tests and tools)."""
        return {
            "feedback_frames": self.fb_frames, "status_misses": self.status_misses,
            "e2e": self.tracker.checkers["INV_Feedback"].counts(),
            "unknown_frames": self.tracker.unknown_frames,
            "faults_s": self.fault_times, "faults_applied": dict(self.faults.applied),
            "recoveries_s": self.recoveries, "command_slots_missed": self.cmd_misses,
            "events": self.events.to_list(),
            **self.intrusion.stats(), **self.tracker.secoc_stats(),
        }
