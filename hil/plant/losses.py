"""The drive's losses besides the windings' copper (which the dq model has in Rs): parametric, per substep.

Inverter (two-level, three phases, sinusoidal phase current of amplitude I = |i_dq|, amplitude-invariant
Park transform; method of Graovac & Puerschel, Infineon AN 2009-01 "IGBT power losses calculation using the
data-sheet parameters", with the switch and its diode lumped into one device of threshold V0 and slope r):

    conduction   P_c  = 3 (V0 * 2I/pi + r * I^2/2)               (one device of each leg conducts)
    switching    P_sw = 3 f_sw E_sw (2I/pi) / I_ref * (Vdc / V_ref)   (E_sw = E_on + E_off + E_rr at I_ref, V_ref)

Machine iron (Steinmetz-type separation into hysteresis and eddy currents: the no-load iron loss of the
magnet's field, scaled with the d-axis flux linkage psi_d = Ld id + flux, so field weakening lowers it):

    P_fe = (k_h f_e + k_e f_e^2) (psi_d / flux_ref)^2,     f_e = p w / (2 pi)

The q axis's armature reaction Lq iq is left out: this machine is linear (no saturation) and Lq iq reaches
0.9 Wb at 250 A, six times the magnet's 0.145 Wb; a flux-magnitude scaling would make the iron loss at full
current 37 times the no-load loss, which no real core (it saturates) shows.

Both are real power sinks of the simulation: the DC link supplies them on top of the machine's terminal
power (the iron loss through the core-loss branch in parallel with the terminals; the current loop
regulates the torque-producing current, so the torque is that of the dq model). The parameters and their
sources are in config/plant.yaml (``losses``).
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def inverter_loss(d, i_d, i_q, vdc):  # noqa: ANN001, ANN201
    """Conduction + switching loss [W] at the dq current (i_d, i_q) and DC voltage ``vdc``."""
    amp = math.sqrt(i_d * i_d + i_q * i_q)
    mean_abs = 2.0 * amp / math.pi
    conduction = 3.0 * (d.inv_v0 * mean_abs + d.inv_r * 0.5 * amp * amp)
    switching = 3.0 * d.f_sw * d.inv_esw * mean_abs / d.inv_iref * (vdc / d.inv_vref)
    return conduction + switching


@njit(cache=True)
def iron_loss(d, i_d, w_mech, ld, flux, pp):  # noqa: ANN001, ANN201
    """Iron loss [W] at electrical frequency p w / 2 pi and the d-axis flux linkage Ld i_d + flux."""
    f_e = abs(pp * w_mech) / (2.0 * math.pi)
    psi_d = ld * i_d + flux
    return (d.fe_kh * f_e + d.fe_ke * f_e * f_e) * (psi_d * psi_d) / (d.fe_flux_ref * d.fe_flux_ref)
