"""The controller registry: the one list of speed controllers everything else reads.

Each controller module declares its controller(s) with :func:`register` next to its law::

    register(ControllerSpec(name="pi", label="PI", color="tab:blue", gains=PiGains,
                            build=lambda g, model: PiController(model, g.kp, g.ki),
                            linearise=_pi_linear))

The CLI's choices, the gain sets' validation (:class:`hil.config.GainSet`), ``hil report``'s tables and
figures, :mod:`hil.analysis.linear`, ``tools/tune_fair.py`` and the tests' parametrisation read it. A
controller defined outside ``hil/`` registers the same way from a plugin module (:mod:`hil.plugins`).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel

from hil.config import StrictModel
from hil.control.base import NominalModel, SpeedController
from hil.errors import ConfigError

if TYPE_CHECKING:
    from hil.analysis.linear import DiscreteSS

NAME_RE = re.compile(r"^[a-z][a-z0-9-]{0,23}$")


class Gains(StrictModel):
    """Base of a controller's gain model: the config's strict base (frozen, an unknown key is an error, a
    typo is not ignored, and no inf/nan)."""


@dataclass(frozen=True)
class ControllerSpec:
    """What the rig needs to know about one speed controller.

    - ``name``: the CLI and config key (lower case, digits and ``-``).
    - ``label`` / ``color``: how the report's tables and figures show it (any matplotlib colour).
    - ``gains``: the pydantic model of its group in a gain set (``config/controllers.yaml``), validated.
    - ``build(gains, model)``: the controller object (:class:`hil.control.base.SpeedController`).
    - ``linearise(gains, model, sign_gain)``: its linear small-signal model for :mod:`hil.analysis.linear`
      (a :class:`hil.analysis.linear.DiscreteSS`, inputs [speed, iq], output iq*); ``sign_gain`` is the
      gain a caller gives to a discontinuous switching term (0: dropped).
    - ``has_observer``: it estimates the disturbance (its ``d_hat`` is meaningful; its loop also feeds
      back the measured iq, so :func:`hil.analysis.linear.worst_ms` breaks it at the speed too).
    - ``linear_part_only``: its linearisation drops a term that has none (``sign()``): say so in tables.
    """

    name: str
    label: str
    color: str
    gains: type[BaseModel]
    build: Callable[[Any, NominalModel], SpeedController]
    linearise: Callable[[Any, NominalModel, float], DiscreteSS]
    has_observer: bool = False
    linear_part_only: bool = False

    def __post_init__(self) -> None:
        if not NAME_RE.match(self.name):
            raise ValueError(f"controller name {self.name!r}: lower-case letters, digits and '-', "
                             "starting with a letter, at most 24 characters")
        if not (isinstance(self.gains, type) and issubclass(self.gains, BaseModel)):
            raise TypeError(f"controller {self.name!r}: gains must be a pydantic model class")

    def gain_text(self, gains: BaseModel) -> str:
        """``k = v, ...`` of one gain group (4 significant digits), for reports."""
        return ", ".join(f"{k} = {v:.4g}" if isinstance(v, (int, float)) else f"{k} = {v}"
                         for k, v in gains.model_dump().items())


_SPECS: dict[str, ControllerSpec] = {}


def register(spec: ControllerSpec) -> ControllerSpec:
    """Add ``spec`` to the registry (a module re-imported under the same name replaces its own entry)."""
    old = _SPECS.get(spec.name)
    if old is not None and getattr(old.build, "__module__", None) != getattr(spec.build, "__module__", None):
        raise ValueError(f"controller {spec.name!r} is already registered (by {old.build.__module__})")
    _SPECS[spec.name] = spec
    return spec


def names() -> tuple[str, ...]:
    """Every registered controller, in registration order (the built-in ones first)."""
    return tuple(_SPECS)


def get(name: str) -> ControllerSpec:
    """The spec of controller ``name``; a :class:`ConfigError` listing the known ones otherwise."""
    try:
        return _SPECS[name]
    except KeyError:
        raise ConfigError(f"unknown controller {name!r} (known: {', '.join(_SPECS)})") from None


def specs() -> tuple[ControllerSpec, ...]:
    return tuple(_SPECS.values())
