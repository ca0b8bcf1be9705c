"""What every speed controller shares: nominal model, current limit, the step interface.

A controller is pure: ``step(speed_ref_rpm, speed_rpm, iq_meas_a) -> ControlOutput`` at a fixed sample
time, no I/O, no clock. Each control law is one numba-compiled pure function (``pi_law``, ``smc_law``,
``smdo_law``) that the controller class and the compiled lock-step loop (:mod:`hil.compiled`) both call. Nominal model (paper sign convention): dw/dt = a0*iq - d with a0 = Kt0/J0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from numba import njit

RAD_S_PER_RPM = 2.0 * math.pi / 60.0


class ControlOutput(NamedTuple):
    iq_ref_a: float
    id_ref_a: float
    d_hat_nm: float  # observer torque estimate J0*d_hat (0 without an observer)
    sliding: float  # sliding variable s [rad/s] (0 for PI)


@dataclass(frozen=True)
class NominalModel:
    """What the controller believes about the drive (it keeps these when the plant drifts)."""

    kt_nm_per_a: float
    inertia_kgm2: float
    i_max_a: float
    ts_s: float

    @property
    def a0(self) -> float:
        return self.kt_nm_per_a / self.inertia_kgm2


class SpeedController(Protocol):
    name: str

    def reset(self, speed_rpm: float = 0.0) -> None: ...

    def step(self, speed_ref_rpm: float, speed_rpm: float, iq_meas_a: float) -> ControlOutput: ...


@njit(cache=True)
def clamp(x: float, limit: float) -> float:
    return limit if x > limit else (-limit if x < -limit else x)


@njit(cache=True)
def integrate_unless_winding_up(integ: float, increment: float, unsat: float, limit: float) -> float:
    """Conditional integration: freeze when the output is saturated and the increment pushes further."""
    if (unsat > limit and increment > 0.0) or (unsat < -limit and increment < 0.0):
        return integ
    return integ + increment
