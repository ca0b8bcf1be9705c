"""Plugins the tests load the way a user would (``--plugin``, ``HIL_PLUGINS``): code that lives outside hil/.

:func:`isolated_registry` undoes what a test's plugins registered, so later tests see the built-in
controllers only.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path

import yaml

HERE = Path(__file__).resolve().parent
TOY = HERE / "toy_controller.py"


@contextlib.contextmanager
def isolated_registry() -> Iterator[None]:
    """Restore the controller registry and the loaded-plugin list afterwards, and forget the plugin modules."""
    from hil import plugins
    from hil.control import registry

    specs, loaded, modules = dict(registry._SPECS), list(plugins._loaded), set(sys.modules)
    try:
        yield
    finally:
        registry._SPECS.clear()
        registry._SPECS.update(specs)
        plugins._loaded[:] = loaded
        for name in set(sys.modules) - modules:  # only the plugins themselves (numpy & co. stay)
            file = getattr(sys.modules[name], "__file__", None)
            if name.startswith("hil_plugin_") or (file and Path(file).resolve().parent == HERE):
                del sys.modules[name]


def gains_file_with_toy(path: Path) -> Path:
    """A copy of config/controllers.yaml with the toy's gains added to each set: the user's own gain file."""
    from hil.config import DEFAULT_GAINS_CONFIG

    data = yaml.safe_load(DEFAULT_GAINS_CONFIG.read_text(encoding="utf-8"))
    toy_gains = {"fair": {"kp": 30.0, "ki": 1500.0}, "paper": {"kp": 1.72, "ki": 14.1}}
    for name, group in toy_gains.items():
        data["sets"][name]["toy-pi"] = group
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path
