"""The traction battery: open-circuit voltage over state of charge and an internal resistance (R-int model).

    Vdc = OCV(SOC) - R I,        P = Vdc I   (P: the power the DC link draws, discharge > 0)
    =>  I = (OCV - sqrt(OCV^2 - 4 R P)) / (2 R)          (the root with Vdc > OCV/2)
    SOC = soc0 - (integral of I dt) / Q

OCV(SOC) is the pack's curve on a uniform SOC grid (the configured breakpoints resampled when the drive
record is built, :func:`hil.plant.system.drive_record`), so a lookup is one index, no search. A demand beyond
the pack's maximum power OCV^2 / (4 R) cannot be met: the current stops at OCV / (2 R) (the inverter
firmware's power limit from the BMS's current limits keeps a run well away from it). With ``battery`` off the
DC link is a stiff laboratory supply at ``vmax * sqrt(3)`` (the bench; scenario Vdc events set it).
"""

from __future__ import annotations

import math

from numba import njit

SQRT3 = math.sqrt(3.0)


@njit(cache=True)
def ocv(d, soc):  # noqa: ANN001, ANN201
    """The pack's open-circuit voltage at ``soc`` (linear between the grid points, held beyond 0 and 1)."""
    n = d.ocv.shape[0] - 1
    s = min(max(soc, 0.0), 1.0) * n
    k = min(int(s), n - 1)
    f = s - k
    return d.ocv[k] * (1.0 - f) + d.ocv[k + 1] * f


@njit(cache=True)
def battery_current(v_oc, r, p):  # noqa: ANN001, ANN201
    """The battery current that delivers the power ``p`` at its terminals [A] (discharge > 0)."""
    if r <= 0.0:
        return p / v_oc
    disc = v_oc * v_oc - 4.0 * r * p
    if disc <= 0.0:
        return v_oc / (2.0 * r)
    return 2.0 * p / (v_oc + math.sqrt(disc))  # the same root, without cancellation at small p


@njit(cache=True)
def soc(d, q_drawn):  # noqa: ANN001, ANN201
    """State of charge after drawing ``q_drawn`` [A*s] from a pack that started at ``soc0``."""
    return d.soc0 - q_drawn / d.q_as


@njit(cache=True)
def source_voltage(d, q_drawn, i_bat):  # noqa: ANN001, ANN201
    """The DC-link voltage: the battery's terminals at the last current, or the stiff supply."""
    if d.battery > 0.5:
        return ocv(d, soc(d, q_drawn)) - d.r_bat * i_bat
    return d.vmax * SQRT3


@njit(cache=True)
def power_limited_torque(d, t_ref, w, vdc):  # noqa: ANN001, ANN201
    """The torque request inside the battery's discharge and charge current limits at this DC voltage.

    The BMS's limits become mechanical power limits |T w| <= Vdc I_lim (the losses are not counted, so the
    battery current can exceed the limit by the loss share); without a battery the request is unchanged."""
    if d.battery < 0.5 or abs(w) < 1.0:
        return t_ref
    p = t_ref * w
    if p > vdc * d.i_dis_max:
        return vdc * d.i_dis_max / w
    if p < -vdc * d.i_chg_max:
        return -vdc * d.i_chg_max / w
    return t_ref
