"""In ``make test-vcan``'s guest the plant's numba kernels load from the cache the host warmed: nothing is
compiled under emulation (that would cost minutes per process). tools/vcan-vm/test-vcan.sh compiles them
on the host with NUMBA_CPU_NAME=generic, which the guest also sets (numba keys its cache on the CPU)."""

from __future__ import annotations

import importlib
import os
import pkgutil

import pytest

from tests.vcan.conftest import needs_socketcan

pytestmark = [pytest.mark.bus, pytest.mark.vcan, needs_socketcan, pytest.mark.timeout(120),
              pytest.mark.skipif(os.environ.get("HIL_VCAN_GUEST") != "1",
                                 reason="checks make test-vcan's guest (HIL_VCAN_GUEST=1): a cache warmed "
                                        "on the host for NUMBA_CPU_NAME=generic")]


def test_plant_kernels_load_from_the_host_warmed_cache():
    from numba.core.registry import CPUDispatcher

    import hil.plant
    from hil.config import load_plant_config
    from hil.plant.system import Plant

    assert os.environ.get("NUMBA_CPU_NAME") == "generic"
    plant = Plant(load_plant_config(None))
    for _ in range(3):
        plant.step_cycle(10.0)
    dispatchers = {}
    for info in pkgutil.iter_modules(hil.plant.__path__, "hil.plant."):
        mod = importlib.import_module(info.name)
        dispatchers.update({f"{info.name}.{k}": v for k, v in vars(mod).items() if isinstance(v, CPUDispatcher)})
    assert dispatchers
    misses = {k: dict(d.stats.cache_misses) for k, d in dispatchers.items() if d.stats.cache_misses}
    assert not misses, f"compiled in the guest instead of loaded from the host's cache: {misses}"
    assert any(d.stats.cache_hits for d in dispatchers.values()), "no kernel came from the cache"
