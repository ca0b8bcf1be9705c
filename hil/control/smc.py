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

from pydantic import Field

from hil.control.base import (RAD_S_PER_RPM, ControlOutput, NominalModel, clamp,
                              integrate_unless_winding_up)
from hil.control.registry import ControllerSpec, Gains, register
from hil.control.smdo import SlidingModeDisturbanceObserver, sat

if TYPE_CHECKING:
    from hil.analysis.linear import DiscreteSS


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
