"""Average-value two-level inverter: SVPWM linear-range voltage limit Vdc/sqrt(3).

A demand outside the voltage circle is scaled back along its own direction (both axes by the same factor).
The d-axis-first limiter this replaces latched in regeneration at speed: when |we Lq iq| alone exceeded
Vdc/sqrt(3) with iq < 0, the d axis took the whole circle, vq = 0, and the back-EMF held iq near -138 A at
2200 rpm whatever was commanded; scaling keeps a share of the q voltage and the loop recovers from any point
of the envelope (tests/unit/test_envelope.py). The one-PWM-period delay between the current loop's output and the applied voltage is
kept in the plant state (see :mod:`hil.plant.system`).
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def limit_voltage(v_d: float, v_q: float, v_max: float) -> tuple[float, float, bool]:
    """Scale (v_d, v_q) back onto the circle |v| <= v_max along its direction. Returns (vd, vq, limited)."""
    mag2 = v_d * v_d + v_q * v_q
    if mag2 <= v_max * v_max:
        return v_d, v_q, False
    k = v_max / math.sqrt(mag2)
    return v_d * k, v_q * k, True
