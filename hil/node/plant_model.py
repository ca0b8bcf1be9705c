"""The plant side's model, below the protocol: scenario inputs, the latched command, the inverter's
state and the per-cycle record. :class:`hil.node.plant.PlantNode` (the protocol node every transport drives)
owns one and decides what gets latched; one model of time serves every transport:

    cycle k:  sample sensors at t_k -> INV_Feedback (and the 10 ms frames when due)
              advance the physics over [t_k, t_k+1) with the command latched in cycle k-1
              latch the command that answers feedback k (it is applied in cycle k+1)
"""

from __future__ import annotations

from typing import Any

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from hil.config import SENSOR_FAULTS, PlantConfig, Scenario
from hil.plant.state import ENERGY_SERIES
from hil.plant.system import RPM_PER_RAD_S, X_ID, X_IQ, X_TE, X_TL, X_VLIM, X_W, Plant
from hil.scenario import Schedule

ENERGY_EVERY = 100  # cycles between two samples of the energy series (100 ms: an 1800 s cycle is 18 001 rows)
RECORD_FIELDS = ("t", "speed", "speed_ref", "iq", "id", "iq_ref", "id_ref", "torque", "load_torque",
                 "d_true", "vehicle_speed", "grade", "inv_state", "voltage_limited")


class InverterState(IntEnum):
    INIT = 0
    RUN = 1
    SAFE = 2
    FAULT = 3


@dataclass
class SensorFaults:
    """State of the plant-side speed-sensor faults (scenario events ``speed-*``)."""

    speed_stuck: bool = False
    stuck_value_rpm: float = 0.0
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))


