"""The machine's torque-speed envelope and the current references that reach it (MTPA, field weakening).

Steady state in the rotor frame (motor convention, Rs included), electrical speed we:

    vd = Rs id - we Lq iq,      vq = Rs iq + we (Ld id + flux),      vd^2 + vq^2 <= V^2,   id^2 + iq^2 <= I^2
    T  = 1.5 p (flux + (Ld - Lq) id) iq

For a given id the voltage circle bounds iq to the roots of a quadratic; the largest torque of a sign is
the best id on [-I, 0] (a coarse scan, then a golden-section refinement). A torque request below that is met
at its MTPA point (id = 0 when Ld = Lq; the reluctance-torque optimum when Ld < Lq) if the voltage allows,
otherwise on the voltage boundary with the least field-weakening current that gives the torque (bisection).
The inverter firmware calls :func:`current_refs` (from the measured speed and DC link); the speed controllers
clamp their output with :func:`iq_limits` (the same envelope, in iq-equivalent amperes T / Kt).
"""

from __future__ import annotations

import math

from numba import njit

N_SCAN = 48
N_REFINE = 40
N_BISECT = 48
GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)


@njit(cache=True)
def iq_voltage_bounds(i_d, we, v, rs, ld, lq, flux):  # noqa: ANN001, ANN201
    """(lo, hi, feasible): the iq interval that the voltage circle of radius v allows at this id."""
    a = (we * lq) ** 2 + rs * rs
    psi_d = ld * i_d + flux
    b = 2.0 * rs * we * (psi_d - lq * i_d)
    c = (rs * i_d) ** 2 + (we * psi_d) ** 2 - v * v
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return 0.0, 0.0, False
    r = math.sqrt(disc)
    return (-b - r) / (2.0 * a), (-b + r) / (2.0 * a), True


@njit(cache=True)
def torque_at(i_d, iq, flux, ld, lq, pp):  # noqa: ANN001, ANN201
    return 1.5 * pp * (flux + (ld - lq) * i_d) * iq


@njit(cache=True)
def edge_iq(i_d, sign, we, v, imax, rs, ld, lq, flux):  # noqa: ANN001, ANN201
    """(iq, feasible): the iq of the given sign at the edge of both limits for this id."""
    lo, hi, ok = iq_voltage_bounds(i_d, we, v, rs, ld, lq, flux)
    room = math.sqrt(max(imax * imax - i_d * i_d, 0.0))
    if sign > 0.0:
        iq = min(hi, room)
        return iq, ok and iq >= 0.0 and iq >= lo
    iq = max(lo, -room)
    return iq, ok and iq <= 0.0 and iq <= hi


@njit(cache=True)
def _edge_torque(i_d, sign, we, v, imax, rs, ld, lq, flux, pp):  # noqa: ANN001, ANN201
    """|T| at the edge for this id, or -1 where this id admits no current of that sign."""
    iq, ok = edge_iq(i_d, sign, we, v, imax, rs, ld, lq, flux)
    if not ok:
        return -1.0
    return sign * torque_at(i_d, iq, flux, ld, lq, pp)


@njit(cache=True)
def max_torque(sign, we, v, imax, rs, ld, lq, flux, pp):  # noqa: ANN001, ANN201
    """(|T| max, id at it) of the given sign (+1 motoring, -1 braking) at electrical speed we."""
    best_t = -1.0
    best_i = 0
    step = imax / N_SCAN
    for k in range(N_SCAN + 1):
        t = _edge_torque(-k * step, sign, we, v, imax, rs, ld, lq, flux, pp)
        if t > best_t:
            best_t = t
            best_i = k
    a = -min(best_i + 1, N_SCAN) * step
    b = -max(best_i - 1, 0) * step
    x1 = b - GOLDEN * (b - a)
    x2 = a + GOLDEN * (b - a)
    f1 = _edge_torque(x1, sign, we, v, imax, rs, ld, lq, flux, pp)
    f2 = _edge_torque(x2, sign, we, v, imax, rs, ld, lq, flux, pp)
    for _ in range(N_REFINE):
        if f1 > f2:
            b = x2
            x2 = x1
            f2 = f1
            x1 = b - GOLDEN * (b - a)
            f1 = _edge_torque(x1, sign, we, v, imax, rs, ld, lq, flux, pp)
        else:
            a = x1
            x1 = x2
            f1 = f2
            x2 = a + GOLDEN * (b - a)
            f2 = _edge_torque(x2, sign, we, v, imax, rs, ld, lq, flux, pp)
    x = 0.5 * (a + b)
    t = _edge_torque(x, sign, we, v, imax, rs, ld, lq, flux, pp)
    if best_t > t:
        return best_t, -best_i * step
    return t, x


@njit(cache=True)
def mtpa_id(iq, ld, lq, flux):  # noqa: ANN001, ANN201
    """The MTPA d-axis current for a q-axis current (0 for Ld = Lq; negative for Ld < Lq)."""
    dl = lq - ld
    if abs(dl) < 1e-12:
        return 0.0
    return (flux - math.sqrt(flux * flux + 4.0 * dl * dl * iq * iq)) / (2.0 * dl)


