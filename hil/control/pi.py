"""PI speed controller with conditional-integration anti-windup."""

from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import Field

from hil.control.base import (RAD_S_PER_RPM, ControlOutput, NominalModel, clamp,
                              integrate_unless_winding_up)
from hil.control.registry import ControllerSpec, Gains, register

if TYPE_CHECKING:
    from hil.analysis.linear import DiscreteSS


class PiController:
    """iq* = kp*e + ki*int(e), e = w* - w [rad/s]; iq* inside the envelope (NominalModel.iq_limits)."""

    name = "pi"

    def __init__(self, model: NominalModel, kp: float, ki: float) -> None:
        self.model = model
        self.kp = kp
        self.ki = ki
        self.integ = 0.0  # A

    def reset(self, speed_rpm: float = 0.0) -> None:
        self.integ = 0.0

    def step(self, speed_ref_rpm: float, speed_rpm: float, iq_meas_a: float) -> ControlOutput:
        e = (speed_ref_rpm - speed_rpm) * RAD_S_PER_RPM
        lo, hi = self.model.iq_limits(speed_rpm)
        unsat = self.kp * e + self.integ
        self.integ = integrate_unless_winding_up(self.integ, self.ki * self.model.ts_s * e, unsat, lo, hi)
        return ControlOutput(clamp(unsat, lo, hi), 0.0, 0.0, 0.0)


# ------------------------------------------------------------------------------------ declaration
class PiGains(Gains):
    kp: float = Field(gt=0)  # A per rad/s
    ki: float = Field(ge=0)  # A per rad


def _linearise(g: PiGains, model: NominalModel, _sign_gain: float) -> DiscreteSS:
    from hil.analysis.linear import pi_ss

    return pi_ss(g.kp, g.ki, model.ts_s)


SPEC = register(ControllerSpec(
    name="pi", label="PI", color="tab:blue", gains=PiGains,
    build=lambda g, model: PiController(model, g.kp, g.ki), linearise=_linearise))
