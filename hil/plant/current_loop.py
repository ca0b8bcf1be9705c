"""The inverter firmware's dq current PI: decoupling feed-forward, anti-windup by presetting.

Gains by pole-zero cancellation from the *nominal* machine: Kp = wc*L, Ki = wc*Rs, so the closed current
loop is first order with bandwidth wc (default 2*pi*500 rad/s). The firmware keeps nominal parameters
when the true machine drifts (scenario parameter events). The decoupling feed-forward uses the references,
not the measured currents: with one PWM period of delay, a feed-forward of measured currents at high speed
(we Ts = 0.42 rad at 10 000 rpm) turns the cross-coupling into a delayed positive feedback that parked the
loop on the voltage limit 4 % off its reference in braking.

Anti-windup: freezing the integrators while the voltage was cut (the clamping this replaces) left them short
of the step's resistive drop Rs*delta_i, which they then made up with the PI's own L/Rs = 7 ms time constant
(2 A still missing 5 ms after a 125 A step). While limited, the integrators are preset to the reference's
steady drop Rs0*i* instead. Unlimited, the loop is unchanged (the small-signal model in hil.analysis.linear
holds as it was).
"""

from __future__ import annotations

import math

from numba import njit

from hil.plant.inverter import limit_voltage


def pi_gains(rs: float, ld: float, lq: float, bandwidth_hz: float,
             ts: float | None = None) -> tuple[float, float, float, float]:
    """(kp_d, ki_d, kp_q, ki_q) for a first-order closed loop of the given bandwidth.

    With the loop's sample time ``ts`` the zero cancels the *discrete* winding pole exp(-Rs ts / L)
    exactly (ki = kp (exp(Rs ts / L) - 1) / ts, 0.7 % above wc Rs here): the continuous ki = wc Rs leaves a
    near-cancelled pole-zero pair whose slow L/Rs = 7 ms mode carried 1.4 % of every current step (2 A after
    5 ms of a 125 A step).
    """
    wc = 2.0 * math.pi * bandwidth_hz
    if ts is None:
        return wc * ld, wc * rs, wc * lq, wc * rs
    return (wc * ld, wc * ld * math.expm1(rs * ts / ld) / ts, wc * lq, wc * lq * math.expm1(rs * ts / lq) / ts)


@njit(cache=True)
def current_pi_step(id_ref: float, iq_ref: float, i_d: float, i_q: float, w_e: float,
                    integ_d: float, integ_q: float,
                    kp_d: float, ki_d: float, kp_q: float, ki_q: float,
                    rs0: float, ld0: float, lq0: float, flux0: float, decouple: bool,
                    v_max: float, ts: float) -> tuple[float, float, float, float, bool]:
    """One current-loop step. Returns (vd, vq, integ_d, integ_q, voltage_limited)."""
    e_d = id_ref - i_d
    e_q = iq_ref - i_q
    ff_d = 0.0
    ff_q = 0.0
    if decouple:
        ff_d = -w_e * lq0 * iq_ref
        ff_q = w_e * (ld0 * id_ref + flux0)
    new_d = integ_d + ki_d * ts * e_d
    new_q = integ_q + ki_q * ts * e_q
    vd_u = kp_d * e_d + new_d + ff_d
    vq_u = kp_q * e_q + new_q + ff_q
    vd, vq, limited = limit_voltage(vd_u, vq_u, v_max)
    if limited:
        # anti-windup: while the voltage is cut, the integrators hold the reference's steady resistive
        # drop (what they settle at with a nominal machine) instead of freezing where the step found them
        new_d = rs0 * id_ref
        new_q = rs0 * iq_ref
    return vd, vq, new_d, new_q, limited
