"""Sliding-mode speed controllers on an integral sliding surface.

    e = w* - w,   s = e + c*int(e)
    iq* = (c*e + k1*s)/a0 + k3*sw(s/phi) [+ d_hat/a0]

``sw`` is ``sign`` (smc-sign, chatters) or ``sat`` (smc-sat, boundary layer). ``smc-smdo`` adds the
sliding-mode disturbance observer's compensation +d_hat/a0 (the paper's "-kd*d_hat" with kd = -1/a0).
The surface integral is frozen while iq* is saturated (anti-windup), so every variant shares the same
limit (the torque-speed envelope at the measured speed) and windup protection. Inside the boundary layer smc-sat is a PI with
kp = (c + k1)/a0 + k3/phi and ki = c*(k1/a0 + k3/phi).
"""

from __future__ import annotations

from hil.control.base import (RAD_S_PER_RPM, ControlOutput, NominalModel, clamp,
                              integrate_unless_winding_up)
from hil.control.smdo import SlidingModeDisturbanceObserver, sat


def sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


class SmcController:
    """SMC with sign or sat switching and an optional SMDO."""

    def __init__(self, model: NominalModel, c: float, k1: float, k3: float, phi: float, *,
                 switching: str = "sat", observer: SlidingModeDisturbanceObserver | None = None) -> None:
        if switching not in ("sign", "sat"):
            raise ValueError(f"switching must be 'sign' or 'sat', not {switching!r}")
        self.model = model
        self.c = c
        self.k1 = k1
        self.k3 = k3
        self.phi = phi
        self.switching = switching
        self.observer = observer
        self.name = "smc-smdo" if observer is not None else f"smc-{switching}"
        self.sigma = 0.0  # int(e) [rad]

    def reset(self, speed_rpm: float = 0.0) -> None:
        self.sigma = 0.0
        if self.observer is not None:
            self.observer.reset(speed_rpm * RAD_S_PER_RPM)

    def step(self, speed_ref_rpm: float, speed_rpm: float, iq_meas_a: float) -> ControlOutput:
        m = self.model
        w = speed_rpm * RAD_S_PER_RPM
        e = speed_ref_rpm * RAD_S_PER_RPM - w
        s = e + self.c * self.sigma
        sw = sign(s) if self.switching == "sign" else sat(s / self.phi)
        unsat = (self.c * e + self.k1 * s) / m.a0 + self.k3 * sw
        d_hat_nm = 0.0
        if self.observer is not None:
            d_hat = self.observer.update(w, iq_meas_a)
            unsat += d_hat / m.a0
            d_hat_nm = m.inertia_kgm2 * d_hat
        lo, hi = m.iq_limits(speed_rpm)
        self.sigma = integrate_unless_winding_up(self.sigma, m.ts_s * e, unsat, lo, hi)
        return ControlOutput(clamp(unsat, lo, hi), 0.0, d_hat_nm, s)
