"""Shaft: J dw/dt = Te - B w - TL, stepped exactly for torques held over the substep."""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def shaft_step(w: float, net_torque: float, inertia: float, friction: float, h: float) -> float:
    """Advance the mechanical speed w [rad/s] by h under a constant net torque Te - TL."""
    if friction <= 0.0:
        return w + h * net_torque / inertia
    decay = math.exp(-friction * h / inertia)
    return w * decay + (net_torque / friction) * (1.0 - decay)
