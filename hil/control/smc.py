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

from typing import TYPE_CHECKING

from numba import njit
from pydantic import Field

from hil.control.base import (RAD_S_PER_RPM, ControlOutput, NominalModel, clamp,
                              integrate_unless_winding_up)
from hil.control.registry import ControllerSpec, Gains, register
from hil.control.smdo import SlidingModeDisturbanceObserver, sat

if TYPE_CHECKING:
    from hil.analysis.linear import DiscreteSS


@njit(cache=True)
def sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit(cache=True)
def smc_law(c: float, k1: float, k3: float, phi: float, use_sign: bool, a0: float, ts: float, lo: float,
            hi: float, sigma: float, speed_ref_rpm: float, speed_rpm: float, compensate: bool,
            d_hat: float) -> tuple[float, float, float]:
    """One SMC step with iq* limited to [lo, hi] (the envelope at the measured speed): (iq* [A], s [rad/s],
    the surface integral's next value [rad]). With ``compensate`` the observer's ``d_hat`` [rad/s^2] is
    added as +d_hat/a0."""
    w = speed_rpm * RAD_S_PER_RPM
    e = speed_ref_rpm * RAD_S_PER_RPM - w
    s = e + c * sigma
    sw = sign(s) if use_sign else sat(s / phi)
    unsat = (c * e + k1 * s) / a0 + k3 * sw
    if compensate:
        unsat += d_hat / a0
    return clamp(unsat, lo, hi), s, integrate_unless_winding_up(sigma, ts * e, unsat, lo, hi)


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
        smc_law(self.c, self.k1, self.k3, self.phi, switching == "sign", model.a0, model.ts_s, -model.i_max_a,
                model.i_max_a, 0.0, 0.0, 0.0, observer is not None, 0.0)  # load the compiled law now

    def reset(self, speed_rpm: float = 0.0) -> None:
        self.sigma = 0.0
        if self.observer is not None:
            self.observer.reset(speed_rpm * RAD_S_PER_RPM)

    def step(self, speed_ref_rpm: float, speed_rpm: float, iq_meas_a: float) -> ControlOutput:
        m = self.model
        d_hat = 0.0
        if self.observer is not None:
            d_hat = self.observer.update(speed_rpm * RAD_S_PER_RPM, iq_meas_a)
        lo, hi = m.iq_limits(speed_rpm)
        iq_ref, s, self.sigma = smc_law(self.c, self.k1, self.k3, self.phi, self.switching == "sign", m.a0,
                                        m.ts_s, lo, hi, self.sigma, float(speed_ref_rpm), float(speed_rpm),
                                        self.observer is not None, d_hat)
        return ControlOutput(iq_ref, 0.0, m.inertia_kgm2 * d_hat, s)


# ------------------------------------------------------------------------------------ declarations
class SmcGains(Gains):
    """Integral sliding surface s = e + c*int(e); iq* = (c*e + k1*s)/a0 + k3*sw(s/phi) [+ d_hat/a0]."""

    c: float = Field(ge=0)  # 1/s, integral weight of the surface
    k1: float = Field(ge=0)  # 1/s, proportional reaching law
    k3: float = Field(ge=0)  # A, switching gain
    phi: float = Field(gt=0)  # rad/s, boundary layer (smc-sat, smc-smdo)


class SmcSmdoGains(SmcGains):
    """SMC gains plus the SMDO's: l1 = 2*wo*phi0, l2 = wo^2*phi0 (see README)."""

    omega_o: float = Field(gt=0)  # rad/s, observer bandwidth
    phi0: float = Field(gt=0)  # rad/s, observer boundary layer


def _linear_sign(g: SmcGains, model: NominalModel, sign_gain: float) -> DiscreteSS:
    from hil.analysis.linear import smc_ss

    return smc_ss(g.c, g.k1, sign_gain, model.a0, model.ts_s)


def _linear_sat(g: SmcGains, model: NominalModel, _sign_gain: float) -> DiscreteSS:
    from hil.analysis.linear import smc_ss

    return smc_ss(g.c, g.k1, g.k3 / g.phi, model.a0, model.ts_s)


def _linear_smdo(g: SmcSmdoGains, model: NominalModel, _sign_gain: float) -> DiscreteSS:
    from hil.analysis.linear import smc_ss

    return smc_ss(g.c, g.k1, g.k3 / g.phi, model.a0, model.ts_s, omega_o=g.omega_o)


def _build_smdo(g: SmcSmdoGains, model: NominalModel) -> SmcController:
    observer = SlidingModeDisturbanceObserver(model, g.omega_o, g.phi0)
    return SmcController(model, g.c, g.k1, g.k3, g.phi, switching="sat", observer=observer)


register(ControllerSpec(
    name="smc-sign", label="SMC (sign)", color="tab:orange", gains=SmcGains, linear_part_only=True,
    build=lambda g, model: SmcController(model, g.c, g.k1, g.k3, g.phi, switching="sign"),
    linearise=_linear_sign))
register(ControllerSpec(
    name="smc-sat", label="SMC (sat)", color="tab:green", gains=SmcGains,
    build=lambda g, model: SmcController(model, g.c, g.k1, g.k3, g.phi, switching="sat"),
    linearise=_linear_sat))
register(ControllerSpec(
    name="smc-smdo", label="SMC-SMDO", color="tab:red", gains=SmcSmdoGains, has_observer=True,
    build=_build_smdo, linearise=_linear_smdo))
