"""`hil-ctrl`: the motor control unit's speed loop on a CAN bus (the device under test).

The speed loop is synchronised to the inverter like a real MCU's: each valid INV_Feedback frame triggers one
controller step and an immediate MCU_CurrentCmd answering it (``CurrentCmd_FbEcho`` = the feedback's
counter). MCU_Status and MCU_Timing go out every 10 ms and MCU_Diag every 100 ms on the node's own absolute
deadlines (missed slots skipped). With no valid feedback for ``fb_timeout_s`` the node enters FAULT and
commands zero current (sent every 10 ms); it recovers on the next valid feedback.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import can

from hil.canbus.bus import open_bus
from hil.canbus.codec import DEFAULT_DBC, Codec, RxTracker
from hil.canbus.e2e import MAX_DELTA_COUNTER, E2EState
from hil.control.base import SpeedController
from hil.node.ctrl import ControllerState, CtrlNode
from hil.daemon.common import (DaemonOutputs, EventLog, PeakHold, RtChoice, Say, Stop, Transmitter,
                               TxCounter, block_stop_signals, finish_outputs, install_stop_handlers,
                               open_outputs)
from hil.config import FaultEvent
from hil.node.faults import TxFaults
from hil.realtime.stats import LatencyStats

CTRL_SIGNALS = (
    "observer/d_hat_nm", "observer/sliding",
    "timing/ctrl/lateness_us", "timing/ctrl/compute_us", "timing/ctrl/round_trip_us",
    "timing/ctrl/frame_age_us", "timing/ctrl/misses",
    "e2e/ctrl/state", "e2e/ctrl/errors",
)

STATUS_PERIOD_S = 0.010


@dataclass
class CtrlSettings:
    bus: str
    lockstep: bool = False
    fb_timeout_s: float = 0.005
    duration_s: float | None = None
    cycle_s: float = 0.001
    dbc: str | None = None
    rt: RtChoice = field(default_factory=RtChoice)
    faults: tuple[FaultEvent, ...] = ()
    outputs: DaemonOutputs = field(default_factory=DaemonOutputs)


class CtrlDaemon:
    def __init__(self, controller: SpeedController, settings: CtrlSettings, say: Say) -> None:
        self.s = settings
        self.say = say
        self.codec = Codec(settings.dbc or DEFAULT_DBC)
        self.node = CtrlNode(controller)
        timeouts = {"INV_Feedback": settings.fb_timeout_s}
        self.tracker = RxTracker(self.codec, ["INV_Feedback", "VCU_SpeedRequest"], timeouts=timeouts,
                                 max_delta_counter=MAX_DELTA_COUNTER)
        c = self.codec
        self.tx_ids = c.tx_ids("CTRL")
        self.tx = TxCounter(self.codec.profile)
        self.lateness = LatencyStats()
        self.compute = LatencyStats()
        self.k = -1
        self.last_fb_counter: int | None = None
        self.last_fb_time: float | None = None
        self.counter_frozen = False
        self.next_status = 0.0
        self.status_phased = False
        self.fb_frames = 0
        self.e2e_errors = 0
        self.fault_times: list[float] = []
        self.tx_faults = TxFaults(settings.faults, "ctrl")
        self.txr: Transmitter | None = None
        self.recoveries: list[float] = []
        self.status_ticks = 0
        self.status_misses = 0
        self.event_log = EventLog(say)
        self.bus: can.BusABC | None = None
        self.log: Any = None
        self.rec: Any = None
        self.rt_report: Any = None
        self.t_start = 0.0
        self.late_last = 0.0
        self.compute_last = 0.0
        self.timing_peaks = PeakHold(2)  # lateness, compute

    def _open(self) -> None:
        out = self.s.outputs
        self.bus = open_bus(self.s.bus, own_tx_ids=self.tx_ids, fd=self.codec.profile.is_fd)
        self.rec, self.log = open_outputs(out, CTRL_SIGNALS, blueprint=False)
        self.event_log.rec = self.rec
        self.txr = Transmitter(self.bus, self.codec, ("MCU_CurrentCmd", "MCU_Status", "MCU_Timing", "MCU_Diag"),
                               self.tx_faults, self.tx, self.log)

    def _t_sim(self) -> float:
        return max(self.k, 0) * self.s.cycle_s

    def _t_now(self) -> float:
        """Scenario time now: the last feedback's cycle plus the time since it arrived (real time)."""
        t = self._t_sim()
        if not self.s.lockstep and self.last_fb_time is not None:
            t += max(0.0, time.time() - self.last_fb_time)
        return t

    def _event(self, text: str) -> None:
        self.event_log(self._t_now(), text)

    # ------------------------------------------------------------------------------------------ frames
    def _handle(self, msg: can.Message) -> None:
        woke = time.time()
        t0 = time.perf_counter()
        if self.log is not None:
            self.log.write(msg)
        decoded, state = self.tracker.on_frame(msg, time.monotonic())
        if decoded is None:
            return
        if decoded.name == "VCU_SpeedRequest":
            if state is E2EState.OK:
                self.node.on_speed_request(decoded.values)
            return
        if decoded.name != "INV_Feedback":
            return
        self.fb_frames += 1
        if decoded.crc_ok and decoded.dlc_ok and decoded.counter is not None:
            self._track_cycle(decoded.counter, msg.timestamp or time.time())  # arrival, not handling, time
        if state is not E2EState.OK:
            self.e2e_errors += 1
            return
        was_fault = self.node.state == ControllerState.FAULT
        cmd = self.node.on_feedback(decoded.values, self.k)
        cmd["CurrentCmd_FbEcho"] = decoded.counter
        assert self.bus is not None
        assert self.txr is not None
        self._announce_faults()
        self.txr.flush_delayed()
        self.txr.send("MCU_CurrentCmd", cmd, self._t_sim())
        self._phase_status(time.monotonic())
        if was_fault:
            self.recoveries.append(self._t_sim())
            self._event("valid feedback again: RUN")
        self.late_last = max(0.0, (woke - msg.timestamp) * 1e6) if msg.timestamp else 0.0
        self.compute_last = (time.perf_counter() - t0) * 1e6
        self.lateness.add(self.late_last)
        self.compute.add(self.compute_last)
        if self.rec is not None:
            m = self.timing_peaks.update((self.late_last, self.compute_last))
            self.rec.log(self._t_sim(), (
                self.node.last_d_hat, self.node.last_sliding, m[0], m[1], 0.0,
                m[0], float(self.status_misses), float(state), float(self.e2e_errors)))

    def _track_cycle(self, counter: int, now: float) -> None:
        """Which plant cycle k a feedback frame belongs to.

        The 4-bit counter gives k modulo 16 exactly; in real time the clock says roughly how many cycles
        passed since the previous feedback (the plant skips slots when it stalls, and sends no frame for
        them), so the step is the value congruent to the counter delta that is nearest to the clock's
        count. In lock-step no slot is ever skipped and the counter delta alone is exact.
        """
        if self.last_fb_counter is None:
            self.k = 0
        else:
            step = (counter - self.last_fb_counter) % 16
            if step == 0:  # a repeated counter (stale frame): no cycle passed as far as we can tell
                self.counter_frozen = True
                return
            if not self.s.lockstep and self.last_fb_time is not None:
                elapsed = (now - self.last_fb_time) / self.s.cycle_s
                if self.counter_frozen:  # the sender's counter stood still while cycles passed: the clock
                    step = max(1, round(elapsed))
                else:
                    step += 16 * max(0, round((elapsed - step) / 16))
            self.counter_frozen = False
            self.k += step
        self.last_fb_counter = counter
        self.last_fb_time = now

    def _phase_status(self, now: float) -> None:
        """Keep the 10 ms frames half a cycle away from the plant's deadlines: a status tick due within the
        next cycle is moved to half a cycle after this feedback (at this node's higher priority, a tick
        landing on the plant's deadline would make the plant wake late)."""
        if self.s.lockstep or self.status_phased or self.last_fb_time is None:
            return  # lock-step has no deadlines to keep away from; shift at most once per tick
        if self.next_status - now < self.s.cycle_s:
            self.next_status = now + 0.5 * self.s.cycle_s
            self.status_phased = True

    def _send_status(self) -> None:
        self.status_phased = False
        txr, node, t = self.txr, self.node, self._t_sim()
        assert txr is not None
        txr.flush_delayed()
        if node.state == ControllerState.FAULT:
            txr.send("MCU_CurrentCmd", {**node.on_feedback_lost(), "CurrentCmd_FbEcho": 0}, t)
        txr.send("MCU_Status", {"CtrlSt_DistEst": node.last_d_hat, "CtrlSt_Sliding": node.last_sliding,
                                "CtrlSt_State": int(node.state)}, t)
        txr.send("MCU_Timing", {
            "CtrlTm_LatenessUs": self.lateness.window_max_and_reset(),
            "CtrlTm_ComputeUs": self.compute.window_max_and_reset(),
            "CtrlTm_FrameAgeUs": self.late_last, "CtrlTm_Misses": self.status_misses % 256}, t)
        self.status_ticks += 1
        if self.status_ticks % 10 == 0:
            fb = self.tracker.checkers["INV_Feedback"]
            txr.send("MCU_Diag", {
                "CtrlDg_E2EErrors": fb.repeated + fb.wrong_sequence + fb.error,
                "CtrlDg_Timeouts": len(self.fault_times), "CtrlDg_UnknownFrames": self.tracker.unknown_frames,
                "CtrlDg_Uptime": int(time.monotonic() - self.t_start)}, t)

    def _announce_faults(self) -> None:
        for text in self.tx_faults.newly_active(self._t_sim()):
            self._event(text)

    def _supervise(self) -> None:
        if self.s.lockstep or self.node.state != ControllerState.RUN:
            return
        if self.tracker.status("INV_Feedback", time.monotonic()) is E2EState.TIMEOUT:
            self.node.on_feedback_lost()
            self.fault_times.append(self._t_now())
            self._event(f"no valid feedback for {self.s.fb_timeout_s * 1e3:g} ms: FAULT, zero command")
            self._send_status()

    def _loop(self) -> None:
        assert self.bus is not None
        bus = self.bus
        self.next_status = time.monotonic()
        end = None if self.s.duration_s is None else self.next_status + self.s.duration_s
        while end is None or time.monotonic() < end:
            now = time.monotonic()
            msg = bus.recv(max(0.0, min(self.next_status - now, self.s.cycle_s)))
            if msg is not None:
                self._handle(msg)
            now = time.monotonic()
            if now >= self.next_status:
                self._send_status()
                self.next_status += STATUS_PERIOD_S
                if self.next_status <= now:  # missed status slots: skip, never burst
                    missed = int((now - self.next_status) // STATUS_PERIOD_S) + 1
                    self.status_misses += missed
                    self.next_status += missed * STATUS_PERIOD_S
            self._supervise()

    def run(self) -> int:
        install_stop_handlers()
        result = "completed"
        try:
            self._open()
            self.say(f"bus {self.s.bus}, controller {self.node.controller.name}, "
                     f"{'lock-step' if self.s.lockstep else 'real time'}")
            rt_opts = self.s.rt.options()
            if rt_opts is not None and not self.s.lockstep:
                from hil.realtime.rt import apply_rt

                self.rt_report = apply_rt(rt_opts)
                self.say(self.rt_report.summary())
            self.t_start = time.monotonic()
            self._loop()
        except Stop as sig:
            result = f"stopped by {sig}"
        finally:
            block_stop_signals()
            self._finish(result)
        return 0

    def stats(self, result: str) -> dict[str, Any]:
        wall = max(1e-9, time.monotonic() - self.t_start) if self.t_start else 0.0
        return {
            "node": "ctrl", "result": result, "mode": "lockstep" if self.s.lockstep else "realtime",
            "bus": self.s.bus, "controller": self.node.controller.name, "wall_s": wall,
            "rt": self.rt_report.summary() if self.rt_report is not None else "rt: not applied",
            "loop_lateness_us": self.lateness.to_dict(), "compute_us": self.compute.to_dict(),
            "feedback_frames": self.fb_frames, "status_misses": self.status_misses,
            "e2e": self.tracker.checkers["INV_Feedback"].counts(),
            "unknown_frames": self.tracker.unknown_frames,
            "faults_s": self.fault_times, "faults_applied": dict(self.tx_faults.applied), "recoveries_s": self.recoveries,
            "events": self.event_log.stats(), **self.tx.stats(wall),
        }

    def _finish(self, result: str) -> None:
        errors = finish_outputs(self.s.outputs, self.node.trimmed_record(), self.rec, self.log, self.bus,
                                self.rt_report, lambda: self.stats(result))
        if not self.t_start:
            return
        self.say(f"{result}; {self.fb_frames} feedback frames, E2E errors {self.e2e_errors}, "
                 f"faults {len(self.fault_times)}")
        for e in errors:
            self.say(f"error writing {e}")
