"""PI speed controller with conditional-integration anti-windup."""

from __future__ import annotations

from numba import njit

from hil.control.base import (RAD_S_PER_RPM, ControlOutput, NominalModel, clamp,
                              integrate_unless_winding_up)


@njit(cache=True)
def pi_law(kp: float, ki: float, ts: float, i_max: float, integ: float, speed_ref_rpm: float,
           speed_rpm: float) -> tuple[float, float]:
    """One PI step: (iq* [A], the integrator's next value [A])."""
    e = (speed_ref_rpm - speed_rpm) * RAD_S_PER_RPM
    unsat = kp * e + integ
    return clamp(unsat, i_max), integrate_unless_winding_up(integ, ki * ts * e, unsat, i_max)


class PiController:
    """iq* = kp*e + ki*int(e), e = w* - w [rad/s]; |iq*| <= I_max."""

    name = "pi"

    def __init__(self, model: NominalModel, kp: float, ki: float) -> None:
        self.model = model
        self.kp = float(kp)
        self.ki = float(ki)
        self.integ = 0.0  # A
        pi_law(self.kp, self.ki, model.ts_s, model.i_max_a, 0.0, 0.0, 0.0)  # load it now, not in cycle 0

    def reset(self, speed_rpm: float = 0.0) -> None:
        self.integ = 0.0

    def step(self, speed_ref_rpm: float, speed_rpm: float, iq_meas_a: float) -> ControlOutput:
        m = self.model
        iq_ref, self.integ = pi_law(self.kp, self.ki, m.ts_s, m.i_max_a, self.integ, float(speed_ref_rpm),
                                     float(speed_rpm))
        return ControlOutput(iq_ref, 0.0, 0.0, 0.0)
