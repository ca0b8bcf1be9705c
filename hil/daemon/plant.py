"""`hil-plant`: the plant node (:class:`hil.node.plant.PlantNode`) on a CAN bus.

Real time: one absolute-deadline loop at the CAN cycle (1 ms) ticks the node, sends what it gives, advances
the physics, and between deadlines hands every received frame to the node. Missed slots are skipped and
counted (their physics still runs, no frames are sent for them). Lock-step: cycle k advances only once the
controller has handled cycle k (:mod:`hil.daemon.lockstep`); the node's time is then ``k * cycle``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from hil.canbus.bus import MAX_RX_PER_CYCLE, RX_BUDGET_CYCLES
from hil.config import PlantConfig, Scenario
from hil.daemon.base import DaemonBase, DaemonSettings
from hil.daemon.common import PeakHold, Say
from hil.daemon.lockstep import DONE_ID, HELLO, STEP_ID, await_done, handshake_cycle, handshake_frame
from hil.node.plant import RECORD_FIELDS, CmdVerdict, PlantNode
from hil.realtime.clock import DeadlineLoop, MonotonicClock
from hil.realtime.stats import LatencyStats
from hil.record.spool import RowSpool


PLANT_SIGNALS = (
    "speed/actual_rpm", "speed/reference_rpm",
    "current/iq_a", "current/id_a", "current/iq_ref_a", "current/id_ref_a",
    "torque/electromagnetic_nm", "torque/load_nm",
    "observer/d_true_nm",
    "vehicle/speed_kmh", "vehicle/grade_pct",
    "inverter/vdc_v", "inverter/state",
    "timing/plant/lateness_us", "timing/plant/compute_us", "timing/plant/round_trip_us",
    "timing/plant/frame_age_us", "timing/plant/misses",
    "e2e/plant/state", "e2e/plant/errors",
)
_RECORD_KEYS = ("speed", "speed_ref", "iq", "id", "iq_ref", "id_ref", "torque", "load_torque", "d_true",
                "vehicle_speed", "grade")  # the order of PLANT_SIGNALS
#: where _RECORD_KEYS sit in a row of the model's record (RECORD_FIELDS order: "t" first)
_ROW = slice(RECORD_FIELDS.index(_RECORD_KEYS[0]), RECORD_FIELDS.index(_RECORD_KEYS[-1]) + 1)
assert RECORD_FIELDS[_ROW] == _RECORD_KEYS


#: bounds of the start-up discard of queued frames: a flood before the start cannot hold the start back
BACKLOG_DISCARD_S, BACKLOG_DISCARD_FRAMES = 0.5, 100_000


@dataclass
class PlantSettings(DaemonSettings):
    cmd_timeout_s: float = 0.005
    resync_frames: int = 3
    wait_peer_s: float = 15.0
    lockstep_timeout_s: float = 5.0
    rx_margin_s: float = 0.0004
    started_file: Path | None = None  # touched when the scenario clock starts (for drills)


class PlantDaemon(DaemonBase):
    node_name = "plant"

    def __init__(self, cfg: PlantConfig, scenario: Scenario, settings: PlantSettings, say: Say) -> None:
        super().__init__(settings, say)
        self.s: PlantSettings = settings
        self.scenario = scenario
        self.node = PlantNode(cfg, scenario, self.codec, cmd_timeout_s=settings.cmd_timeout_s,
                              resync_frames=settings.resync_frames, record_store=RowSpool)  # flat memory
        PlantNode(cfg, scenario, self.codec).advance(0)  # load the numba kernel now (~0.2 s), not in cycle 0
        self.loop: DeadlineLoop | None = None
        self.round_trip, self.round_trip_handled, self.frame_age = LatencyStats(), LatencyStats(), LatencyStats()
        self.fb_sent_at = [math.nan] * 16
        self.rx_frames = 0
        self.pre_start_frames = 0  # frames queued before the scenario clock started, discarded (logged)
        self.drain_capped = 0  # cycles whose pre-tick drain stopped at MAX_RX_PER_CYCLE, frames still queued
        self.last = {"late": 0.0, "compute": 0.0, "rt": 0.0, "age": 0.0}
        self.timing_peaks = PeakHold(4)  # lateness, compute, round trip, frame age

    # ------------------------------------------------------------------------------------------ frames
    def _now(self) -> float:
        assert self.loop is not None and self.loop.t0 is not None
        return time.monotonic() - self.loop.t0

    def _handle(self, msg: can.Message, t: float) -> None:
        self.rx_frames += 1
        self.log_rx(msg)
        if msg.timestamp and not self.s.lockstep:  # real time: the node time it arrived (its receive stamp)
            t -= min(max(0.0, time.time() - msg.timestamp), 0.1)
        verdict = self.node.on_frame(msg, t)
        if verdict >= CmdVerdict.RESYNC and msg.timestamp:
            self.last["age"] = max(0.0, (time.time() - msg.timestamp) * 1e6)
            self.frame_age.add(self.last["age"])
        sent = self.fb_sent_at[self.node.fb_counter]
        if verdict is CmdVerdict.FRESH and not math.isnan(sent):
            # round trip = feedback sent -> command received (the interface's receive stamp, kernel time on
            # socketcan and udp_multicast); the plant's own wait before it looks is in round_trip_handled
            handled = time.time()
            received = msg.timestamp if msg.timestamp and msg.timestamp <= handled else handled
            self.last["rt"] = (received - sent) * 1e6
            self.round_trip.add(self.last["rt"])
            self.round_trip_handled.add((handled - sent) * 1e6)

    def _cycle(self, k: int, t: float) -> None:
        """Tick the node for cycle k (its frames carry the sensors at t_k), advance the physics, record, then
        send the frames: the cycle's last act, so that a controller that does not preempt the plant on a
        shared CPU answers as soon as the plant blocks, not after the plant's own work."""
        node = self.node
        frames = node.tick(k, t)
        node.advance(k)
        self._record(k, t)
        self.send_frames(frames)
        fb = node.fb_frame
        self.fb_sent_at[node.fb_counter] = fb.timestamp if fb is not None and fb.timestamp else math.nan
        if self.s.lockstep:
            assert self.bus is not None
            self.bus.send(handshake_frame(STEP_ID, k))
        self.forward_events(node)

    def _records(self, first: int, stop: int) -> None:
        for j in range(first, stop):
            self._record(j, self._now())

    def _record(self, k: int, t: float) -> None:
        if self.rec is None:
            return
        node, model = self.node, self.node.model
        misses = float(self.loop.misses if self.loop else 0)
        last = self.last
        m = self.timing_peaks.update((last["late"], last["compute"], last["rt"], last["age"]))
        if k == model.k - 1:  # the cycle just advanced: its row as the model built it
            row = model.last_row
            t_k, values = row[0], row[_ROW]
        else:  # a skipped slot's row, advanced earlier: read back from the record
            r = model.record
            t_k, values = r["t"][k], tuple(r[key][k] for key in _RECORD_KEYS)
        self.rec.log(t_k, (*values, model.plant.vdc_v, float(node.state),
                           *m, misses, float(node.e2e_state(t)), float(node.cmd_e2e_errors)))

    # ------------------------------------------------------------------------------------------ loops
    def _run_realtime(self) -> None:
        assert self.bus is not None
        assert self.loop is not None  # made in _start
        loop = self.loop
        bus, node = self.bus, self.node
        n, k_done = node.n_cycles, -1
        while k_done < n - 1:
            # a pause during the sleep itself (host stall, SIGSTOP) wakes us in a later slot than the one we
            # slept for: go on from the slot the clock is in, counting the ones passed over
            tick = loop.catch_up(loop.wait())
            node.skip(k_done + 1, min(tick.k, n))  # missed slots first, supervised in their own (simulated) time
            self._drain() if k_done >= 0 else self._discard_backlog(RX_BUDGET_CYCLES * node.cycle_s)
            # a pause since the wake (catch-up, drain, a stall): the frame goes out for the slot the clock is
            # in now, never a slot late; its Fb_Slot names the slot (the scenario itself
            # starts with cycle 0, however long the first drain of frames queued before it took)
            k_wake, tick = min(tick.k, n), loop.catch_up(tick) if k_done >= 0 else tick
            k = min(tick.k, n)
            node.skip(k_wake, k)
            if k >= n:  # the scenario's end passed during the pause: its last slots are simulated, unsent
                self._records(k_done + 1, n)
                break
            node.misses = loop.misses
            self._cycle(k, self._now())
            self._records(k_done + 1, k)  # after the frames: the skipped slots' rows do not delay them
            k_done = k
            self.last["late"] = tick.lateness_s * 1e6
            self.last["compute"] = loop.mark_done() * 1e6
            node.timing.note(self.last["late"], self.last["compute"], self.last["rt"])
            if k_done == n - 1:
                break
            next_deadline = loop.deadline(tick.k + 1) - self.s.rx_margin_s
            while (remaining := next_deadline - time.monotonic()) > 0:
                msg = bus.recv(remaining)
                if msg is not None:
                    self._handle(msg, self._now())
        # the controlled end: the VCU disables the drive in the request's next slot (the controller: stand-by)
        loop.clock.sleep_until(loop.deadline(node.end_slot()))
        self.send_frames(node.end_frames())

    def _drain(self) -> None:
        """The end of the last cycle; bounded in frames and time, so a flood can't hold back the tick (and its
        safe-state check)."""
        if self._receive(RX_BUDGET_CYCLES * self.node.cycle_s, MAX_RX_PER_CYCLE,
                         lambda msg: self._handle(msg, self._now())):
            self.drain_capped += 1

    def _receive(self, budget_s: float, limit: int, handle: Callable[[can.Message], None]) -> bool:
        """Hand queued frames to ``handle`` for at most ``budget_s`` and ``limit`` frames; True if a bound
        stopped it with frames possibly still queued."""
        assert self.bus is not None
        until = time.monotonic() + budget_s
        for _ in range(limit):
            if time.monotonic() > until:
                return True
            if (msg := self.bus.recv(0.0)) is None:
                return False
            handle(msg)
        return True

    def _run_lockstep(self) -> None:
        assert self.bus is not None
        node = self.node
        for k in range(node.n_cycles):
            t = k * node.cycle_s
            self._cycle(k, t)
            await_done(self.bus, k, lambda msg: self._handle(msg, t), self.s.lockstep_timeout_s)  # noqa: B023
        # the controlled end, then one more step so the controller handles it (stand-by) before the plant exits
        k, t = node.end_slot(), node.end_slot() * node.cycle_s
        self.send_frames(node.end_frames())
        self.bus.send(handshake_frame(STEP_ID, k))
        await_done(self.bus, k, lambda msg: self._handle(msg, t), self.s.lockstep_timeout_s)

    def _start(self) -> None:
        self._open(self.codec.tx_ids("PLANT", "VCU") | {STEP_ID}, PLANT_SIGNALS, blueprint=True)
        sc = self.scenario
        self.say(f"bus {self.s.bus}, scenario {sc.name} ({sc.duration_s:g} s, load {sc.load}), "
                 f"{'lock-step' if self.s.lockstep else 'real time'}")
        # start the scenario clock only once the controller is on the bus: its MCU_Status (real time), its
        # answer to the handshake's hello (lock-step); --wait-peer 0 in real time: at once, with or without it
        if self.s.lockstep:
            self._wait_for_peer(lambda m: handshake_cycle(m, DONE_ID) == HELLO, handshake_frame(STEP_ID, HELLO),
                                self.s.wait_peer_s)
        elif self.s.wait_peer_s > 0:
            id_status = self.codec.frame_id("MCU_Status")
            self._wait_for_peer(lambda m: m.arbitration_id == id_status, None, self.s.wait_peer_s)
        self._apply_rt()
        if not self.s.lockstep:  # its statistics' buffers (24 MB, locked) are touched now, not before cycle 0
            self.loop = DeadlineLoop(self.node.cycle_s, MonotonicClock())
        self._discard_backlog(BACKLOG_DISCARD_S)
        self.t_start = time.monotonic()
        if self.s.started_file is not None:
            self.s.started_file.write_text(f"{time.time():.6f}\n")

    def _discard_backlog(self, budget_s: float) -> None:
        """Frames queued before cycle 0 (the controller's cyclic commands while the real-time set-up, mlockall
        above all, took its ~0.1 s) answer no feedback of this run: logged and counted, never acted on. Left
        in the socket, the bounded per-cycle drain would take them for commands, one budget per cycle, and the
        fresh ones behind them would miss the command timeout (SAFE at t = 5-6 ms). Done before the scenario
        clock starts (the bulk, up to ``budget_s``) and again in cycle 0 within the per-cycle receive budget,
        so cycle 0's feedback goes out on time: the controller's clock takes the plant's cycle 0 from it."""
        self._receive(budget_s, BACKLOG_DISCARD_FRAMES, self._discard)

    def _discard(self, msg: can.Message) -> None:
        self.pre_start_frames += 1
        self.rx_frames += 1
        self.log_rx(msg)

    # ------------------------------------------------------------------------------------------ outputs
    def node_stats(self) -> dict[str, Any]:
        loop = self.loop
        return {"scenario": self.scenario.name, **self.node.stats(),
                "loop_lateness_us": loop.lateness.to_dict() if loop else None,
                "compute_us": loop.compute.to_dict() if loop else None,
                "compute_cpu_us": loop.compute_cpu.to_dict() if loop else None,
                "round_trip_us": self.round_trip.to_dict(),
                "round_trip_handled_us": self.round_trip_handled.to_dict(),
                "frame_age_us": self.frame_age.to_dict(), "deadline_misses": loop.misses if loop else 0,
                "rx_frames": self.rx_frames, "pre_start_frames_discarded": self.pre_start_frames,
                "drain_capped_cycles": self.drain_capped,
                "own_id_frames_from_bus": getattr(self.bus, "own_id_foreign", 0),
                "malformed_frames_from_bus": getattr(self.bus, "malformed", 0),
                "kernel_dropped_frames": self.kernel_drops}

    def summary(self, result: str) -> str:
        rt = self.round_trip.to_dict()
        lat = self.loop.lateness.to_dict() if self.loop else None
        return (f"{result} after {self.node.k} cycles; stale-command cycles {self.node.stale_cycles}; "
                f"round trip p50/p99 {rt['p50']:.0f}/{rt['p99']:.0f} us"
                + (f"; lateness p99 {lat['p99']:.0f} us" if lat else ""))
