"""Sliding-mode speed controllers on an integral sliding surface.

    e = w* - w,   s = e + c*int(e)
    iq* = (c*e + k1*s)/a0 + k3*sw(s/phi) [+ d_hat/a0]

``sw`` is ``sign`` (smc-sign, chatters) or ``sat`` (smc-sat, boundary layer). ``smc-smdo`` adds the
sliding-mode disturbance observer's compensation +d_hat/a0 (the paper's "-kd*d_hat" with kd = -1/a0).
The surface integral is frozen while iq* is saturated (anti-windup), so every variant shares the same
current limit and windup protection. Inside the boundary layer smc-sat is a PI with
kp = (c + k1)/a0 + k3/phi and ki = c*(k1/a0 + k3/phi).
"""

from __future__ import annotations

from numba import njit

from hil.control.base import (RAD_S_PER_RPM, ControlOutput, NominalModel, clamp,
                              integrate_unless_winding_up)
from hil.control.smdo import SlidingModeDisturbanceObserver, sat


@njit(cache=True)
def sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit(cache=True)
def smc_law(c: float, k1: float, k3: float, phi: float, use_sign: bool, a0: float, ts: float, i_max: float,
            sigma: float, speed_ref_rpm: float, speed_rpm: float, compensate: bool,
            d_hat: float) -> tuple[float, float, float]:
    """One SMC step: (iq* [A], s [rad/s], the surface integral's next value [rad]). With ``compensate``
    the observer's ``d_hat`` [rad/s^2] is added as +d_hat/a0."""
    w = speed_rpm * RAD_S_PER_RPM
    e = speed_ref_rpm * RAD_S_PER_RPM - w
    s = e + c * sigma
    sw = sign(s) if use_sign else sat(s / phi)
    unsat = (c * e + k1 * s) / a0 + k3 * sw
    if compensate:
        unsat += d_hat / a0
    return clamp(unsat, i_max), s, integrate_unless_winding_up(sigma, ts * e, unsat, i_max)


class SmcController:
    """SMC with sign or sat switching and an optional SMDO."""

    def __init__(self, model: NominalModel, c: float, k1: float, k3: float, phi: float, *,
                 switching: str = "sat", observer: SlidingModeDisturbanceObserver | None = None) -> None:
        if switching not in ("sign", "sat"):
            raise ValueError(f"switching must be 'sign' or 'sat', not {switching!r}")
        self.model = model
        self.c = float(c)
        self.k1 = float(k1)
        self.k3 = float(k3)
        self.phi = float(phi)
        self.switching = switching
        self.observer = observer
        self.name = "smc-smdo" if observer is not None else f"smc-{switching}"
        self.sigma = 0.0  # int(e) [rad]
        smc_law(self.c, self.k1, self.k3, self.phi, switching == "sign", model.a0, model.ts_s, model.i_max_a,
                0.0, 0.0, 0.0, observer is not None, 0.0)  # load the compiled law now, not in cycle 0

    def reset(self, speed_rpm: float = 0.0) -> None:
        self.sigma = 0.0
        if self.observer is not None:
            self.observer.reset(speed_rpm * RAD_S_PER_RPM)

    def step(self, speed_ref_rpm: float, speed_rpm: float, iq_meas_a: float) -> ControlOutput:
        m = self.model
        d_hat = 0.0
        if self.observer is not None:
            d_hat = self.observer.update(speed_rpm * RAD_S_PER_RPM, iq_meas_a)
        iq_ref, s, self.sigma = smc_law(self.c, self.k1, self.k3, self.phi, self.switching == "sign", m.a0,
                                        m.ts_s, m.i_max_a, self.sigma, float(speed_ref_rpm), float(speed_rpm),
                                        self.observer is not None, d_hat)
        return ControlOutput(iq_ref, 0.0, m.inertia_kgm2 * d_hat, s)
