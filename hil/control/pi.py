"""PI speed controller with conditional-integration anti-windup."""

from __future__ import annotations

from typing import TYPE_CHECKING

from numba import njit
from pydantic import Field

from hil.control.base import (RAD_S_PER_RPM, ControlOutput, NominalModel, clamp,
                              integrate_unless_winding_up)
from hil.control.registry import ControllerSpec, Gains, register

if TYPE_CHECKING:
    from hil.analysis.linear import DiscreteSS


@njit(cache=True)
def pi_law(kp: float, ki: float, ts: float, lo: float, hi: float, integ: float, speed_ref_rpm: float,
           speed_rpm: float) -> tuple[float, float]:
    """One PI step with iq* limited to [lo, hi] (the envelope at the measured speed): (iq* [A], the
    integrator's next value [A])."""
    e = (speed_ref_rpm - speed_rpm) * RAD_S_PER_RPM
    unsat = kp * e + integ
    return clamp(unsat, lo, hi), integrate_unless_winding_up(integ, ki * ts * e, unsat, lo, hi)


class PiController:
    """iq* = kp*e + ki*int(e), e = w* - w [rad/s]; iq* inside the envelope (NominalModel.iq_limits)."""

    name = "pi"

    def __init__(self, model: NominalModel, kp: float, ki: float) -> None:
        self.model = model
        self.kp = float(kp)
        self.ki = float(ki)
        self.integ = 0.0  # A
        pi_law(self.kp, self.ki, model.ts_s, -model.i_max_a, model.i_max_a, 0.0, 0.0, 0.0)  # load it now

    def reset(self, speed_rpm: float = 0.0) -> None:
        self.integ = 0.0

    def step(self, speed_ref_rpm: float, speed_rpm: float, iq_meas_a: float) -> ControlOutput:
        m = self.model
        lo, hi = m.iq_limits(speed_rpm)
        iq_ref, self.integ = pi_law(self.kp, self.ki, m.ts_s, lo, hi, self.integ, float(speed_ref_rpm),
                                     float(speed_rpm))
        return ControlOutput(iq_ref, 0.0, 0.0, 0.0)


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