@njit(cache=True)
def _mtpa_point(t_abs, sign, imax, ld, lq, flux, pp):  # noqa: ANN001, ANN201
    """(id, iq) on the MTPA curve giving |T| = t_abs with iq of the given sign."""
    lo = 0.0
    hi = imax
    for _ in range(N_BISECT):
        mid = 0.5 * (lo + hi)
        if torque_at(mtpa_id(mid, ld, lq, flux), mid, flux, ld, lq, pp) < t_abs:
            lo = mid
        else:
            hi = mid
    iq = 0.5 * (lo + hi)
    return mtpa_id(iq, ld, lq, flux), sign * iq


@njit(cache=True)
def current_refs(t_ref, we, v, imax, rs, ld, lq, flux, pp):  # noqa: ANN001, ANN201
    """(id*, iq*) that give the torque t_ref at we inside the envelope (its edge if t_ref is beyond it).

    The same numbers as :func:`current_refs_searched`, without its search for the envelope's edge where the
    request is below the edge torque at id = 0 (the search's first point, so below its result too) and
    its MTPA point is inside the voltage limit: the search's result is not used then."""
    sign = 1.0 if t_ref >= 0.0 else -1.0
    t_abs = abs(t_ref)
    if t_abs < _edge_torque(0.0, sign, we, v, imax, rs, ld, lq, flux, pp):
        i_d, iq = _mtpa_point(t_abs, sign, imax, ld, lq, flux, pp)
        lo, hi, ok = iq_voltage_bounds(i_d, we, v, rs, ld, lq, flux)
        if ok and lo <= iq <= hi:
            return i_d, iq
    return current_refs_searched(t_ref, we, v, imax, rs, ld, lq, flux, pp)


@njit(cache=True)
def current_refs_searched(t_ref, we, v, imax, rs, ld, lq, flux, pp):  # noqa: ANN001, ANN201
    """:func:`current_refs` by the envelope's edge first (the reference its shortcut is tested against)."""
    sign = 1.0 if t_ref >= 0.0 else -1.0
    t_abs = abs(t_ref)
    t_max, id_max = max_torque(sign, we, v, imax, rs, ld, lq, flux, pp)
    if t_abs >= t_max:
        if t_max < 0.0:  # no current of this sign is feasible: the least back-EMF the limits allow
            return -imax, 0.0
        return id_max, edge_iq(id_max, sign, we, v, imax, rs, ld, lq, flux)[0]
    i_d, iq = _mtpa_point(t_abs, sign, imax, ld, lq, flux, pp)
    lo, hi, ok = iq_voltage_bounds(i_d, we, v, rs, ld, lq, flux)
    if ok and lo <= iq <= hi:
        return i_d, iq
    # field weakening: the least negative id in [id_max, id_mtpa] whose voltage edge still gives t_abs
    a = id_max  # gives at least t_abs
    b = i_d  # does not
    for _ in range(N_BISECT):
        mid = 0.5 * (a + b)
        if _edge_torque(mid, sign, we, v, 1e9, rs, ld, lq, flux, pp) >= t_abs:
            a = mid
        else:
            b = mid
    return a, t_ref / (1.5 * pp * (flux + (ld - lq) * a))


#: the voltage headroom [A of iq] at full current and id = 0 beyond which :func:`edge_torque` skips the search
CURRENT_LIMITED_HEADROOM_A = 1e-3


@njit(cache=True)
def edge_torque(sign, we, v, imax, rs, ld, lq, flux, pp):  # noqa: ANN001, ANN201
    """The torque of :func:`max_torque` (bit for bit), without its search where its answer is known: a surface
    machine (Ld = Lq) whose voltage circle at id = 0 leaves room beyond the full current of that sign. Its
    torque is then largest at id = 0 (any id < 0 leaves less than the full current for iq), where the scan
    starts; the refinement then only closes in on id = 0, and the search returns that torque. Below base
    speed (and at standstill, which the controllers' limit memo does not keep) that is most of a drive
    cycle's cycles."""
    if ld == lq:
        lo, hi, ok = iq_voltage_bounds(0.0, we, v, rs, ld, lq, flux)
        if ok and (hi > imax + CURRENT_LIMITED_HEADROOM_A if sign > 0.0 else lo < -imax - CURRENT_LIMITED_HEADROOM_A):
            return _edge_torque(0.0, sign, we, v, imax, rs, ld, lq, flux, pp)
    return max_torque(sign, we, v, imax, rs, ld, lq, flux, pp)[0]


@njit(cache=True)
def iq_limits(w_mech, v, imax, rs, ld, lq, flux, pp):  # noqa: ANN001, ANN201
    """(lo, hi) of the torque request in iq-equivalent amperes T / (1.5 p flux) at mechanical speed w."""
    we = pp * w_mech
    kt = 1.5 * pp * flux
    t_mot = edge_torque(1.0, we, v, imax, rs, ld, lq, flux, pp)
    t_brk = edge_torque(-1.0, we, v, imax, rs, ld, lq, flux, pp)
    return -max(t_brk, 0.0) / kt, max(t_mot, 0.0) / kt


@njit(cache=True)
def iq_limits_searched(w_mech, v, imax, rs, ld, lq, flux, pp):  # noqa: ANN001, ANN201
    """:func:`iq_limits` by the full search on both sides (the reference its shortcut is tested against)."""
    we = pp * w_mech
    kt = 1.5 * pp * flux
    t_mot, _ = max_torque(1.0, we, v, imax, rs, ld, lq, flux, pp)
    t_brk, _ = max_torque(-1.0, we, v, imax, rs, ld, lq, flux, pp)
    return -max(t_brk, 0.0) / kt, max(t_mot, 0.0) / kt
