"""Sweep parameters by their configuration names, and what setting one means.

A name is a path into ``config/plant.yaml`` (``mechanics.inertia_kgm2``, ``motor.rs_ohm``,
``inverter.vdc_v``, ...) or into the scenario's YAML (``load_torque[0].nm``, ``speed_ref[0].rpm``,
``faults[0].value``, ``params[0].inertia_kgm2``, ``duration_s``, ...); list entries by index.

- A **plant** parameter changes the *true* machine only. The speed controller's nominal model and the
  current loop's gains keep the configured values, as for a scenario's parameter event at t = 0: a sweep
  over ``mechanics.inertia_kgm2`` asks how robust a controller tuned for the configured inertia is.
- A **scenario** (or fault) parameter changes the scenario as if its YAML said so.

Values are validated like the files themselves (``mechanics.inertia_kgm2 = -0.01`` is an error, which the
sweep records as that run's verdict).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError

from hil.config import PlantConfig, Scenario
from hil.errors import ConfigError

_SEGMENT = r"[A-Za-z_][\w-]*(?:\[\d+\])*"
_NAME = re.compile(rf"^{_SEGMENT}(?:\.{_SEGMENT})*$")
_TOKEN = re.compile(r"([A-Za-z_][\w-]*)|\[(\d+)\]")


@dataclass(frozen=True)
class Param:
    """A resolved parameter: ``target`` plant | scenario, its path, its configured value."""

    name: str
    target: str
    path: tuple[str | int, ...]
    base: float | None


def _split(name: str) -> tuple[str | int, ...]:
    if not _NAME.match(name):
        raise ConfigError(f"parameter {name!r}: not a config name like mechanics.inertia_kgm2 or "
                          f"load_torque[0].nm")
    return tuple(m[1] if m[1] else int(m[2]) for m in _TOKEN.finditer(name))


def _get(data: Any, path: tuple[str | int, ...]) -> Any:
    for key in path:
        if isinstance(key, int):
            if not isinstance(data, (list, tuple)) or key >= len(data):
                raise KeyError(key)
            data = data[key]
        else:
            if not isinstance(data, dict) or key not in data:
                raise KeyError(key)
            data = data[key]
    return data


def _numeric_leaves(data: Any, prefix: str = "") -> list[str]:
    if isinstance(data, dict):
        return [n for k, v in data.items() for n in _numeric_leaves(v, f"{prefix}.{k}" if prefix else k)]
    if isinstance(data, (list, tuple)):
        return [n for i, v in enumerate(data) for n in _numeric_leaves(v, f"{prefix}[{i}]")]
    return [prefix] if isinstance(data, (int, float)) and not isinstance(data, bool) else []


def resolve(name: str, plant: PlantConfig, scenario: Scenario) -> Param:
    """Which configuration ``name`` lives in, and its configured value (one-line error if it is unknown)."""
    path = _split(name)
    for target, data, model in (("plant", plant.model_dump(by_alias=True), PlantConfig),
                                ("scenario", scenario.model_dump(by_alias=True), Scenario)):
        if path[0] not in model.model_fields:
            continue
        try:
            value = _get(data, path)
        except KeyError:
            known = ", ".join(_numeric_leaves(data)[:12])
            raise ConfigError(f"parameter {name!r}: no such {target} value (some known: {known}, ...)"
                              ) from None
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise ConfigError(f"parameter {name!r}: {target} value {value!r} is not a number")
        return Param(name, target, path, None if value is None else float(value))
    raise ConfigError(f"parameter {name!r}: not a plant ({', '.join(PlantConfig.model_fields)}) or scenario "
                      f"({', '.join(Scenario.model_fields)}) setting")


def _set(data: Any, path: tuple[str | int, ...], value: float) -> Any:
    """A copy of ``data`` with ``path`` set to ``value`` (containers along the path copied)."""
    key, rest = path[0], path[1:]
    if isinstance(key, int):
        items = list(data)
        items[key] = value if not rest else _set(items[key], rest, value)
        return items
    out = dict(data)
    out[key] = value if not rest else _set(out[key], rest, value)
    return out


def apply(params: list[tuple[Param, float]], plant: PlantConfig,
          scenario: Scenario) -> tuple[PlantConfig, Scenario]:
    """The true plant and the scenario of one sample; ConfigError naming the value if either is invalid."""
    dumps = {"plant": None, "scenario": None}
    for p, value in params:
        if dumps[p.target] is None:
            dumps[p.target] = (plant if p.target == "plant" else scenario).model_dump(by_alias=True)
        dumps[p.target] = _set(dumps[p.target], p.path, value)
    try:
        true_plant = plant if dumps["plant"] is None else PlantConfig.model_validate(dumps["plant"])
        variant = scenario if dumps["scenario"] is None else Scenario.model_validate(dumps["scenario"])
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(x) for x in first["loc"])
        raise ConfigError(f"{loc}: {first['msg']} (got {first.get('input')!r})") from None
    return true_plant, variant
