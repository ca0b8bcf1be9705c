"""Reading YAML into validated models, every problem as one line naming the file and the key.

``hil.config`` re-exports these; they live here so that the configuration models stay one module's job.
"""

from __future__ import annotations

import copy
import functools
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from hil.errors import ConfigError

REPO_ROOT = Path(__file__).resolve().parents[1]

M = TypeVar("M", bound=BaseModel)


def _format_validation_error(path: Path, err: ValidationError) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "(top level)"
    more = len(err.errors()) - 1
    got = ""
    if "input" in first and not isinstance(first["input"], (dict, list)):
        got = f" (got {first['input']!r})"
    tail = f" (+{more} more)" if more else ""
    return f"{_display(path)}: {loc}: {first['msg']}{got}{tail}"


def _display(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(path)


@functools.lru_cache(maxsize=64)
def _parse_yaml(text: str) -> Any:
    """Parsed YAML by content: a process that loads the same files again (``hil sim`` called in a loop, a
    sweep) parses each once; callers get a deep copy, so the cached value is never changed."""
    return yaml.safe_load(text)


def _copy_yaml(data: Any) -> Any:
    """A deep copy of parsed YAML (mappings and sequences copied, scalars shared; 20x faster than deepcopy)."""
    if isinstance(data, dict):
        return {k: _copy_yaml(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_copy_yaml(v) for v in data]
    if isinstance(data, (set, bytearray)):
        return copy.deepcopy(data)
    return data


def read_yaml(path: Path) -> Any:
    """Parse one YAML file; errors name the file (and line for syntax errors)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{_display(Path(path))}: no such file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{_display(Path(path))}: not UTF-8 text (byte {exc.start}: "
                          f"{exc.object[exc.start:exc.start + 1]!r}); save it as UTF-8") from None
    except OSError as exc:
        raise ConfigError(f"{_display(Path(path))}: cannot read: {exc.strerror}") from None
    try:
        return _copy_yaml(_parse_yaml(text))
    except RecursionError:
        raise ConfigError(f"{_display(Path(path))}: invalid YAML: nested too deeply") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{_display(Path(path))}:{where}: invalid YAML: {problem}") from None


def load_yaml_model(path: Path, model: type[M], *, overrides: dict[str, Any] | None = None) -> M:
    """Load ``path`` into ``model``; raise ConfigError naming the file and key on any problem."""
    data = read_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{_display(Path(path))}: expected a mapping at the top level, got {type(data).__name__}")
    if overrides:
        data = {**data, **overrides}
    return _validate(Path(path), model, data)


def _validate(path: Path, model: type[M], data: Any) -> M:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_validation_error(path, exc)) from None
    except RecursionError:
        raise ConfigError(f"{_display(path)}: nested too deeply") from None
