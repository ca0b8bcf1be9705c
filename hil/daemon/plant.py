"""`hil-plant`: the plant node on a CAN bus (the inverter and its world, plus the rest-of-bus VCU).

One absolute-deadline loop at the CAN cycle (1 ms) sends every due frame itself — INV_Feedback every cycle,
VCU_SpeedRequest, INV_Status, INV_Timing and SIM_GroundTruth every 10 ms, INV_Diag every 100 ms — advances
the physics with the latched command, and between deadlines receives MCU_CurrentCmd frames. Missed slots are
skipped and counted (their physics still runs, no frames are sent for them).

Safe state: with no valid command for ``cmd_timeout_s`` the inverter blocks its gates (torque to zero) and
flags it (INV_Status state SAFE, fault bit 0); it resumes after ``resync_frames`` consecutive valid commands.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hil.canbus.bus import open_bus
from hil.canbus.codec import DEFAULT_DBC, Codec, RxTracker
from hil.canbus.e2e import MAX_DELTA_COUNTER, E2EState
from hil.realtime.clock import DeadlineLoop, MonotonicClock
from hil.config import PlantConfig, Scenario
from hil.daemon.common import (DaemonOutputs, EventLog, PeakHold, RtChoice, Say, Stop, Transmitter,
                               TxCounter, block_stop_signals, finish_outputs, install_stop_handlers,
                               open_outputs)
from hil.node.faults import TxFaults
from hil.errors import BusError, PeerLostError
from hil.node.plant import InverterState, PlantNode
from hil.realtime.stats import LatencyStats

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

#: a command must answer the latest feedback or the one before (its FbEcho), else it is not acted on
MAX_COMMAND_AGE_CYCLES = 1

FAULT_CMD_TIMEOUT = 1 << 0
FAULT_CMD_E2E = 1 << 1
FAULT_VOLTAGE_LIMIT = 1 << 3
FAULT_UNKNOWN_FRAMES = 1 << 5


@dataclass
class PlantSettings:
    bus: str
    lockstep: bool = False
    cmd_timeout_s: float = 0.005
    resync_frames: int = 3
    wait_peer_s: float = 15.0
    lockstep_timeout_s: float = 5.0
    rx_margin_s: float = 0.0004
    dbc: str | None = None
    started_file: Path | None = None  # touched when the scenario clock starts (for drills)
    rt: RtChoice = field(default_factory=RtChoice)
    outputs: DaemonOutputs = field(default_factory=DaemonOutputs)


class PlantDaemon:
    def __init__(self, cfg: PlantConfig, scenario: Scenario, settings: PlantSettings, say: Say) -> None:
        self.cfg = cfg
        self.scenario = scenario
        self.s = settings
        self.say = say
        self.codec = Codec(settings.dbc or DEFAULT_DBC)
        self.node = PlantNode(cfg, scenario)
        PlantNode(cfg, scenario).advance(0)  # load the numba kernel now (~0.2 s), not in the first cycle
        self.tracker = RxTracker(self.codec, ["MCU_CurrentCmd"],
                                 timeouts={"MCU_CurrentCmd": settings.cmd_timeout_s},
                                 max_delta_counter=MAX_DELTA_COUNTER)
        c = self.codec
        self.faults = TxFaults(scenario.faults, "plant")
        self.txr: Transmitter | None = None
        self.tx_ids = c.tx_ids("PLANT", "VCU")
        self.id_status = c.frame_id("MCU_Status")
        self.tx = TxCounter(self.codec.profile)
        self.round_trip = LatencyStats()
        self.round_trip_handled = LatencyStats()
        self.frame_age = LatencyStats()
        self.fb_sent_at = [math.nan] * 16
        self.fb_counter = 0
        self.fresh = False  # a valid command answering the latest feedback arrived
        self.stale_cycles = 0
        self.resync_count = 0
        self.safe_entries: list[float] = []
        self.skips: list[tuple[float, int]] = []  # (scenario time, slots) of each skip, for drills
        self.safe_after_last_valid: list[float] = []  # wall seconds from the last valid command to SAFE
        self.resumes: list[float] = []
        self.cmd_e2e_errors = 0
        self.stale_commands = 0
        self.last_valid_cmd = math.inf  # set when the scenario clock starts
        self.rx_frames = 0
        self.event = EventLog(say)
        self.bus: can.BusABC | None = None
        self.log: Any = None
        self.rec: Any = None
        self.loop: DeadlineLoop | None = None
        self.rt_report: Any = None
        self.t_start = 0.0
        self.window_rt_max = 0.0
        self.rt_last = 0.0
        self.age_last = 0.0
        self.late_last = 0.0
        self.compute_last = 0.0
        self.timing_peaks = PeakHold(4)  # lateness, compute, round trip, frame age

    # ------------------------------------------------------------------------------------------ set-up
    def _open(self) -> None:
        out = self.s.outputs
        self.bus = open_bus(self.s.bus, own_tx_ids=self.tx_ids, fd=self.codec.profile.is_fd)
        self.rec, self.log = open_outputs(out, PLANT_SIGNALS, blueprint=True)
        self.event.rec = self.rec
        self.txr = Transmitter(self.bus, self.codec, (
            "INV_Feedback", "VCU_SpeedRequest", "INV_Status", "INV_Timing", "SIM_GroundTruth", "INV_Diag"),
            self.faults, self.tx, self.log)

    def _wait_for_controller(self) -> None:
        """Start the scenario clock only once the controller is on the bus (its MCU_Status)."""
        assert self.bus is not None
        deadline = time.monotonic() + self.s.wait_peer_s
        while time.monotonic() < deadline:
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                self._log_rx(msg)
                if msg.arbitration_id == self.id_status:
                    return
        raise PeerLostError(f"no controller on --bus {self.s.bus!r} within {self.s.wait_peer_s:g} s "
                            "(is hil-ctrl running on the same bus?)")

    def _log_rx(self, msg: can.Message) -> None:
        self.rx_frames += 1
        if self.log is not None:
            self.log.write(msg)

    # ------------------------------------------------------------------------------------------ frames
    def _handle(self, msg: can.Message, t_sim: float) -> None:
        self._log_rx(msg)
        now = time.monotonic()
        decoded, state = self.tracker.on_frame(msg, now)
        if decoded is None:
            return
        if decoded.name == "MCU_CurrentCmd":
            if state is not E2EState.OK:
                self.cmd_e2e_errors += 1
                self.resync_count = 0
                return
            v = decoded.values
            echo = int(v["CurrentCmd_FbEcho"])
            if (self.fb_counter - echo) % 16 > MAX_COMMAND_AGE_CYCLES:
                # E2E-valid but answering old feedback (delayed, or a FAULT-mode zero command): not
                # acted on and no proof of a live controller
                self.stale_commands += 1
                self.resync_count = 0
                return
            self.last_valid_cmd = now
            sent = self.fb_sent_at[echo]
            if echo == self.fb_counter and not math.isnan(sent):
                # round trip = feedback sent -> command received: the receive time is the interface's
                # receive stamp (kernel time on socketcan and udp_multicast), so the plant's own wait before
                # it looks at the socket is not counted; that wait is in round_trip_handled
                handled = time.time()
                received = msg.timestamp if msg.timestamp and msg.timestamp <= handled else handled
                self.rt_last = (received - sent) * 1e6
                self.round_trip.add(self.rt_last)
                self.round_trip_handled.add((handled - sent) * 1e6)
                self.fresh = True
            if msg.timestamp:
                self.age_last = max(0.0, (time.time() - msg.timestamp) * 1e6)
                self.frame_age.add(self.age_last)
            node = self.node
            if node.state == InverterState.SAFE:
                self.resync_count += 1
                if self.resync_count >= self.s.resync_frames:
                    node.resume()
                    self.resumes.append(t_sim)
                    self.event(t_sim, f"inverter RUN again after {self.resync_count} valid commands")
                else:
                    return
            node.latch(float(v["CurrentCmd_IqRef"]), float(v["CurrentCmd_IdRef"]),
                       bool(v["CurrentCmd_Enable"]))

    def _faults(self) -> int:
        bits = 0
        if self.node.state == InverterState.SAFE:
            bits |= FAULT_CMD_TIMEOUT
        if self.cmd_e2e_errors:
            bits |= FAULT_CMD_E2E
        if self.node.plant.voltage_limited > 0:
            bits |= FAULT_VOLTAGE_LIMIT
        if self.tracker.unknown_frames:
            bits |= FAULT_UNKNOWN_FRAMES
        return bits

    def _send_cycle_frames(self, k: int) -> None:
        node, txr = self.node, self.txr
        assert txr is not None
        t_sim = k * node.schedule.cycle_s
        for text in self.faults.newly_active(t_sim):
            self.event(t_sim, text)
        txr.flush_delayed()
        req = node.speed_request(k)
        if req is not None:
            txr.send("VCU_SpeedRequest", req, t_sim)
        self.fresh = False
        msg, self.fb_counter = txr.send("INV_Feedback", node.feedback(), t_sim)
        self.fb_sent_at[self.fb_counter] = msg.timestamp if msg is not None and msg.timestamp else math.nan
        if k % 10 == 5:
            p = node.plant
            txr.send("INV_Status", {
                "InvSt_Vdc": p.vdc_v, "InvSt_State": int(node.state),
                "InvSt_Faults": self._faults(), "InvSt_Torque": p.torque_nm}, t_sim)
            txr.send("SIM_GroundTruth", {
                "GT_LoadTorque": p.load_nm, "GT_VehicleSpeed": max(0.0, p.vehicle_speed_kmh),
                "GT_Grade": node.schedule.grade_pct[k]}, t_sim)
            loop = self.loop
            late = loop.lateness.window_max_and_reset() if loop else 0.0
            comp = loop.compute.window_max_and_reset() if loop else 0.0
            txr.send("INV_Timing", {
                "InvTm_LatenessUs": late, "InvTm_ComputeUs": comp, "InvTm_FrameAgeUs": self.window_rt_max,
                "InvTm_Misses": (loop.misses if loop else 0) % 256}, t_sim)
            self.window_rt_max = 0.0
        if k % 100 == 50:
            txr.send("INV_Diag", {
                "InvDg_E2EErrors": self.cmd_e2e_errors, "InvDg_Timeouts": len(self.safe_entries),
                "InvDg_UnknownFrames": self.tracker.unknown_frames,
                "InvDg_Uptime": int(time.monotonic() - self.t_start)}, t_sim)

    def _supervise(self, k: int, t_sim: float) -> None:
        """Before cycle k: count a stale command; enter the safe state on a command timeout."""
        node = self.node
        now = time.monotonic()
        if k == 0:  # the timeout runs from the first cycle on
            self.last_valid_cmd = now
        if k > 0 and not self.fresh and node.state == InverterState.RUN:
            self.stale_cycles += 1
        if node.state == InverterState.RUN and now - self.last_valid_cmd > self.s.cmd_timeout_s:
            node.enter_safe_state()
            self.resync_count = 0
            self.safe_entries.append(t_sim)
            self.safe_after_last_valid.append(now - self.last_valid_cmd)
            self.event(t_sim, f"no valid command for {self.s.cmd_timeout_s * 1e3:g} ms: SAFE "
                               "(gates blocked, torque 0)")

    def _record(self, k: int) -> None:
        node = self.node
        r = node.record
        if self.rec is not None:
            loop = self.loop
            m = self.timing_peaks.update((self.late_last, self.compute_last, self.rt_last, self.age_last))
            self.rec.log(r["t"][k], (
                r["speed"][k], r["speed_ref"][k], r["iq"][k], r["id"][k], r["iq_ref"][k], r["id_ref"][k],
                r["torque"][k], r["load_torque"][k], r["d_true"][k], r["vehicle_speed"][k], r["grade"][k],
                node.plant.vdc_v, float(node.state),
                m[0], m[1], m[2], m[3], float(loop.misses if loop else 0),
                float(self.tracker.status("MCU_CurrentCmd", time.monotonic())),
                float(self.cmd_e2e_errors)))

    # ------------------------------------------------------------------------------------------ loops
    def _run_realtime(self) -> None:
        assert self.bus is not None
        loop = self.loop = DeadlineLoop(self.node.schedule.cycle_s, MonotonicClock())
        bus, node = self.bus, self.node
        margin = self.s.rx_margin_s
        n = node.n_cycles
        k_done = -1
        while k_done < n - 1:
            # a pause during the sleep itself (host stall, SIGSTOP) wakes us in a later slot than the one we
            # slept for: go on from the slot the clock is in, counting the ones passed over
            tick = loop.catch_up(loop.wait())
            k = min(tick.k, n - 1)
            t_sim = k * node.schedule.cycle_s
            # frames that arrived in the last moments of the previous cycle
            while (msg := bus.recv(0.0)) is not None:
                self._handle(msg, t_sim)
            # slots missed while we were not running: physics advances, no frames, counted
            assert self.txr is not None
            fb_enc = self.txr.enc["INV_Feedback"]
            if k > k_done + 1 and len(self.skips) < 10_000:
                self.skips.append(((k_done + 1) * node.schedule.cycle_s, k - k_done - 1))
            for j in range(k_done + 1, k):
                node.advance(j)
                self._record(j)
                # the counter counts cycles: a receiver sees the gap (WRONG_SEQUENCE) and can tell k
                fb_enc.next_counter = (fb_enc.next_counter + 1) % 16
            self._supervise(k, t_sim)
            self._send_cycle_frames(k)
            node.advance(k)
            self._record(k)
            k_done = k
            self.late_last = tick.lateness_s * 1e6
            self.compute_last = loop.mark_done() * 1e6
            self.window_rt_max = max(self.window_rt_max, self.rt_last)
            if k_done == n - 1:
                break
            next_deadline = loop.deadline(tick.k + 1)
            while True:
                remaining = next_deadline - time.monotonic() - margin
                if remaining <= 0:
                    break
                msg = bus.recv(remaining)
                if msg is not None:
                    self._handle(msg, t_sim)

    def _run_lockstep(self) -> None:
        assert self.bus is not None
        bus, node = self.bus, self.node
        timeout = self.s.lockstep_timeout_s
        for k in range(node.n_cycles):
            t_sim = k * node.schedule.cycle_s
            self._send_cycle_frames(k)
            node.advance(k)
            self._record(k)
            deadline = time.monotonic() + timeout
            while not self.fresh:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise PeerLostError(f"lock-step: no command for cycle {k} within {timeout:g} s "
                                        "(controller gone?)")
                msg = bus.recv(remaining)
                if msg is not None:
                    self._handle(msg, t_sim)

    def run(self) -> int:
        install_stop_handlers()
        rt_opts = self.s.rt.options()
        result = "completed"
        try:
            self._open()
            self.say(f"bus {self.s.bus}, scenario {self.scenario.name} ({self.scenario.duration_s:g} s, "
                     f"load {self.scenario.load}), {'lock-step' if self.s.lockstep else 'real time'}")
            self._wait_for_controller()
            if rt_opts is not None and not self.s.lockstep:
                from hil.realtime.rt import apply_rt

                self.rt_report = apply_rt(rt_opts)
                self.say(self.rt_report.summary())
            self.t_start = time.monotonic()
            self.last_valid_cmd = self.t_start
            if self.s.started_file is not None:
                self.s.started_file.write_text(f"{time.time():.6f}\n")
            if self.s.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        except Stop as sig:
            result = f"stopped by {sig}"
        except PeerLostError:
            result = "peer lost"
            raise
        except BusError:
            result = "bus error"
            raise
        finally:
            block_stop_signals()
            self._finish(result)
        return 0

    # ------------------------------------------------------------------------------------------ outputs
    def stats(self, result: str) -> dict[str, Any]:
        wall = max(1e-9, time.monotonic() - self.t_start) if self.t_start else 0.0
        loop = self.loop
        return {
            "node": "plant", "result": result, "mode": "lockstep" if self.s.lockstep else "realtime",
            "bus": self.s.bus, "scenario": self.scenario.name, "cycles": self.node.k,
            "wall_s": wall,
            "rt": self.rt_report.summary() if self.rt_report is not None else "rt: not applied",
            "loop_lateness_us": loop.lateness.to_dict() if loop else None,
            "compute_us": loop.compute.to_dict() if loop else None,
            "round_trip_us": self.round_trip.to_dict(),
            "round_trip_handled_us": self.round_trip_handled.to_dict(),
            "frame_age_us": self.frame_age.to_dict(),
            "deadline_misses": loop.misses if loop else 0,
            "skipped_slots": [{"t": t, "n": n} for t, n in self.skips],
            "stale_command_cycles": self.stale_cycles, "stale_commands_rejected": self.stale_commands,
            **self.tx.stats(wall),
            "rx_frames": self.rx_frames, "faults_applied": dict(self.faults.applied),
            "e2e": self.tracker.checkers["MCU_CurrentCmd"].counts(),
            "unknown_frames": self.tracker.unknown_frames,
            "safe_state_entries_s": self.safe_entries, "resumes_s": self.resumes,
            "safe_after_last_valid_command_s": self.safe_after_last_valid,
            "events": self.event.stats(),
            "log_error": getattr(self.log, "error", None) and str(self.log.error),
        }

    def _finish(self, result: str) -> None:
        errors = finish_outputs(self.s.outputs, self.node.trimmed_record(), self.rec, self.log, self.bus,
                                self.rt_report, lambda: self.stats(result))
        if not self.t_start:  # never got going (bus or peer problem): the error line says it all
            return
        rt = self.round_trip.to_dict()
        lat = self.loop.lateness.to_dict() if self.loop else None
        self.say(f"{result} after {self.node.k} cycles; stale-command cycles {self.stale_cycles}; "
                 f"round trip p50/p99 {rt['p50']:.0f}/{rt['p99']:.0f} us"
                 + (f"; lateness p99 {lat['p99']:.0f} us" if lat else ""))
        for e in errors:
            self.say(f"error writing {e}")
