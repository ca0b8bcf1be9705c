"""The inverter firmware's dq current PI: decoupling feed-forward, anti-windup by clamping.

Gains by pole-zero cancellation from the *nominal* machine: Kp = wc*L, Ki = wc*Rs, so the closed current
loop is first order with bandwidth wc (default 2*pi*500 rad/s). The firmware keeps nominal parameters
when the true machine drifts (scenario parameter events).
"""

from __future__ import annotations

import math

from numba import njit

from hil.plant.inverter import limit_voltage


def pi_gains(rs: float, ld: float, lq: float, bandwidth_hz: float) -> tuple[float, float, float, float]:
    """(kp_d, ki_d, kp_q, ki_q) for a first-order closed loop of the given bandwidth."""
    wc = 2.0 * math.pi * bandwidth_hz
    return wc * ld, wc * rs, wc * lq, wc * rs


@njit(cache=True)
def current_pi_step(id_ref: float, iq_ref: float, i_d: float, i_q: float, w_e: float,
                    integ_d: float, integ_q: float,
                    kp_d: float, ki_d: float, kp_q: float, ki_q: float,
                    ld0: float, lq0: float, flux0: float, decouple: bool,
                    v_max: float, ts: float) -> tuple[float, float, float, float, bool]:
    """One current-loop step. Returns (vd, vq, integ_d, integ_q, voltage_limited)."""
    e_d = id_ref - i_d
    e_q = iq_ref - i_q
    ff_d = 0.0
    ff_q = 0.0
    if decouple:
        ff_d = -w_e * lq0 * i_q
        ff_q = w_e * (ld0 * i_d + flux0)
    new_d = integ_d + ki_d * ts * e_d
    new_q = integ_q + ki_q * ts * e_q
    vd_u = kp_d * e_d + new_d + ff_d
    vq_u = kp_q * e_q + new_q + ff_q
    vd, vq, limited = limit_voltage(vd_u, vq_u, v_max)
    # clamping: an axis whose output was cut keeps its integrator if integrating would push further
    if vd != vd_u and (vd_u - vd) * e_d > 0.0:
        new_d = integ_d
    if vq != vq_u and (vq_u - vq) * e_q > 0.0:
        new_q = integ_q
    return vd, vq, new_d, new_q, limited
