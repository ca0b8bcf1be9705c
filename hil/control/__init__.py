"""Speed controllers: pure step functions, 1 kHz, no I/O. Build one with :func:`make_controller`."""

from __future__ import annotations

from hil.config import GainSet, PlantConfig
from hil.control.base import ControlOutput, MachineModel, NominalModel, SpeedController
from hil.control.pi import PiController
from hil.control.smc import SmcController
from hil.control.smdo import SlidingModeDisturbanceObserver
from hil.errors import ConfigError

CONTROLLERS = ("pi", "smc-sign", "smc-sat", "smc-smdo")
OBSERVER_CONTROLLERS = frozenset({"smc-smdo"})

__all__ = ["CONTROLLERS", "has_observer", "ControlOutput", "NominalModel", "SpeedController", "make_controller",
           "nominal_model"]


def has_observer(name: str) -> bool:
    """Whether the named controller estimates the disturbance (its d_hat is meaningful)."""
    return name in OBSERVER_CONTROLLERS


def nominal_model(plant: PlantConfig, load: str = "bench") -> NominalModel:
    """The controller's nominal model: the plant's *configured* (not drifted) parameters, the inertia of the
    load it drives (the car's reflected inertia with ``load: vehicle``) and the envelope of the machine."""
    from hil.plant.loads import load_model

    m, inv = plant.motor, plant.inverter
    machine = MachineModel(m.rs_ohm, m.ld_h, m.lq_h, m.flux_wb, m.pole_pairs, inv.vdc_v, inv.voltage_margin)
    model = NominalModel(kt_nm_per_a=m.torque_constant,
                         inertia_kgm2=plant.mechanics.inertia_kgm2 + load_model(load).reflected_inertia(plant),
                         i_max_a=inv.i_max_a,
                         ts_s=1.0 / plant.simulation.cycle_hz,
                         machine=machine if inv.field_weakening else None)
    model.iq_limits(0.0)  # load (or compile) the envelope's numba code now, not in the first control step
    return model


def make_controller(name: str, gains: GainSet, model: NominalModel) -> SpeedController:
    """Build the named controller (one of :data:`CONTROLLERS`) from a gain set."""
    if name == "pi":
        return PiController(model, gains.pi.kp, gains.pi.ki)
    if name == "smc-sign":
        g = gains.smc_sign
        return SmcController(model, g.c, g.k1, g.k3, g.phi, switching="sign")
    if name == "smc-sat":
        g = gains.smc_sat
        return SmcController(model, g.c, g.k1, g.k3, g.phi, switching="sat")
    if name == "smc-smdo":
        g = gains.smc_smdo
        obs = SlidingModeDisturbanceObserver(model, gains.observer.omega_o, gains.observer.phi0)
        return SmcController(model, g.c, g.k1, g.k3, g.phi, switching="sat", observer=obs)
    raise ConfigError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})")
