"""Plugins: modules imported at start-up so that what they register (e.g. a controller) is known.

A plugin is a Python module that registers something when imported, for instance a speed controller with
:func:`hil.control.registry.register`. Name plugins on any command line with ``--plugin MODULE`` (repeatable;
a dotted module name on ``sys.path`` or a path to a ``.py`` file) or in the environment as
``HIL_PLUGINS=MODULE[,MODULE...]``. ``hil run`` hands every loaded plugin on to the daemons it starts
(``--plugin`` on their command lines), so a controller registered by a plugin runs over the bus too.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

from hil.errors import ConfigError

PLUGIN_ENV = "HIL_PLUGINS"
PLUGIN_OPTION = "--plugin"

_loaded: list[str] = []


def _import(name: str) -> None:
    path = Path(name)
    if path.suffix == ".py":
        if not path.is_file():
            raise ConfigError(f"plugin {name!r}: no such file")
        if _already_imported(path):
            return
        mod_name = f"hil_plugin_{path.stem}"
        spec = importlib.util.spec_from_file_location(mod_name, path)
        if spec is None or spec.loader is None:
            raise ConfigError(f"plugin {name!r}: cannot load it as a module")
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module
        try:
            spec.loader.exec_module(module)
        except Exception as exc:
            sys.modules.pop(mod_name, None)
            raise ConfigError(f"plugin {name!r}: {type(exc).__name__}: {exc}") from None
        return
    try:
        importlib.import_module(name)
    except ModuleNotFoundError as exc:
        raise ConfigError(f"plugin {name!r}: no module named {exc.name!r}") from None
    except Exception as exc:
        raise ConfigError(f"plugin {name!r}: {type(exc).__name__}: {exc}") from None


def _already_imported(path: Path) -> bool:
    """Whether the file is already imported under its own module name (e.g. by a test)."""
    target = path.resolve()
    for module in list(sys.modules.values()):
        file = getattr(module, "__file__", None)
        if file and Path(file).resolve() == target:
            return True
    return False


def _split(value: str) -> list[str]:
    return [p.strip() for p in value.replace(os.pathsep, ",").split(",") if p.strip()]


def load_plugins(names: Iterable[str] = (), *, environ: bool = True) -> tuple[str, ...]:
    """Import each plugin of ``HIL_PLUGINS`` (if ``environ``) and of ``names``, once; return all loaded."""
    wanted = (_split(os.environ.get(PLUGIN_ENV, "")) if environ else []) + list(names)
    for name in wanted:
        key = str(Path(name).resolve()) if name.endswith(".py") else name
        if key in _loaded:
            continue
        _import(name)
        _loaded.append(key)
    return tuple(_loaded)


def loaded() -> tuple[str, ...]:
    """Every plugin imported so far (``.py`` paths absolute), in import order."""
    return tuple(_loaded)


def plugin_args() -> list[str]:
    """``--plugin NAME`` for every loaded plugin: what a child process needs to know the same things."""
    return [arg for name in _loaded for arg in (PLUGIN_OPTION, name)]


def plugins_in_argv(argv: Sequence[str]) -> list[str]:
    """The values of every ``--plugin NAME`` / ``--plugin=NAME`` in ``argv`` (before a ``--``)."""
    found: list[str] = []
    it = iter(argv)
    for arg in it:
        if arg == "--":
            break
        if arg == PLUGIN_OPTION:
            value = next(it, None)
            if value is None:
                raise ConfigError(f"{PLUGIN_OPTION} needs a module name or a .py path")
            found.append(value)
        elif arg.startswith(PLUGIN_OPTION + "="):
            found.append(arg.split("=", 1)[1])
    return found
