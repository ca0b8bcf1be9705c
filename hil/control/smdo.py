"""Sliding-mode disturbance observer (SMDO) with a converging disturbance law.

Model dw/dt = a0*iq - d. Observer (discretised forward-Euler at the controller's sample time)::

    e_w   = w - w_hat
    w_hat' = a0*iq - d_hat + l1*sat(e_w/phi0)
    d_hat' = -l2*sat(e_w/phi0),      l1 = 2*wo*phi0,  l2 = wo^2*phi0

Inside the boundary layer the error dynamics are s^2 + 2*wo*s + wo^2 (a double pole at wo); outside it
the correction is a bounded sliding-mode term. The paper's observer (27) gives no update law for d_hat;
this one converges to a constant disturbance with zero error. Torque estimate: T_hat = J0*d_hat.
"""

from __future__ import annotations

from numba import njit

from hil.control.base import NominalModel


@njit(cache=True)
def sat(x: float) -> float:
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


@njit(cache=True)
def smdo_law(a0: float, ts: float, l1: float, l2: float, phi0: float, w_hat: float, d_hat: float,
             w: float, iq: float) -> tuple[float, float]:
    """One observer step from speed ``w`` [rad/s] and measured ``iq`` [A]: the next (w_hat, d_hat)."""
    v = sat((w - w_hat) / phi0)
    return w_hat + ts * (a0 * iq - d_hat + l1 * v), d_hat + ts * (-l2 * v)


class SlidingModeDisturbanceObserver:
    def __init__(self, model: NominalModel, omega_o: float, phi0: float) -> None:
        self.model = model
        self.phi0 = float(phi0)
        self.l1 = 2.0 * omega_o * phi0
        self.l2 = omega_o * omega_o * phi0
        self.w_hat = 0.0
        self.d_hat = 0.0  # rad/s^2
        smdo_law(model.a0, model.ts_s, self.l1, self.l2, self.phi0, 0.0, 0.0, 0.0, 0.0)  # load it now

    def reset(self, speed_rad_s: float = 0.0) -> None:
        self.w_hat = speed_rad_s
        self.d_hat = 0.0

    def update(self, w: float, iq: float) -> float:
        """Feed one sample (speed [rad/s], measured iq [A]); return d_hat [rad/s^2]."""
        m = self.model
        self.w_hat, self.d_hat = smdo_law(m.a0, m.ts_s, self.l1, self.l2, self.phi0, self.w_hat, self.d_hat,
                                          float(w), float(iq))
        return self.d_hat

    @property
    def torque_estimate_nm(self) -> float:
        return self.model.inertia_kgm2 * self.d_hat