class PlantModel:
    """Plant + scenario schedule + latched command + record; no sockets, no clock, no frames."""

    def __init__(self, cfg: PlantConfig, scenario: Scenario, record_store: Any = None) -> None:
        self.cfg = cfg
        self.scenario = scenario
        self.plant = Plant(cfg, scenario.load, scenario.load_params, scenario.dc_source)
        self.schedule = Schedule.build(scenario, 1.0 / cfg.simulation.cycle_hz, cfg)
        self.iq_cmd = 0.0
        self.id_cmd = 0.0
        self.enabled = True
        self.state = InverterState.RUN
        self.sensor = SensorFaults()
        self.sensor_faults = tuple(e for e in scenario.faults if e.kind in SENSOR_FAULTS)
        n = self.schedule.n_cycles
        # one row per cycle (written in one assignment); ``record`` holds column views of it. A
        # ``record_store(fields)`` (the daemons: hil.record.spool.RowSpool) keeps it instead: bounded memory
        self._spool = record_store(RECORD_FIELDS) if record_store is not None else None
        self._rows = np.zeros((0 if self._spool is not None else n, len(RECORD_FIELDS)))
        self.record = self._spool.record if self._spool is not None else {
            name: self._rows[:, i] for i, name in enumerate(RECORD_FIELDS)}
        self.k = 0
        self.last_row: tuple[float, ...] = ()  # the row of cycle k - 1, in the order of RECORD_FIELDS
        # the energy ledger's start (hil.analysis.energy) and its series: the kernel's integrals every
        # ENERGY_EVERY cycles and at the end
        self.x0 = self.plant.x.copy()
        self.soc_start = self.plant.soc
        self._energy_slots = np.array(list(ENERGY_SERIES.values()))
        self._energy_rows = np.zeros((n // ENERGY_EVERY + 2, len(ENERGY_SERIES) + 1))
        self._n_energy = 0

    @property
    def n_cycles(self) -> int:
        return self.schedule.n_cycles

    # --------------------------------------------------------------- frames out
    def feedback(self) -> dict[str, float]:
        """INV_Feedback payload: the sensors at t_k (with the scenario's sensor faults)."""
        x = self.plant
        speed = x.speed_rpm
        if self.sensor_faults:
            speed = self._faulty_speed(speed)
        return {"Fb_Speed": speed, "Fb_Iq": x.i_q, "Fb_Id": x.i_d}

    def _faulty_speed(self, speed: float) -> float:
        t = self.k * self.schedule.cycle_s
        s = self.sensor
        for e in self.sensor_faults:
            active = e.t <= t < e.t + e.duration_s
            if e.kind == "speed-stuck":
                if active and not s.speed_stuck:
                    s.stuck_value_rpm = speed
                s.speed_stuck = active
            elif active and e.kind == "speed-offset":
                speed += e.value or 0.0
            elif active and e.kind == "speed-noise":
                speed += float(s.rng.normal(0.0, e.value or 0.0))
        return s.stuck_value_rpm if s.speed_stuck else speed

    def speed_request(self, k: int) -> dict[str, float]:
        """VCU_SpeedRequest payload of cycle k (rest-of-bus VCU)."""
        return {"SpeedReq_Speed": self.schedule.speed_ref_rpm[k], "SpeedReq_Enable": 1}

    # --------------------------------------------------------------- command in
    def latch(self, iq_ref: float, id_ref: float, enable: bool = True) -> None:
        """Latch the command that will be applied over the next cycle."""
        self.iq_cmd = iq_ref
        self.id_cmd = id_ref
        self.enabled = enable

    def enter_safe_state(self) -> None:
        """No valid command: torque to zero (gate block), flagged in INV_Status."""
        self.state = InverterState.SAFE
        self.iq_cmd = 0.0
        self.id_cmd = 0.0
        self.enabled = False

    def resume(self) -> None:
        self.state = InverterState.RUN

    # --------------------------------------------------------------- physics
    def advance(self, k: int) -> None:
        """Record the state at t_k, then advance the physics over cycle k."""
        sched = self.schedule
        event = sched.param_events.get(k)
        if event is not None:
            self.plant.set_params(inertia_kgm2=event.inertia_kgm2, rs_ohm=event.rs_ohm,
                                  flux_wb=event.flux_wb, vdc_v=event.vdc_v)
        p = self.plant
        x = p.x
        enabled = self.enabled and self.state == InverterState.RUN
        speed, iq, i_d = x[X_W] * RPM_PER_RAD_S, x[X_IQ], x[X_ID]
        p.step_cycle(self.iq_cmd, self.id_cmd, enabled, sched.load_torque_nm[k], sched.grade_pct[k])
        load = x[X_TL]
        # the order of RECORD_FIELDS
        row = (sched.t[k], speed, sched.speed_ref_rpm[k], iq, i_d,
               self.iq_cmd if enabled else 0.0, self.id_cmd if enabled else 0.0,
               x[X_TE], load, load + p.friction * x[X_W], p.vehicle_speed_kmh, sched.grade_pct[k],
               float(self.state), x[X_VLIM])
        if self._spool is None:
            self._rows[k] = row
        else:
            self._spool.put(k, row)
        self.last_row = row  # row k as recorded (a driver logs it without reading the record back)
        self.k = k + 1
        if self.k % ENERGY_EVERY == 0 or self.k == self.n_cycles:
            self._sample_energy()

    def _sample_energy(self) -> None:
        row = self._energy_rows[self._n_energy]
        row[0] = self.k * self.schedule.cycle_s
        row[1:] = self.plant.x[self._energy_slots]
        self._n_energy += 1

    def energy_series(self) -> dict[str, np.ndarray]:
        """The kernel's energy integrals [J] (and vdc, i_bat, q_bat) at the end of every ENERGY_EVERY-th
        cycle and of the last one, with their time ``t`` [s] (a row at t = 0 holds the start)."""
        rows = np.vstack([np.concatenate(([0.0], self.x0[self._energy_slots])),
                          self._energy_rows[: self._n_energy]])
        return {"t": rows[:, 0].copy(), **{name: rows[:, i + 1].copy() for i, name in enumerate(ENERGY_SERIES)}}

    def trimmed_record(self) -> dict[str, np.ndarray]:
        """The record up to the last advanced cycle (a run can stop early)."""
        if self._spool is not None:
            return self._spool.trimmed(self.k)
        return {name: arr[: self.k].copy() for name, arr in self.record.items()}
