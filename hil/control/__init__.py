"""Speed controllers: pure step functions, 1 kHz, no I/O. Build one with :func:`make_controller`.

Every controller is declared in its own module (:mod:`hil.control.pi`, :mod:`hil.control.smc`) in the
registry :mod:`hil.control.registry`; plugins (:mod:`hil.plugins`) add more the same way.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import hil.control.pi  # noqa: F401  (registers pi)
import hil.control.smc  # noqa: F401  (registers smc-sign, smc-sat, smc-smdo)
from hil.control.base import ControlOutput, MachineModel, NominalModel, SpeedController
from hil.control.registry import ControllerSpec, get, names

if TYPE_CHECKING:
    from hil.config import GainSet, PlantConfig

__all__ = ["ControlOutput", "ControllerSpec", "NominalModel", "SpeedController", "controller_names", "get",
           "has_observer", "make_controller", "nominal_model"]


def controller_names() -> tuple[str, ...]:
    """Every registered controller (built-in ones first, then those of plugins)."""
    return names()


def has_observer(name: str) -> bool:
    """Whether the named controller estimates the disturbance (its d_hat is meaningful)."""
    return get(name).has_observer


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
    """Build the named (registered) controller from its group of a gain set."""
    spec = get(name)
    return spec.build(gains.of(name), model)


def __getattr__(attr: str) -> object:
    if attr == "CONTROLLERS":  # the registry's names *now* (kept for callers of the old tuple)
        return names()
    raise AttributeError(f"module 'hil.control' has no attribute {attr!r}")
