"""Load models of the plant: a registry, so a new load is one module plus its configuration.

A load model owns the shaft: per electrical substep it takes the motor torque and returns the new shaft
speed and the load torque it applied at the motor shaft. Each model declares

- ``name`` (the scenario's ``load:``), a parameter group (a numpy structured dtype, fields by name) and how
  to fill it from the plant configuration (``params(cfg)``), which a scenario's ``load_params`` may override
  field by field;
- its numba step ``step(lp, w, te, u, j, b, h, x) -> (w_next, t_load)``, registered for its dtype, which also
  adds the substep's energy into the load to ``x[X_E_LOAD]`` (and its own breakdown to its slots of the
  state, :mod:`hil.plant.state`), so the energy ledger closes per substep; a step without ``x``
  (``step(lp, w, te, u, j, b, h)``) gets ``t_load`` times the substep's mean speed booked for it. The kernel
  calls :func:`load_step`, which numba resolves at compile time from the record's type, so the kernel does
  not know the loads and stays cacheable;
- the inertia it adds at the motor shaft (``reflected_inertia``), what the controllers' nominal model faces,
  and, where it has one, the vehicle speed [km/h] for a motor speed.

``u`` holds the scenario's per-cycle inputs (:data:`U_TORQUE`, :data:`U_GRADE`); a load reads what it needs.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba.core import types
from numba.extending import overload
from numba.np.numpy_support import from_dtype

from hil.config import PlantConfig
from hil.errors import ConfigError
from hil.plant.params import record
from hil.plant.state import X_E_LOAD

U_TORQUE, U_GRADE, NU = range(3)


def load_step(lp, w, te, u, j, b, h, x):  # noqa: ANN001, ANN201 - a numba stub, typed by the overloads
    """Advance the shaft over one substep under the load ``lp`` (resolved by numba from lp's record type)."""
    raise NotImplementedError("load_step is only callable from numba code")


@dataclass(frozen=True)
class LoadModel:
    name: str
    dtype: np.dtype
    params: Callable[[PlantConfig], dict[str, float]]
    reflected_inertia: Callable[[PlantConfig], float]
    speed_kmh: Callable[[PlantConfig, float], float] | None = None
    description: str = ""

    def record(self, cfg: PlantConfig, overrides: dict[str, float] | None = None) -> np.ndarray:
        values = self.params(cfg)
        for key, value in (overrides or {}).items():
            if key not in values:
                raise ConfigError(f"load_params: {key!r} is not a parameter of load {self.name!r} "
                                  f"(known: {', '.join(sorted(values))})")
            values[key] = float(value)
        return record(self.dtype, **values)


LOADS: dict[str, LoadModel] = {}


def register(model: LoadModel, step: Callable) -> LoadModel:
    """Register a load model and its numba step (dispatched on the model's record type)."""
    if model.name in LOADS:
        raise ValueError(f"load model {model.name!r} is registered twice")
    rec_type = from_dtype(model.dtype)
    if any(from_dtype(m.dtype) == rec_type for m in LOADS.values()):
        raise ValueError(f"load model {model.name!r}: its parameter group has the same fields as another's")

    books_energy = len(inspect.signature(getattr(step, "py_func", step)).parameters) == 8

    def booked(lp, w, te, u, j, b, h, x):  # noqa: ANN001, ANN202 - a step that books no energy itself
        w1, tl = step(lp, w, te, u, j, b, h)
        x[X_E_LOAD] += tl * 0.5 * (w + w1) * h
        return w1, tl

    @overload(load_step)
    def _load_step(lp, w, te, u, j, b, h, x):  # noqa: ANN001, ANN202
        if isinstance(lp, types.Record) and lp == rec_type:
            if books_energy:
                return lambda lp, w, te, u, j, b, h, x: step(lp, w, te, u, j, b, h, x)
            return booked
        return None

    LOADS[model.name] = model
    return model


def load_model(name: str) -> LoadModel:
    _import_builtin()
    try:
        return LOADS[name]
    except KeyError:
        raise ConfigError(f"unknown load {name!r} (known: {', '.join(sorted(LOADS))})") from None


def load_names() -> tuple[str, ...]:
    _import_builtin()
    return tuple(sorted(LOADS))


def _import_builtin() -> None:
    from hil.plant.loads import bench, vehicle  # noqa: F401 - registration on import
