"""The plant composed: inverter + current loop + PMSM + shaft + a registered load model (bench, vehicle, ...).

One call of :meth:`Plant.step_cycle` advances one CAN cycle (1 ms by default) under a latched current
command: ``cycle/current_loop`` current-loop steps (10 kHz), each applying the *previous* step's voltage
(one PWM period of delay) over ``substep/current_loop`` exact electrical substeps (20 kHz).

The numeric work is one numba kernel, :func:`run_cycle`, over named parameter groups (one-record structured
arrays: the true machine, the inverter and its firmware, the load model's own group; :mod:`hil.plant.params`,
:mod:`hil.plant.loads`) and a flat state vector ``x`` whose slots are named by the module constants below.
Other numba code (a compiled lock-step loop) can call :func:`run_cycle` directly; the Python class is a thin
typed wrapper.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from hil.config import PlantConfig
from hil.plant import state
from hil.plant.battery import SQRT3, battery_current, ocv, power_limited_torque, soc, source_voltage
from hil.plant.current_loop import current_pi_step, pi_gains
from hil.plant.envelope import current_refs
from hil.plant.loads import NU, U_GRADE, U_TORQUE, load_model, load_step
from hil.plant.losses import inverter_loss, iron_loss
from hil.plant.motor import electrical_step_decayed, torque, winding_decay
from hil.plant.params import DRIVE, MACHINE, N_OCV, record

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)

# state slots (hil.plant.state; re-exported here, where the kernel's callers have always found them)
(X_ID, X_IQ, X_W, X_VD, X_VQ, X_INTEG_D, X_INTEG_Q, X_TE, X_TL, X_VLIM, X_E_IN, X_E_CU, X_E_SHAFT,
 X_E_FRICTION, X_E_LOAD, X_T) = (state.X_ID, state.X_IQ, state.X_W, state.X_VD, state.X_VQ, state.X_INTEG_D,
                                 state.X_INTEG_Q, state.X_TE, state.X_TL, state.X_VLIM, state.X_E_IN,
                                 state.X_E_CU, state.X_E_SHAFT, state.X_E_FRICTION, state.X_E_LOAD, state.X_T)
NX = state.NX


@njit(cache=True)
def run_cycle(x: np.ndarray, machine: np.ndarray, drive: np.ndarray, load: np.ndarray, iq_ref: float,
              id_ref: float, enabled: bool, u: np.ndarray) -> None:
    """Advance the plant state ``x`` in place by one CAN cycle.

    ``machine``, ``drive`` and ``load`` are one-record arrays of the named parameter groups
    (:mod:`hil.plant.params`, the load model's own dtype); ``u`` the scenario's inputs for this cycle.
    The DC link (battery or supply) is stepped with the machine: the firmware's references use its voltage
    at the start of the cycle, the voltage limiter its voltage at each current-loop step.
    """
    m = machine[0]
    d = drive[0]
    lp = load[0]
    n_cur = int(d.n_cur)
    n_sub = int(d.n_sub)
    v_oc = ocv(d, soc(d, x[state.X_Q_BAT])) if d.battery > 0.5 else d.vmax * SQRT3
    vdc = source_voltage(d, x[state.X_Q_BAT], x[state.X_IBAT])
    x[state.X_VDC] = vdc
    idr, iqr = firmware_refs_at(d, x[X_W], dc_vmax(d, x), iq_ref, id_ref)
    decay = winding_decay(m.rs, m.ld, m.lq, d.h_sub)
    integ_d = x[X_INTEG_D]
    integ_q = x[X_INTEG_Q]
    te_sum = 0.0
    tl_sum = 0.0
    n_lim = 0
    for _n in range(n_cur):
        if enabled:
            vd_new, vq_new, integ_d, integ_q, lim = current_pi_step(
                idr, iqr, x[X_ID], x[X_IQ], m.pp * x[X_W], integ_d, integ_q, d.kpd, d.kid, d.kpq, d.kiq,
                d.rs0, d.ld0, d.lq0, d.flux0, d.decouple > 0.5, dc_vmax(d, x), d.ts_cur)
            if lim:
                n_lim += 1
        else:
            vd_new = 0.0
            vq_new = 0.0
            integ_d = 0.0
            integ_q = 0.0
        for _s in range(n_sub):
            te, tl = substep(x, m, d, lp, u, enabled, v_oc, decay)
            te_sum += te
            tl_sum += tl
        x[X_VD] = vd_new
        x[X_VQ] = vq_new
    x[X_INTEG_D] = integ_d
    x[X_INTEG_Q] = integ_q
    x[X_TE] = te_sum / (n_cur * n_sub)
    x[X_TL] = tl_sum / (n_cur * n_sub)
    x[X_VLIM] = n_lim / n_cur
    x[X_T] += n_cur * n_sub * d.h_sub


@njit(cache=True)
def substep(x, m, d, lp, u, enabled, v_oc, decay):  # noqa: ANN001, ANN201
    """One electrical substep: currents (exact, applied voltage held), shaft and load, the energies and
    losses of the substep (trapezoidal in the currents and speed), and the DC source; ``decay`` the machine's
    :func:`~hil.plant.motor.winding_decay` for the substep. Returns (Te, TL)."""
    h = d.h_sub
    i_d = x[X_ID]
    i_q = x[X_IQ]
    w = x[X_W]
    vd_app = x[X_VD]
    vq_app = x[X_VQ]
    if enabled:
        id1, iq1 = electrical_step_decayed(i_d, i_q, vd_app, vq_app, m.pp * w, m.ld, m.lq, m.flux, h, decay)
        p_term = 1.5 * 0.5 * (vd_app * (i_d + id1) + vq_app * (i_q + iq1))
        e_term = p_term * h
    else:
        # gate block: with the back-EMF below Vdc no current flows; the windings' magnetic energy goes
        # back to the DC link through the freewheeling diodes
        id1 = 0.0
        iq1 = 0.0
        e_term = -magnetic_energy(i_d, i_q, m.ld, m.lq)
    te = 0.5 * (torque(i_d, i_q, m.flux, m.ld, m.lq, m.pp) + torque(id1, iq1, m.flux, m.ld, m.lq, m.pp))
    w1, tl = load_step(lp, w, te, u, m.j, m.b, h, x)
    w_avg = 0.5 * (w + w1)
    x[X_E_IN] += e_term
    x[X_E_CU] += 1.5 * m.rs * h * 0.5 * (i_d * i_d + i_q * i_q + id1 * id1 + iq1 * iq1)
    x[X_E_SHAFT] += te * w_avg * h
    x[X_E_FRICTION] += m.b * w_avg * w_avg * h
    id_m = 0.5 * (i_d + id1)
    iq_m = 0.5 * (i_q + iq1)
    vdc = x[state.X_VDC]
    e_inv = inverter_loss(d, id_m, iq_m, vdc) * h if enabled else 0.0
    e_fe = iron_loss(d, id_m, w_avg, m.ld, m.flux, m.pp) * h
    x[state.X_E_INV] += e_inv
    x[state.X_E_FE] += e_fe
    dc_link_step(x, d, (e_term + e_inv + e_fe) / h, v_oc)
    x[X_ID] = id1
    x[X_IQ] = iq1
    x[X_W] = w1
    return te, tl


@njit(cache=True)
def dc_link_step(x, d, p_dc, v_oc):  # noqa: ANN001, ANN201
    """The DC source delivers ``p_dc`` [W] over one substep: its current, terminal voltage and energies."""
    h = d.h_sub
    if d.battery > 0.5:
        i_bat = battery_current(v_oc, d.r_bat, p_dc)
        x[state.X_IBAT] = i_bat
        x[state.X_Q_BAT] += i_bat * h
        x[state.X_E_BAT_LOSS] += d.r_bat * i_bat * i_bat * h
        x[state.X_VDC] = v_oc - d.r_bat * i_bat
    else:
        x[state.X_IBAT] = p_dc / x[state.X_VDC]
    x[state.X_E_BAT] += p_dc * h
    if p_dc < 0.0:
        x[state.X_E_REGEN] -= p_dc * h


@njit(cache=True)
def dc_vmax(d, x):  # noqa: ANN001, ANN201
    """Vdc/sqrt(3) of the DC link now: the battery's last terminal voltage, or the supply's ``vmax``."""
    return x[state.X_VDC] / SQRT3 if d.battery > 0.5 else d.vmax


@njit(cache=True)
def magnetic_energy(i_d, i_q, ld, lq):  # noqa: ANN001, ANN201
    """Energy stored in the windings' inductances, 0.75 (Ld id^2 + Lq iq^2) [J] (amplitude-invariant dq)."""
    return 0.75 * (ld * i_d * i_d + lq * i_q * i_q)


@njit(cache=True)
def firmware_refs(d, w, iq_ref, id_ref):  # noqa: ANN001, ANN201
    """:func:`firmware_refs_at` at the configured DC link (the supply's ``vmax``)."""
    return firmware_refs_at(d, w, d.vmax, iq_ref, id_ref)


@njit(cache=True)
def firmware_refs_at(d, w, vmax, iq_ref, id_ref):  # noqa: ANN001, ANN201
    """The inverter's current references for the command, inside its current (and voltage) limits at the
    DC link's ``vmax`` = Vdc/sqrt(3) (the measured DC voltage).

    With field weakening on (``d.fw``) the command's iq is a torque request T* = 1.5 p flux iq (iq-equivalent
    amperes), held inside the battery's power limits (:func:`hil.plant.battery.power_limited_torque`); the
    firmware turns it into (id*, iq*) by MTPA and field weakening at the measured speed and DC link
    (:mod:`hil.plant.envelope`), keeping a voltage margin for the current loop's transients; the command's id
    is added on top. Without it (``fw`` = 0) the command is (id*, iq*), clamped to the peak current
    magnitude, d first.
    """
    imax = d.imax
    if d.fw > 0.5:
        t_ref = power_limited_torque(d, 1.5 * d.pp0 * d.flux0 * iq_ref, w, vmax * SQRT3)
        i_d, i_q = current_refs(t_ref, d.pp0 * w, vmax * (1.0 - d.v_margin), imax, d.rs0, d.ld0, d.lq0,
                                d.flux0, d.pp0)
        id_ref = i_d + id_ref
        iq_ref = i_q
    idr = min(max(id_ref, -imax), imax)
    room = math.sqrt(max(imax * imax - idr * idr, 0.0))
    return idr, min(max(iq_ref, -room), room)


def machine_record(cfg: PlantConfig) -> np.ndarray:
    m, mech = cfg.motor, cfg.mechanics
    return record(MACHINE, rs=m.rs_ohm, ld=m.ld_h, lq=m.lq_h, flux=m.flux_wb, pp=m.pole_pairs,
                  j=mech.inertia_kgm2, b=mech.friction_nms_per_rad)


def drive_record(cfg: PlantConfig, battery: bool = False) -> np.ndarray:
    """The inverter, its firmware, its DC source (the battery, or with ``battery`` off the supply at
    inverter.vdc_v) and the losses, from the plant configuration."""
    m, inv, cl, sim = cfg.motor, cfg.inverter, cfg.current_loop, cfg.simulation
    kpd, kid, kpq, kiq = pi_gains(m.rs_ohm, m.ld_h, m.lq_h, cl.bandwidth_hz, 1.0 / cl.rate_hz)
    return record(DRIVE, vmax=inv.v_max, imax=inv.i_max_a, kpd=kpd, kid=kid, kpq=kpq, kiq=kiq,
                  ld0=m.ld_h, lq0=m.lq_h, flux0=m.flux_wb, pp0=m.pole_pairs, rs0=m.rs_ohm,
                  decouple=1.0 if cl.decoupling else 0.0, ts_cur=1.0 / cl.rate_hz,
                  h_sub=1.0 / sim.substep_hz, n_cur=round(cl.rate_hz / sim.cycle_hz),
                  n_sub=round(sim.substep_hz / cl.rate_hz), v_margin=inv.voltage_margin,
                  fw=1.0 if inv.field_weakening else 0.0, **_battery_fields(cfg, battery),
                  **_loss_fields(cfg))


def pack_ocv_grid(cfg: PlantConfig) -> np.ndarray:
    """The pack's OCV [V] on the drive record's uniform SOC grid (the cell curve's breakpoints resampled)."""
    b = cfg.battery
    return b.cells_series * np.interp(np.linspace(0.0, 1.0, N_OCV), b.ocv_soc, b.ocv_cell_v)


def _battery_fields(cfg: PlantConfig, battery: bool) -> dict[str, Any]:
    b = cfg.battery
    return {"battery": 1.0 if battery else 0.0, "ocv": pack_ocv_grid(cfg), "r_bat": b.resistance_ohm,
            "q_as": b.capacity_ah * 3600.0, "soc0": b.soc_start, "i_dis_max": b.max_discharge_a,
            "i_chg_max": b.max_charge_a}


def _loss_fields(cfg: PlantConfig) -> dict[str, float]:
    lo = cfg.losses
    return {"inv_v0": lo.inverter_v0_v, "inv_r": lo.inverter_r_ohm, "inv_esw": lo.inverter_esw_j,
            "inv_iref": lo.inverter_esw_ref_a, "inv_vref": lo.inverter_esw_ref_v, "f_sw": cfg.inverter.pwm_hz,
            "fe_kh": lo.iron_kh_w_per_hz, "fe_ke": lo.iron_ke_w_per_hz2, "fe_flux_ref": cfg.motor.flux_wb}


class StateValue:
    """A read-only float view of one entry of the plant's state vector ``x``."""

    def __init__(self, index: int, doc: str) -> None:
        self.index = index
        self.__doc__ = doc

    def __get__(self, obj: Any, owner: Any = None) -> Any:
        return self if obj is None else float(obj.x[self.index])


class Plant:
    """The emulated power world with a registered load model (:mod:`hil.plant.loads`: bench, vehicle, ...)."""

    def __init__(self, cfg: PlantConfig, load: str = "bench", load_params: dict[str, float] | None = None,
                 dc_source: str = "supply") -> None:
        self.cfg = cfg
        self.load = load
        self.load_model = load_model(load)
        self.dc_source = dc_source
        self.machine = machine_record(cfg)
        self.drive = drive_record(cfg, battery=dc_source == "battery")
        self.load_params = self.load_model.record(cfg, load_params)
        self.x = np.zeros(NX)
        self.u = np.zeros(NU)
        self.cycle_s = 1.0 / cfg.simulation.cycle_hz

    # ------------------------------------------------------------------ stepping
    def step_cycle(self, iq_ref: float, id_ref: float = 0.0, enabled: bool = True,
                   load_torque_nm: float = 0.0, grade_pct: float = 0.0) -> None:
        """Advance one cycle with the latched current command."""
        u = self.u
        u[U_TORQUE] = load_torque_nm
        u[U_GRADE] = grade_pct
        run_cycle(self.x, self.machine, self.drive, self.load_params, iq_ref, id_ref, enabled, u)

    def set_params(self, *, inertia_kgm2: float | None = None, rs_ohm: float | None = None,
                   flux_wb: float | None = None, vdc_v: float | None = None) -> None:
        """Change the true machine (the current loop keeps its nominal gains)."""
        for name, value in (("j", inertia_kgm2), ("rs", rs_ohm), ("flux", flux_wb)):
            if value is not None:
                self.machine[name][0] = value
        if vdc_v is not None:
            self.drive["vmax"][0] = vdc_v / math.sqrt(3.0)

    # ------------------------------------------------------------------ sensing
    @property
    def speed_rad_s(self) -> float:
        return float(self.x[X_W])

    @property
    def speed_rpm(self) -> float:
        return float(self.x[X_W]) * RPM_PER_RAD_S

    i_d = StateValue(X_ID, "d-axis current (A).")
    i_q = StateValue(X_IQ, "q-axis current (A).")
    torque_nm = StateValue(X_TE, "Mean electromagnetic torque over the last cycle.")
    load_nm = StateValue(X_TL, "Mean load torque at the shaft over the last cycle.")
    voltage_limited = StateValue(X_VLIM, "Share of the last cycle's current-loop steps that hit the voltage "
                                         "limit (0..1).")

    @property
    def vdc_v(self) -> float:
        """The true DC-link voltage: the battery's terminals at its last current (it sags under load), or the
        supply's (scenario events can sag it)."""
        d = self.drive[0]
        if d["battery"] > 0.5:  # the kernel's figure at the last substep (a compiled loop reads the same slot)
            return float(self.x[state.X_VDC]) if self.x[X_T] > 0.0 else float(ocv(d, d["soc0"]))
        return float(d["vmax"]) * math.sqrt(3.0)

    @property
    def soc(self) -> float | None:
        """The battery's state of charge (None on a supply)."""
        d = self.drive[0]
        return float(d["soc0"] - self.x[state.X_Q_BAT] / d["q_as"]) if d["battery"] > 0.5 else None

    @property
    def vehicle_speed_kmh(self) -> float:
        to_kmh = self.load_model.speed_kmh
        return to_kmh(self.cfg, float(self.x[X_W])) if to_kmh is not None else 0.0

    @property
    def inertia(self) -> float:
        """Inertia at the motor shaft: the machine's plus what the load reflects (driving)."""
        return float(self.machine["j"][0]) + self.load_model.reflected_inertia(self.cfg)

    @property
    def friction(self) -> float:
        return float(self.machine["b"][0])

    def energies(self) -> dict[str, float]:
        """Integrated energies [J] since start (:mod:`hil.plant.state`): electrical in (the machine's
        terminals), copper, shaft, friction, load, the DC source's (``battery``: net out of its terminals,
        ``regen``: into them, ``battery_internal``: its R I^2), iron, inverter, and with the car gear, wheel
        and the road's aero, rolling and grade shares."""
        x = self.x
        slots = {"electrical_in": X_E_IN, "copper": X_E_CU, "shaft": X_E_SHAFT, "friction": X_E_FRICTION,
                 "load": X_E_LOAD, "battery": state.X_E_BAT, "regen": state.X_E_REGEN,
                 "battery_internal": state.X_E_BAT_LOSS, "iron": state.X_E_FE, "inverter": state.X_E_INV,
                 "gear": state.X_E_GEAR, "wheel": state.X_E_WHEEL, "aero": state.X_E_AERO,
                 "rolling": state.X_E_ROLL, "grade": state.X_E_GRADE}
        return {name: float(x[i]) for name, i in slots.items()}
