"""The plant composed: inverter + current loop + PMSM + shaft + (bench or vehicle) load.

One call of :meth:`Plant.step_cycle` advances one CAN cycle (1 ms by default) under a latched current
command: ``cycle/current_loop`` current-loop steps (10 kHz), each applying the *previous* step's voltage
(one PWM period of delay) over ``substep/current_loop`` exact electrical substeps (20 kHz).

The numeric work is one numba kernel over flat float arrays (parameters ``p``, state ``x``) whose slots are
named by the module constants below; the Python class is a thin typed wrapper.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hil.config import PlantConfig
from hil.plant.current_loop import current_pi_step, pi_gains
from hil.plant.mechanics import shaft_step
from hil.plant.motor import electrical_step, torque
from hil.plant.vehicle import road_load_torque

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)

# parameter slots
(P_RS, P_LD, P_LQ, P_FLUX, P_PP, P_J, P_B, P_VMAX, P_IMAX, P_KPD, P_KID, P_KPQ, P_KIQ, P_LD0, P_LQ0,
 P_FLUX0, P_DECOUPLE, P_TS_CUR, P_H_SUB, P_N_CUR, P_N_SUB, P_VEHICLE, P_MASS, P_CR, P_CD, P_AREA, P_RHO,
 P_G, P_RW, P_GEAR, P_ETA, P_J_REFL, NP) = range(33)

# state slots
(X_ID, X_IQ, X_W, X_VD, X_VQ, X_INTEG_D, X_INTEG_Q, X_TE, X_TL, X_VLIM, X_E_IN, X_E_CU, X_E_SHAFT,
 X_E_FRICTION, X_E_LOAD, X_T, NX) = range(17)


@njit(cache=True)
def run_cycle(x: np.ndarray, p: np.ndarray, iq_ref: float, id_ref: float, enabled: bool,
              tl_bench: float, grade_pct: float) -> None:
    """Advance the plant state ``x`` in place by one CAN cycle."""
    n_cur = int(p[P_N_CUR])
    n_sub = int(p[P_N_SUB])
    h = p[P_H_SUB]
    rs = p[P_RS]
    ld = p[P_LD]
    lq = p[P_LQ]
    flux = p[P_FLUX]
    pp = p[P_PP]
    j_total = p[P_J] + p[P_J_REFL]
    b = p[P_B]
    imax = p[P_IMAX]
    vehicle = p[P_VEHICLE] > 0.5
    # the inverter limits its current reference to the peak current (magnitude, d first)
    idr = min(max(id_ref, -imax), imax)
    room = math.sqrt(max(imax * imax - idr * idr, 0.0))
    iqr = min(max(iq_ref, -room), room)

    i_d = x[X_ID]
    i_q = x[X_IQ]
    w = x[X_W]
    vd_app = x[X_VD]
    vq_app = x[X_VQ]
    integ_d = x[X_INTEG_D]
    integ_q = x[X_INTEG_Q]
    te_sum = 0.0
    tl_sum = 0.0
    n_lim = 0
    for _n in range(n_cur):
        if enabled:
            vd_new, vq_new, integ_d, integ_q, lim = current_pi_step(
                idr, iqr, i_d, i_q, pp * w, integ_d, integ_q,
                p[P_KPD], p[P_KID], p[P_KPQ], p[P_KIQ], p[P_LD0], p[P_LQ0], p[P_FLUX0],
                p[P_DECOUPLE] > 0.5, p[P_VMAX], p[P_TS_CUR])
            if lim:
                n_lim += 1
        else:
            vd_new = 0.0
            vq_new = 0.0
            integ_d = 0.0
            integ_q = 0.0
        for _s in range(n_sub):
            if vehicle:
                tl = road_load_torque(w, grade_pct, p[P_MASS], p[P_CR], p[P_CD], p[P_AREA], p[P_RHO],
                                      p[P_G], p[P_RW], p[P_GEAR], p[P_ETA])
            else:
                tl = tl_bench
            if enabled:
                id1, iq1 = electrical_step(i_d, i_q, vd_app, vq_app, pp * w, rs, ld, lq, flux, h)
            else:
                # gate block: with the back-EMF below Vdc no current flows
                id1 = 0.0
                iq1 = 0.0
            te = 0.5 * (torque(i_d, i_q, flux, ld, lq, pp) + torque(id1, iq1, flux, ld, lq, pp))
            w1 = shaft_step(w, te - tl, j_total, b, h)
            w_avg = 0.5 * (w + w1)
            x[X_E_IN] += 1.5 * h * 0.5 * (vd_app * (i_d + id1) + vq_app * (i_q + iq1))
            x[X_E_CU] += 1.5 * rs * h * 0.5 * (i_d * i_d + i_q * i_q + id1 * id1 + iq1 * iq1)
            x[X_E_SHAFT] += te * w_avg * h
            x[X_E_FRICTION] += b * w_avg * w_avg * h
            x[X_E_LOAD] += tl * w_avg * h
            te_sum += te
            tl_sum += tl
            i_d = id1
            i_q = iq1
            w = w1
        vd_app = vd_new
        vq_app = vq_new
    x[X_ID] = i_d
    x[X_IQ] = i_q
    x[X_W] = w
    x[X_VD] = vd_app
    x[X_VQ] = vq_app
    x[X_INTEG_D] = integ_d
    x[X_INTEG_Q] = integ_q
    x[X_TE] = te_sum / (n_cur * n_sub)
    x[X_TL] = tl_sum / (n_cur * n_sub)
    x[X_VLIM] = n_lim / n_cur
    x[X_T] += n_cur * n_sub * h


class Plant:
    """The emulated power world. ``load`` is ``"bench"`` (torque profile) or ``"vehicle"`` (road load)."""

    def __init__(self, cfg: PlantConfig, load: str = "bench") -> None:
        if load not in ("bench", "vehicle"):
            raise ValueError(f"load must be 'bench' or 'vehicle', not {load!r}")
        self.cfg = cfg
        self.load = load
        m, mech, inv, cl, sim, veh = (cfg.motor, cfg.mechanics, cfg.inverter, cfg.current_loop,
                                      cfg.simulation, cfg.vehicle)
        p = np.zeros(NP)
        p[P_RS], p[P_LD], p[P_LQ], p[P_FLUX], p[P_PP] = m.rs_ohm, m.ld_h, m.lq_h, m.flux_wb, m.pole_pairs
        p[P_J], p[P_B] = mech.inertia_kgm2, mech.friction_nms_per_rad
        p[P_VMAX], p[P_IMAX] = inv.v_max, inv.i_max_a
        p[P_KPD], p[P_KID], p[P_KPQ], p[P_KIQ] = pi_gains(m.rs_ohm, m.ld_h, m.lq_h, cl.bandwidth_hz)
        p[P_LD0], p[P_LQ0], p[P_FLUX0] = m.ld_h, m.lq_h, m.flux_wb
        p[P_DECOUPLE] = 1.0 if cl.decoupling else 0.0
        p[P_TS_CUR] = 1.0 / cl.rate_hz
        p[P_H_SUB] = 1.0 / sim.substep_hz
        p[P_N_CUR] = round(cl.rate_hz / sim.cycle_hz)
        p[P_N_SUB] = round(sim.substep_hz / cl.rate_hz)
        p[P_VEHICLE] = 1.0 if load == "vehicle" else 0.0
        p[P_MASS], p[P_CR], p[P_CD], p[P_AREA] = (veh.mass_kg, veh.rolling_coeff, veh.drag_coeff,
                                                  veh.frontal_area_m2)
        p[P_RHO], p[P_G], p[P_RW], p[P_GEAR], p[P_ETA] = (veh.air_density_kgm3, veh.gravity_ms2,
                                                           veh.wheel_radius_m, veh.gear_ratio,
                                                           veh.gear_efficiency)
        p[P_J_REFL] = veh.reflected_inertia if load == "vehicle" else 0.0
        self.p = p
        self.x = np.zeros(NX)
        self.cycle_s = 1.0 / sim.cycle_hz

    # ------------------------------------------------------------------ stepping
    def step_cycle(self, iq_ref: float, id_ref: float = 0.0, enabled: bool = True,
                   load_torque_nm: float = 0.0, grade_pct: float = 0.0) -> None:
        """Advance one cycle with the latched current command."""
        run_cycle(self.x, self.p, iq_ref, id_ref, enabled, load_torque_nm, grade_pct)

    def set_params(self, *, inertia_kgm2: float | None = None, rs_ohm: float | None = None,
                   flux_wb: float | None = None, vdc_v: float | None = None) -> None:
        """Change the true machine (the current loop keeps its nominal gains)."""
        if inertia_kgm2 is not None:
            self.p[P_J] = inertia_kgm2
        if rs_ohm is not None:
            self.p[P_RS] = rs_ohm
        if flux_wb is not None:
            self.p[P_FLUX] = flux_wb
        if vdc_v is not None:
            self.p[P_VMAX] = vdc_v / math.sqrt(3.0)

    # ------------------------------------------------------------------ sensing
    @property
    def speed_rad_s(self) -> float:
        return float(self.x[X_W])

    @property
    def speed_rpm(self) -> float:
        return float(self.x[X_W]) * RPM_PER_RAD_S

    @property
    def i_d(self) -> float:
        return float(self.x[X_ID])

    @property
    def i_q(self) -> float:
        return float(self.x[X_IQ])

    @property
    def torque_nm(self) -> float:
        """Mean electromagnetic torque over the last cycle."""
        return float(self.x[X_TE])

    @property
    def load_nm(self) -> float:
        """Mean load torque at the shaft over the last cycle."""
        return float(self.x[X_TL])

    @property
    def voltage_limited(self) -> float:
        """Share of the last cycle's current-loop steps that hit the voltage limit (0..1)."""
        return float(self.x[X_VLIM])

    @property
    def vdc_v(self) -> float:
        """The true DC-link voltage (scenario events can sag it)."""
        return float(self.p[P_VMAX]) * math.sqrt(3.0)

    @property
    def vehicle_speed_kmh(self) -> float:
        veh = self.cfg.vehicle
        return float(self.x[X_W]) * veh.wheel_radius_m / veh.gear_ratio * 3.6

    @property
    def inertia(self) -> float:
        return float(self.p[P_J] + self.p[P_J_REFL])

    @property
    def friction(self) -> float:
        return float(self.p[P_B])

    def energies(self) -> dict[str, float]:
        """Integrated energies [J] since start: electrical in, copper, shaft, friction, load."""
        x = self.x
        return {"electrical_in": float(x[X_E_IN]), "copper": float(x[X_E_CU]),
                "shaft": float(x[X_E_SHAFT]), "friction": float(x[X_E_FRICTION]),
                "load": float(x[X_E_LOAD])}
