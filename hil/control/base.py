"""What every speed controller shares: nominal model, current limit, the step interface.

A controller is pure: ``step(speed_ref_rpm, speed_rpm, iq_meas_a) -> ControlOutput`` at a fixed sample
time, no I/O, no clock. Each control law is one numba-compiled pure function (``pi_law``, ``smc_law``,
``smdo_law``) that the controller class and the compiled lock-step loop (:mod:`hil.compiled`) both call. Nominal model (paper sign convention): dw/dt = a0*iq - d with a0 = Kt0/J0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple, Protocol

from numba import njit

RAD_S_PER_RPM = 2.0 * math.pi / 60.0


class ControlOutput(NamedTuple):
    iq_ref_a: float
    id_ref_a: float
    d_hat_nm: float  # observer torque estimate J0*d_hat (0 without an observer)
    sliding: float  # sliding variable s [rad/s] (0 for PI)


@dataclass(frozen=True)
class MachineModel:
    """The nominal machine and DC link, for the torque-speed envelope that bounds every controller's output."""

    rs_ohm: float
    ld_h: float
    lq_h: float
    flux_wb: float
    pole_pairs: int
    vdc_v: float
    voltage_margin: float = 0.0


@dataclass(frozen=True)
class NominalModel:
    """What the controller believes about the drive (it keeps these when the plant drifts).

    ``inertia_kgm2`` is what the controller faces: the rotor's plus the load's reflected inertia (the car's
    m Rw^2 / (G^2 eta) when it is attached). With a ``machine`` the output is limited by the torque-speed
    envelope at the measured speed (MTPA and field weakening at the DC link), else by +-I_max alone.
    """

    kt_nm_per_a: float
    inertia_kgm2: float
    i_max_a: float
    ts_s: float
    machine: MachineModel | None = None

    @property
    def a0(self) -> float:
        return self.kt_nm_per_a / self.inertia_kgm2

    def iq_limits(self, speed_rpm: float) -> tuple[float, float]:
        """(lo, hi) of iq* [A] at this speed: the envelope's braking and motoring torque over Kt."""
        m = self.machine
        if m is None:
            return -self.i_max_a, self.i_max_a
        from hil.plant.envelope import iq_limits

        v = m.vdc_v / math.sqrt(3.0) * (1.0 - m.voltage_margin)
        return iq_limits(speed_rpm * RAD_S_PER_RPM, v, self.i_max_a, m.rs_ohm, m.ld_h, m.lq_h, m.flux_wb,
                         float(m.pole_pairs))

    def at_vdc(self, vdc_v: float) -> NominalModel:
        """This model with the envelope at the DC-link voltage ``vdc_v`` (the measured one, INV_Status);
        itself when that is within half the DBC's 0.1 V step of the voltage it has."""
        m = self.machine
        if m is None or abs(vdc_v - m.vdc_v) < VDC_DEADBAND_V:
            return self
        return replace(self, machine=replace(m, vdc_v=vdc_v))


#: a measured DC voltage this close to the model's changes nothing (half the DBC's InvSt_Vdc resolution)
VDC_DEADBAND_V = 0.05


def follow_vdc(controller: SpeedController, vdc_v: float) -> None:
    """Re-target a controller's envelope to the measured DC-link voltage (every controller keeps its nominal
    model in ``model``; one without a nominal model is left as it is)."""
    model = getattr(controller, "model", None)
    if isinstance(model, NominalModel):
        controller.model = model.at_vdc(vdc_v)  # type: ignore[attr-defined]


class SpeedController(Protocol):
    name: str

    def reset(self, speed_rpm: float = 0.0) -> None: ...

    def step(self, speed_ref_rpm: float, speed_rpm: float, iq_meas_a: float) -> ControlOutput: ...


@njit(cache=True)
def clamp(x: float, lo: float, hi: float) -> float:
    return hi if x > hi else (lo if x < lo else x)


@njit(cache=True)
def integrate_unless_winding_up(integ: float, increment: float, unsat: float, lo: float, hi: float) -> float:
    """Conditional integration: freeze when the output is saturated and the increment pushes further."""
    if (unsat > hi and increment > 0.0) or (unsat < lo and increment < 0.0):
        return integ
    return integ + increment
