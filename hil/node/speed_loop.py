"""The controller side's speed loop below the protocol: the speed request it holds, the controller, its
state and the per-step record. :class:`hil.node.ctrl.CtrlNode` (the protocol node every transport drives)
owns one.

``on_feedback`` runs the speed loop once per valid INV_Feedback and returns the command's payload (without
``CurrentCmd_FbEcho``: the protocol node owns that field). With no valid feedback the protocol node calls
``on_feedback_lost`` (FAULT, zero current); the next valid feedback resets the controller from the measured
speed (a bumpless restart).
"""

from __future__ import annotations

from typing import Any

from enum import IntEnum

import numpy as np

from hil.control.base import SpeedController, follow_vdc

CTRL_RECORD_FIELDS = ("k", "speed_ref", "speed_meas", "iq_ref", "d_hat", "sliding", "ctrl_state")


class ControllerState(IntEnum):
    INIT = 0
    RUN = 1
    FAULT = 2
    STANDBY = 3  #: the VCU disabled the drive (a controlled end of scenario): safe command, no supervision


class SpeedLoop:
    def __init__(self, controller: SpeedController, *, capacity: int = 3_600_000, record_store: Any = None) -> None:
        self.controller = controller
        self.speed_ref_rpm = 0.0
        self.enabled = False
        self.state = ControllerState.INIT
        self.last_d_hat = 0.0
        self.last_sliding = 0.0
        self.capacity = capacity
        self.record = {name: np.zeros(min(capacity, 4096)) for name in CTRL_RECORD_FIELDS}
        # ``record_store(fields)`` (the daemons: hil.record.spool.RowSpool): bounded memory instead
        self._spool = record_store(CTRL_RECORD_FIELDS) if record_store is not None else None
        self.n = 0

    def on_speed_request(self, values: dict[str, float]) -> None:
        self.speed_ref_rpm = values["SpeedReq_Speed"]
        self.enabled = bool(values.get("SpeedReq_Enable", 1))

    def on_status(self, values: dict[str, float]) -> None:
        """INV_Status: the measured DC-link voltage; the controller's envelope follows it (it sags under load
        on a battery)."""
        follow_vdc(self.controller, values["InvSt_Vdc"])

    def on_feedback(self, values: dict[str, float], k: int) -> dict[str, float]:
        """One speed-loop step on feedback cycle k; returns the current command payload."""
        speed = values["Fb_Speed"]
        if self.state != ControllerState.RUN:
            self.controller.reset(speed)
            self.state = ControllerState.RUN
        out = self.controller.step(self.speed_ref_rpm, speed, values["Fb_Iq"])
        self.last_d_hat = out.d_hat_nm
        self.last_sliding = out.sliding
        self._record(k, speed, out.iq_ref_a, out.d_hat_nm, out.sliding)
        return {"CurrentCmd_IqRef": out.iq_ref_a, "CurrentCmd_IdRef": out.id_ref_a,
                "CurrentCmd_Enable": 1}

    def on_feedback_lost(self) -> dict[str, float]:
        """No valid feedback within the timeout: zero command and FAULT."""
        self.state = ControllerState.FAULT
        return {"CurrentCmd_IqRef": 0.0, "CurrentCmd_IdRef": 0.0, "CurrentCmd_Enable": 0}

    def _record(self, k: int, speed: float, iq_ref: float, d_hat: float, sliding: float) -> None:
        if self._spool is not None:
            if self.n < self.capacity:  # the order of CTRL_RECORD_FIELDS
                self._spool.put(self.n, (k, self.speed_ref_rpm, speed, iq_ref, d_hat, sliding, float(self.state)))
                self.n += 1
            return
        if self.n >= len(self.record["k"]):
            if self.n >= self.capacity:
                return
            new = min(self.capacity, 2 * len(self.record["k"]))
            for name, arr in self.record.items():
                grown = np.zeros(new)
                grown[: len(arr)] = arr
                self.record[name] = grown
        r = self.record
        i = self.n
        r["k"][i] = k
        r["speed_ref"][i] = self.speed_ref_rpm
        r["speed_meas"][i] = speed
        r["iq_ref"][i] = iq_ref
        r["d_hat"][i] = d_hat
        r["sliding"][i] = sliding
        r["ctrl_state"][i] = float(self.state)
        self.n = i + 1

    def trimmed_record(self) -> dict[str, np.ndarray]:
        if self._spool is not None:
            return self._spool.trimmed(self.n)
        return {name: arr[: self.n].copy() for name, arr in self.record.items()}
