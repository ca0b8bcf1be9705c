"""dq model of the PMSM: the exact electrical step and the electromagnetic torque.

    Ld did/dt = vd - Rs id + we Lq iq
    Lq diq/dt = vq - Rs iq - we Ld id - we flux

With the electrical speed ``we`` and the voltages held over a substep of length ``h`` the system is linear,
``x' = A x + b``, and is stepped exactly: ``x(h) = Phi x + A^-1 (Phi - I) b`` with ``Phi = exp(A h)`` in
closed form for a 2x2 matrix. Ld != Lq (IPMSM) is supported.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, fastmath=False)
def winding_decay(rs: float, ld: float, lq: float, h: float) -> tuple[float, float, float, float]:
    """(a11, a22, mu, exp(mu h)): the part of :func:`electrical_step`'s matrix that does not depend on the
    speed, for a kernel that steps the same machine over many substeps (two divisions and an exponential
    a substep saved; the same numbers)."""
    a11 = -rs / ld
    a22 = -rs / lq
    mu = 0.5 * (a11 + a22)
    return a11, a22, mu, math.exp(mu * h)


@njit(cache=True, fastmath=False)
def electrical_step(i_d: float, i_q: float, v_d: float, v_q: float, w_e: float,
                    rs: float, ld: float, lq: float, flux: float, h: float) -> tuple[float, float]:
    """Advance the dq currents by ``h`` seconds exactly (zero-order hold on v and w_e)."""
    return electrical_step_decayed(i_d, i_q, v_d, v_q, w_e, ld, lq, flux, h, winding_decay(rs, ld, lq, h))


@njit(cache=True, fastmath=False)
def electrical_step_decayed(i_d: float, i_q: float, v_d: float, v_q: float, w_e: float, ld: float, lq: float,
                            flux: float, h: float, decay: tuple[float, float, float, float]) -> tuple[float, float]:
    """:func:`electrical_step` with the machine's :func:`winding_decay` for this ``h`` computed already."""
    a11, a22, mu, em = decay
    a12 = w_e * lq / ld
    a21 = -w_e * ld / lq
    b1 = v_d / ld
    b2 = (v_q - w_e * flux) / lq
    det = a11 * a22 - a12 * a21
    q2 = mu * mu - det
    if q2 < -1e-12:
        w = math.sqrt(-q2)
        c = math.cos(w * h)
        sn = math.sin(w * h) / w
    elif q2 > 1e-12:
        w = math.sqrt(q2)
        c = math.cosh(w * h)
        sn = math.sinh(w * h) / w
    else:
        c = 1.0
        sn = h
    p11 = em * (c + sn * (a11 - mu))
    p12 = em * sn * a12
    p21 = em * sn * a21
    p22 = em * (c + sn * (a22 - mu))
    # forced response: A^-1 (Phi - I) b
    f1 = (p11 - 1.0) * b1 + p12 * b2
    f2 = p21 * b1 + (p22 - 1.0) * b2
    g1 = (a22 * f1 - a12 * f2) / det
    g2 = (-a21 * f1 + a11 * f2) / det
    return p11 * i_d + p12 * i_q + g1, p21 * i_d + p22 * i_q + g2


@njit(cache=True)
def torque(i_d: float, i_q: float, flux: float, ld: float, lq: float, pole_pairs: float) -> float:
    """Electromagnetic torque Te = 1.5 p (flux iq + (Ld - Lq) id iq)  [N*m]."""
    return 1.5 * pole_pairs * (flux * i_q + (ld - lq) * i_d * i_q)
