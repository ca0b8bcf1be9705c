"""Named sweeps (``hil sweep --preset NAME``): ``config/sweeps/NAME.yaml``, validated like every config
file. A preset gives the scenario (optionally patched, e.g. with a sensor fault whose value is swept),
the controllers, the gain sets, the ``--vary`` list, the criteria, the sample count and the seed; options
given on the command line take precedence."""

from __future__ import annotations

from typing import Any

from pydantic import Field

from pydantic import ValidationError

from hil.config import CONFIG_DIR, Scenario, _format_validation_error, _Frozen, load_scenario, load_yaml_model
from hil.errors import ConfigError

SWEEP_DIR = CONFIG_DIR / "sweeps"


class SweepPreset(_Frozen):
    description: str = ""
    scenario: str
    scenario_patch: dict[str, Any] = {}
    controllers: tuple[str, ...] = Field(min_length=1)
    gains: tuple[str, ...] = Field(min_length=1)
    vary: tuple[str, ...] = ()
    criteria: tuple[str, ...] = ()
    samples: int = Field(100, ge=1)
    seed: int = Field(0, ge=0)


def preset_names() -> list[str]:
    return sorted(p.stem for p in SWEEP_DIR.glob("*.yaml"))


def load_preset(name: str) -> SweepPreset:
    path = SWEEP_DIR / f"{name}.yaml"
    if not path.exists():
        raise ConfigError(f"unknown sweep preset {name!r} (known: {', '.join(preset_names()) or 'none'})")
    return load_yaml_model(path, SweepPreset)


def preset_scenario(preset: SweepPreset) -> Scenario:
    """The preset's scenario with its patch applied (validated)."""
    base = load_scenario(preset.scenario)
    if not preset.scenario_patch:
        return base
    try:
        return Scenario.model_validate({**base.model_dump(), **preset.scenario_patch})
    except ValidationError as exc:
        raise ConfigError(_format_validation_error(SWEEP_DIR / "scenario_patch", exc)) from None
