"""Average-value two-level inverter: SVPWM linear-range voltage limit Vdc/sqrt(3).

The d axis has priority (it holds id = 0 against the cross-coupling); the q axis gets what is left of the
voltage circle. The one-PWM-period delay between the current loop's output and the applied voltage is
kept in the plant state (see :mod:`hil.plant.system`).
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def limit_voltage(v_d: float, v_q: float, v_max: float) -> tuple[float, float, bool]:
    """Clamp (v_d, v_q) to the circle |v| <= v_max, d axis first. Returns (vd, vq, limited)."""
    if v_d * v_d + v_q * v_q <= v_max * v_max:
        return v_d, v_q, False
    vd = min(max(v_d, -v_max), v_max)
    vq_room = math.sqrt(max(v_max * v_max - vd * vd, 0.0))
    vq = min(max(v_q, -vq_room), vq_room)
    return vd, vq, True
