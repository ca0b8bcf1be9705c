"""`hil-ctrl`: the controller node (:class:`hil.node.ctrl.CtrlNode`) on a CAN bus (the device under test).

Real time: the node's clock is the monotonic clock; every received frame goes to the node at once (a valid
feedback is answered by the command the node returns), and between frames the node's tick sends its
cyclic frames and supervises the feedback timeout. Lock-step: the node's clock is the plant's cycle, and
it ticks when the plant's handshake says cycle k is out (:mod:`hil.daemon.lockstep`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import can

from hil.canbus.bus import MAX_RX_PER_CYCLE, RX_BUDGET_CYCLES
from hil.config import FaultEvent
from hil.control.base import SpeedController
from hil.daemon.base import DaemonBase, DaemonSettings
from hil.daemon.common import PeakHold, Say
from hil.daemon.lockstep import DONE_ID, HELLO, STEP_ID, handshake_cycle, handshake_frame
from hil.node.ctrl import CtrlNode
from hil.realtime.stats import LatencyStats
from hil.record.spool import RowSpool


CTRL_SIGNALS = (
    "observer/d_hat_nm", "observer/sliding",
    "timing/ctrl/lateness_us", "timing/ctrl/compute_us", "timing/ctrl/round_trip_us",
    "timing/ctrl/frame_age_us", "timing/ctrl/misses",
    "e2e/ctrl/state", "e2e/ctrl/errors",
)


@dataclass
class CtrlSettings(DaemonSettings):
    fb_timeout_s: float = 0.005
    duration_s: float | None = None
    cycle_s: float = 0.001
    faults: tuple[FaultEvent, ...] = ()


def wall_minus_monotonic(samples: int = 20) -> float:
    """``time.time() - time.monotonic()``, from the tightest of ``samples`` bracketed reads."""
    best = (float("inf"), 0.0)
    for _ in range(samples):
        a = time.monotonic()
        w = time.time()
        b = time.monotonic()
        best = min(best, (b - a, w - 0.5 * (a + b)))
    return best[1]


class CtrlDaemon(DaemonBase):
    node_name = "ctrl"

    def __init__(self, controller: SpeedController, settings: CtrlSettings, say: Say) -> None:
        super().__init__(settings, say)
        self.s: CtrlSettings = settings
        # real time: a repeat waits half a cycle past the period for the next feedback (its jitter)
        slack = 0.0 if settings.lockstep else 0.5 * settings.cycle_s
        self.node = CtrlNode(controller, self.codec, fb_timeout_s=settings.fb_timeout_s, cycle_s=settings.cycle_s,
                             faults=settings.faults, answer_slack_s=slack,
                             record_store=RowSpool)  # streamed to disk: flat memory
        self.lateness, self.compute = LatencyStats(), LatencyStats()
        self.timing_peaks = PeakHold(2)  # lateness, compute
        self.t0 = 0.0
        self.step_k = -1  # lock-step: the last cycle the plant's handshake announced
        self.rx_capped = 0  # cycles in which MAX_RX_PER_CYCLE frames came and the rest had to wait
        self.wall_offset = 0.0  # time.time() - time.monotonic(), measured at the start

    def _now(self) -> float:
        return time.monotonic() - self.t0

    def _arrival(self, msg: can.Message) -> float:
        """The node time a frame arrived at: lock-step, the plant's cycle; real time, its receive stamp (wall
        clock, from the kernel) on the monotonic clock through an offset measured once: reading both clocks
        per frame put a frame early by however long the process was preempted between the two reads."""
        if self.s.lockstep:
            return (self.step_k + 1) * self.s.cycle_s
        now = self._now()
        return min(now, msg.timestamp - self.wall_offset - self.t0) if msg.timestamp else now

    # ------------------------------------------------------------------------------------------ frames
    def _handle(self, msg: can.Message) -> None:
        woke = time.time()
        c0 = time.perf_counter()
        self.log_rx(msg)
        node = self.node
        out = node.on_frame(msg, self._arrival(msg))
        if not out:
            return
        self.send_frames(out)
        late = max(0.0, (woke - msg.timestamp) * 1e6) if msg.timestamp else 0.0
        compute = (time.perf_counter() - c0) * 1e6
        self.lateness.add(late)
        self.compute.add(compute)
        node.timing.note(late, compute)
        node.frame_age_us = late
        self.forward_events(node)
        if self.rec is not None:
            m = self.timing_peaks.update((late, compute))
            verdict = node.tracker.checkers["INV_Feedback"].last_state
            self.rec.log(max(node.cycles.k, 0) * node.cycle_s, (
                node.loop.last_d_hat, node.loop.last_sliding, m[0], m[1], 0.0, m[0],
                float(node.status_misses), float(verdict or 0), float(node.e2e_errors)))

    def _tick(self, t: float) -> None:
        self.send_frames(self.node.tick(t))
        self.forward_events(self.node)

    # ------------------------------------------------------------------------------------------ loops
    def _run_realtime(self) -> None:
        assert self.bus is not None
        bus, node, cycle = self.bus, self.node, self.s.cycle_s
        end = None if self.s.duration_s is None else self.s.duration_s
        window_end, handled, busy = 0.0, 0, 0.0  # busy: CPU time spent on frames in this cycle
        while end is None or self._now() < end:
            now = self._now()
            if now >= window_end:
                window_end, handled, busy = now + cycle, 0, 0.0
            if handled >= MAX_RX_PER_CYCLE or busy > RX_BUDGET_CYCLES * cycle:
                # a flood: sleep out the cycle (at least the rest of the budget's share of one) so no
                # lower-priority task (the plant's safety reaction on this CPU) is starved; the rest waits
                self.rx_capped += 1
                time.sleep(max((1.0 - RX_BUDGET_CYCLES) * cycle, window_end - now))
                self._tick(self._now())
                continue
            due = node.next_due()
            wait = cycle if due is None else min(max(0.0, due - now), cycle)
            msg = bus.recv(wait)
            while msg is not None:  # every frame already queued before the tick: a feedback that came in
                handled += 1  # time is handled before the tick could time it out (events in order)
                c0 = time.thread_time()
                self._handle(msg)
                busy += time.thread_time() - c0
                if handled >= MAX_RX_PER_CYCLE or busy > RX_BUDGET_CYCLES * cycle:
                    break
                msg = bus.recv(0.0)
            self._tick(self._now())

    def _run_lockstep(self) -> None:
        assert self.bus is not None
        bus = self.bus
        end = None if self.s.duration_s is None else self.s.duration_s
        while end is None or self._now() < end:
            msg = bus.recv(0.05)
            if msg is None or msg.arbitration_id == DONE_ID:
                continue
            k = handshake_cycle(msg, STEP_ID)
            if k is None:
                self._handle(msg)
            elif k == HELLO:
                bus.send(handshake_frame(DONE_ID, HELLO))
            else:
                self.step_k = k
                self._tick(k * self.s.cycle_s)
                bus.send(handshake_frame(DONE_ID, k))

    def _start(self) -> None:
        self._open(self.codec.tx_ids("CTRL") | {DONE_ID}, CTRL_SIGNALS, blueprint=False)
        self.say(f"bus {self.s.bus}, controller {self.node.loop.controller.name}, "
                 f"{'lock-step' if self.s.lockstep else 'real time'}")
        self._apply_rt()
        self.t_start = self.t0 = time.monotonic()
        self.wall_offset = wall_minus_monotonic()

    # ------------------------------------------------------------------------------------------ outputs
    def node_stats(self) -> dict[str, Any]:
        return {"controller": self.node.loop.controller.name, "loop_lateness_us": self.lateness.to_dict(),
                "compute_us": self.compute.to_dict(), "rx_capped_cycles": self.rx_capped,
                "own_id_frames_from_bus": getattr(self.bus, "own_id_foreign", 0),
                "malformed_frames_from_bus": getattr(self.bus, "malformed", 0),
                "kernel_dropped_frames": self.kernel_drops, **self.node.stats()}

    def summary(self, result: str) -> str:
        n = self.node
        return (f"{result}; {n.fb_frames} feedback frames, E2E errors {n.e2e_errors}, "
                f"faults {len(n.fault_times)}")
