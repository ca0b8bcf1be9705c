"""hil-ev: a software hardware-in-the-loop rig for an EV PMSM traction drive."""

__version__ = "0.1.0"

from hil.jit_cache import drop_stale_caches as _drop_stale_caches

_drop_stale_caches()  # before any numba kernel of hil is loaded (see hil.jit_cache)
