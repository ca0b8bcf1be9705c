"""The plant's protocol node (inverter + rest-of-bus VCU), pure: frames and time in, frames out.

Every transport drives it the same way (``hil sim`` in-process, ``hil-plant`` in lock-step and in real
time), in the style of opendbc's ``CANParser.update(nanos, frames)``::

    frames = node.tick(k, t)      # supervision at node time t, then the frames due in cycle k
    ...send frames...
    node.advance(k)               # physics over cycle k with the latched command, record row k
    node.on_frame(frame, t)       # every received frame, with its arrival time (the one receive path)

Reactions, all here: the E2E verdict of each MCU_CurrentCmd (:class:`hil.canbus.codec.RxTracker`); stale-echo
rejection (a command must answer the latest feedback or the one before, ``CurrentCmd_FbEcho``); the safe
state (gates blocked, torque 0) after ``cmd_timeout_s`` without a valid command, checked at each tick so it
is entered within the timeout plus one cycle; resume after ``resync_frames`` consecutive valid commands;
the status, timing and diagnostics payloads; the frame schedule from each message's ``GenMsgCycleTime``
plus a phase; transmit fault injection (:mod:`hil.node.faults`).

Time ``t`` is the node's clock in seconds from the scenario start: ``k * cycle`` in-process and in lock-step,
the monotonic clock since cycle 0's deadline in real time. Nothing here reads a clock.
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import Any

import can

from hil.canbus.codec import Codec, RxTracker
from hil.canbus.e2e import COUNTER_MODULO, MAX_DELTA_COUNTER, E2EState
from hil.config import PlantConfig, Scenario
from hil.node.faults import TxFaults
from hil.node.intrusion import IntrusionMonitor
from hil.node.plant_model import RECORD_FIELDS, InverterState, PlantModel, SensorFaults
from hil.node.tx import EventList, FrameSchedule, TxPath, WindowMax

__all__ = ["PlantNode", "CmdVerdict", "InverterState", "PlantModel", "RECORD_FIELDS", "SensorFaults",
           "PLANT_MESSAGES", "MAX_COMMAND_AGE_CYCLES"]

#: a command must answer the latest feedback or the one before (its FbEcho), else it is not acted on
MAX_COMMAND_AGE_CYCLES = 1

FAULT_CMD_TIMEOUT = 1 << 0
FAULT_CMD_E2E = 1 << 1
FAULT_VOLTAGE_LIMIT = 1 << 3
FAULT_UNKNOWN_FRAMES = 1 << 5
FAULT_INTRUSION = 1 << 6

#: the plant's cyclic messages and their phase in cycles, in send order within a cycle (the speed request
#: before the feedback: the controller takes the new reference into the step the feedback triggers; the
#: 10 ms frames half-way between two speed requests)
PLANT_MESSAGES = {"VCU_SpeedRequest": 0, "INV_Feedback": 0, "INV_Status": 5, "SIM_GroundTruth": 5,
                  "INV_Timing": 5, "INV_Diag": 50}


class CmdVerdict(IntEnum):
    """What :meth:`PlantNode.on_frame` made of a frame."""

    OTHER = 0  #: not a command (tracked only)
    REJECTED = 1  #: command failed its E2E check
    STALE = 2  #: E2E-valid command answering older feedback, or a second answer to one feedback: not acted on
    RESYNC = 3  #: valid command counted towards leaving SAFE, not latched
    LATCHED = 4  #: valid command latched (answering the previous feedback)
    FRESH = 5  #: valid command latched, answering the latest feedback


class PlantNode:
    """One plant: model + receive supervision + transmit path + schedule; no sockets, no clock."""

    def __init__(self, cfg: PlantConfig, scenario: Scenario, codec: Codec | None = None, *,
                 cmd_timeout_s: float = 0.005, resync_frames: int = 3, record_store: Any = None) -> None:
        self.model = PlantModel(cfg, scenario, record_store)  # record_store: see PlantModel
        self.codec = codec if codec is not None else Codec()
        self.cmd_timeout_s = cmd_timeout_s
        self.resync_frames = resync_frames
        self.cycle_s = self.model.schedule.cycle_s
        self.tracker = RxTracker(self.codec, ["MCU_CurrentCmd"], timeouts={"MCU_CurrentCmd": cmd_timeout_s},
                                 max_delta_counter=MAX_DELTA_COUNTER)
        self.id_cmd = self.codec.frame_id("MCU_CurrentCmd")
        self.faults = TxFaults(scenario.faults, "plant")
        self.tx = TxPath(self.codec, PLANT_MESSAGES, self.faults)
        self.frames = FrameSchedule(self.codec, PLANT_MESSAGES, self.cycle_s)
        self.timing = WindowMax(3)  # lateness, compute, round trip (fed by the driver, in µs)
        self.misses = 0  # deadline misses (fed by a real-time driver)
        self.k_now = 0  # the cycle of the last tick
        self.fb_counter = 0  # alive counter of the latest INV_Feedback (sent or swallowed)
        self.fb_serial = 0  # INV_Feedback frames so far (sent or swallowed): which feedback a command answers
        self.answer: tuple[int, tuple[float, float]] | None = None  # (feedback serial, values) of the latched one
        self.second_answers = 0
        self.fb_frame: can.Message | None = None  # the latest INV_Feedback frame (None: a fault kept it)
        self.fresh = False  # a valid command answering the latest feedback arrived since the last tick
        self.last_valid_cmd = math.inf
        self.t_supervised = -math.inf  # the latest node time the command timeout was checked at (tick or skip)
        self.resync_count = 0  # consecutive valid commands while SAFE
        self.stale_cycles = self.stale_commands = self.cmd_e2e_errors = 0
        self.safe_entries: list[float] = []
        self.safe_after_last_valid: list[float] = []  # node time (in real time: the wall clock's) of each entry
        self.safe_after_last_valid_sim: list[float] = []  # the same in simulated time: the entry's cycle
        self.resumes: list[float] = []
        self.skips: list[tuple[float, int]] = []  # (scenario time, slots) of each skip
        self.events = EventList()
        self.own_ids = {self.codec.frame_id(name): name for name in PLANT_MESSAGES}
        watched = ("MCU_CurrentCmd",)
        self.intrusion = IntrusionMonitor(periods_s={n: self.codec.cycle_time_s(n) for n in watched})

    # ------------------------------------------------------------------------------------------ facts
    @property
    def n_cycles(self) -> int:
        return self.model.n_cycles

    @property
    def state(self) -> InverterState:
        return self.model.state

    @property
    def k(self) -> int:
        """Cycles advanced so far."""
        return self.model.k

    def t_sim(self, k: int) -> float:
        return k * self.cycle_s

    def _event(self, t: float, text: str) -> None:
        self.events.add(t, text)

    # ------------------------------------------------------------------------------------------ receive
    def on_frame(self, msg: can.Message, t: float) -> CmdVerdict:
        """Every received frame goes through here (arrival time ``t``): E2E verdict, stale echo, resync,
        latch. This is the plant's one receive path. A second transmitter (a frame with one of the
        plant's own IDs from the bus, or two sequences on MCU_CurrentCmd: :mod:`hil.node.intrusion`) puts
        the plant in SAFE at once, and no command is acted on while the intrusion lasts. With the
        authenticated profile a frame without a valid MAC and a fresh freshness value is counted and dropped
        first (:mod:`hil.canbus.secoc`)."""
        if not self.tracker.authentic(msg):
            return CmdVerdict.REJECTED
        own = self.own_ids.get(msg.arbitration_id) if not msg.is_extended_id else None
        if own is not None:
            self._intrusion(self.intrusion.on_own_id(own, t, self.t_sim(self.k_now), bytes(msg.data), msg.timestamp), t)
            return CmdVerdict.REJECTED
        decoded, state = self.tracker.on_frame(msg, t)
        if decoded is None or decoded.name != "MCU_CurrentCmd":
            return CmdVerdict.OTHER
        finding = self.intrusion.on_checked(decoded.name, state, decoded.counter, bytes(msg.data), t,
                                            self.t_sim(self.k_now), msg.timestamp)
        self._intrusion(finding, t)
        if self.intrusion.active(t):
            self.resync_count = 0
            return CmdVerdict.REJECTED
        if state is not E2EState.OK:
            self.cmd_e2e_errors += 1
            self.resync_count = 0
            return CmdVerdict.REJECTED
        v = decoded.values
        echo = int(v["CurrentCmd_FbEcho"])
        if (self.fb_counter - echo) % COUNTER_MODULO > MAX_COMMAND_AGE_CYCLES or \
                t < self.t_supervised - self.cmd_timeout_s:
            # E2E-valid but answering old feedback (delayed, or a FAULT-mode zero command), or older than the
            # command timeout when handled (a backlog drained late: resuming on it would simulate a command
            # the timeout had refused): not acted on and no proof of a live controller
            self.stale_commands += 1
            self.resync_count = 0
            return CmdVerdict.STALE
        if self._second_answer(echo, v):
            self.second_answers += 1
            self.resync_count = 0
            self._intrusion(self.intrusion.on_second_answer(decoded.name, t, self.t_sim(self.k_now),
                                                            decoded.counter, bytes(msg.data), msg.timestamp), t)
            return CmdVerdict.STALE
        # a frame stamped before the newest valid one (a backlog drained late) never makes it older
        self.last_valid_cmd = t if self.last_valid_cmd == math.inf else max(self.last_valid_cmd, t)
        fresh = echo == self.fb_counter
        if fresh:
            self.fresh = True
        if v["CurrentCmd_Enable"]:  # this feedback's answer (also while SAFE: a resync counts the same way)
            self.answer = (self._answered_serial(echo), (float(v["CurrentCmd_IqRef"]), float(v["CurrentCmd_IdRef"])))
        model = self.model
        if model.state == InverterState.SAFE:
            if not v["CurrentCmd_Enable"]:  # a controller's safe command (FAULT, INIT, STANDBY) asks for no
                self.resync_count = 0  # drive: nothing to resume to; counted as alive, not as a resync
                return CmdVerdict.RESYNC
            self.resync_count += 1
            if self.resync_count < self.resync_frames:
                return CmdVerdict.RESYNC
            model.resume()
            t_sim = self.t_sim(self.k_now)
            self.resumes.append(t_sim)
            self._event(t_sim, f"inverter RUN again after {self.resync_count} valid commands")
        model.latch(float(v["CurrentCmd_IqRef"]), float(v["CurrentCmd_IdRef"]), bool(v["CurrentCmd_Enable"]))
        return CmdVerdict.FRESH if fresh else CmdVerdict.LATCHED

    def _answered_serial(self, echo: int) -> int:
        return self.fb_serial - (self.fb_counter - echo) % COUNTER_MODULO

    def _second_answer(self, echo: int, v: dict[str, Any]) -> bool:
        """An enabled command answering the feedback the latched one answered, with other currents. One
        controller answers each feedback once (one speed-loop step); its cyclic repeat carries the same
        values, its safe command disables the drive (always taken). So this is a second transmitter
        answering after the genuine one (its frame then has the next counter and passes E2E): an intrusion,
        and the frame is not acted on."""
        if not v["CurrentCmd_Enable"] or self.answer is None:
            return False
        serial, values = self.answer
        return serial == self._answered_serial(echo) and values != (float(v["CurrentCmd_IqRef"]),
                                                                   float(v["CurrentCmd_IdRef"]))

    # ------------------------------------------------------------------------------------------ cycle
    def tick(self, k: int, t: float) -> list[can.Message]:
        """Start cycle ``k`` at node time ``t``: supervise, then the frames due (released delayed ones first)."""
        self.k_now = k
        self._supervise(k, t)
        t_sim = self.t_sim(k)
        for text in self.faults.newly_active(t_sim):
            self._event(t_sim, text)
        out = self.tx.release(t_sim)
        self.fresh = False
        for name in self.frames.due(k):
            msg, counter = self.tx.frame(name, self._payload(name, k, t), t_sim)
            if name == "INV_Feedback":
                self.fb_counter, self.fb_frame = counter, msg
                self.fb_serial += 1
            if msg is not None:
                out.append(msg)
        return out

    def end_slot(self) -> int:
        """The cycle after the scenario's last one in which VCU_SpeedRequest is due: the end is announced then."""
        k = self.n_cycles
        while "VCU_SpeedRequest" not in self.frames.due(k):
            k += 1
        return k

    def end_frames(self) -> list[can.Message]:
        """The scenario is over (a controlled end): the VCU disables the drive with one VCU_SpeedRequest in its
        own slot (:meth:`end_slot`); a controller answers it with stand-by, not with a feedback FAULT."""
        values = {"SpeedReq_Speed": float(self.model.schedule.speed_ref_rpm[self.n_cycles - 1]),
                  "SpeedReq_Enable": 0}
        msg, _ = self.tx.frame("VCU_SpeedRequest", values, self.t_sim(self.end_slot()))
        return [msg] if msg is not None else []

    def advance(self, k: int) -> None:
        """Physics over cycle ``k`` with the latched command; record row ``k``."""
        self.model.advance(k)

    def skip(self, first: int, stop: int) -> None:
        """Slots ``first..stop-1`` missed (the driver was not running): physics advances, no frames; the
        alive counters count frames, so they stand still, and the next INV_Feedback names its own slot
        (``Fb_Slot``, k mod 16), however late it goes out. Time-true: each missed slot
        is supervised at its own node time, so a stall longer than the command timeout enters SAFE at
        timeout + 1 cycle of simulated time instead of simulating the stale command through the stall.
        (A driver calls this before it hands the frames that arrived meanwhile to :meth:`on_frame`.)"""
        if stop <= first:
            return
        if len(self.skips) < 10_000:
            self.skips.append((self.t_sim(first), stop - first))
        for j in range(first, stop):
            self.t_supervised = max(self.t_supervised, self.t_sim(j))
            if self._timed_out(self.t_sim(j)):
                self.k_now = j
                self._enter_safe(j, self.t_sim(j), f"no valid command for {self.cmd_timeout_s * 1e3:g} ms "
                                                   "(the plant was stalled)")
            self.model.advance(j)
        self.k_now = stop - 1  # the last cycle simulated: a frame handled next acts from the cycle after it

    def _supervise(self, k: int, t: float) -> None:
        """Before cycle k: count a stale command; enter the safe state on a command timeout."""
        model = self.model
        if k == 0:  # the timeout runs from the first cycle on
            self.last_valid_cmd = t
        self.t_supervised = max(self.t_supervised, t)
        if k > 0 and not self.fresh and model.state == InverterState.RUN:
            self.stale_cycles += 1
        if self._timed_out(t):
            self._enter_safe(k, t, f"no valid command for {self.cmd_timeout_s * 1e3:g} ms")

    def _timed_out(self, t: float) -> bool:
        return self.model.state == InverterState.RUN and t - self.last_valid_cmd > self.cmd_timeout_s

    def _enter_safe(self, k: int, t: float, why: str) -> None:
        self.model.enter_safe_state()
        self.resync_count = 0
        t_sim = self.t_sim(k)
        self.safe_entries.append(t_sim)
        self.safe_after_last_valid.append(t - self.last_valid_cmd)
        self.safe_after_last_valid_sim.append(t_sim - self.last_valid_cmd)
        self._event(t_sim, f"{why}: SAFE (gates blocked, torque 0)")

    def _intrusion(self, finding: str | None, t: float) -> None:
        """A new intrusion (``finding``): an event, and SAFE at once."""
        if finding is None:
            return
        self._event(self.t_sim(self.k_now), finding)
        if self.model.state == InverterState.RUN:
            self._enter_safe(self.k_now, t, "intrusion")

    # ------------------------------------------------------------------------------------------ payloads
    def fault_bits(self) -> int:
        """INV_Status fault bitfield (DBC comment of InvSt_Faults)."""
        bits = 0
        if self.model.state == InverterState.SAFE:
            bits |= FAULT_CMD_TIMEOUT
        if self.cmd_e2e_errors:
            bits |= FAULT_CMD_E2E
        if self.model.plant.voltage_limited > 0:
            bits |= FAULT_VOLTAGE_LIMIT
        if self.tracker.unknown_frames:
            bits |= FAULT_UNKNOWN_FRAMES
        if self.intrusion.findings:
            bits |= FAULT_INTRUSION
        return bits

    def _payload(self, name: str, k: int, t: float) -> dict[str, Any]:
        model, p = self.model, self.model.plant
        if name == "INV_Feedback":
            return {**model.feedback(), "Fb_Slot": k % COUNTER_MODULO}  # the slot, mod 16
        if name == "VCU_SpeedRequest":
            return model.speed_request(k)
        if name == "INV_Status":
            return {"InvSt_Vdc": p.vdc_v, "InvSt_State": int(model.state), "InvSt_Faults": self.fault_bits(),
                    "InvSt_Torque": p.torque_nm}
        if name == "SIM_GroundTruth":
            return {"GT_LoadTorque": p.load_nm, "GT_VehicleSpeed": max(0.0, p.vehicle_speed_kmh),
                    "GT_Grade": model.schedule.grade_pct[k]}
        if name == "INV_Timing":
            late, comp, rt = self.timing.take()
            return {"InvTm_LatenessUs": late, "InvTm_ComputeUs": comp, "InvTm_FrameAgeUs": rt,
                    "InvTm_Misses": self.misses % 256}
        if name == "INV_Diag":
            return {"InvDg_E2EErrors": self.cmd_e2e_errors, "InvDg_Timeouts": len(self.safe_entries),
                    "InvDg_UnknownFrames": self.tracker.unknown_frames, "InvDg_Uptime": int(max(0.0, t))}
        raise KeyError(name)

    # ------------------------------------------------------------------------------------------ results
    def trimmed_record(self) -> dict[str, Any]:
        return self.model.trimmed_record()

    def stats(self) -> dict[str, Any]:
        """The protocol's part of the plant's stats JSON (keys read by tests and tools)."""
        return {
            "cycles": self.model.k,
            "skipped_slots": [{"t": t, "n": n} for t, n in self.skips],
            "stale_command_cycles": self.stale_cycles, "stale_commands_rejected": self.stale_commands,
            "second_answers_rejected": self.second_answers,
            "faults_applied": dict(self.faults.applied),
            "e2e": self.tracker.checkers["MCU_CurrentCmd"].counts(),
            "unknown_frames": self.tracker.unknown_frames,
            "safe_state_entries_s": self.safe_entries, "resumes_s": self.resumes,
            "safe_after_last_valid_command_s": self.safe_after_last_valid,
            "safe_after_last_valid_command_sim_s": self.safe_after_last_valid_sim,
            "events": self.events.to_list(),
            **self.intrusion.stats(), **self.tracker.secoc_stats(),
        }

    def e2e_state(self, t: float) -> E2EState:
        return self.tracker.status("MCU_CurrentCmd", t)

