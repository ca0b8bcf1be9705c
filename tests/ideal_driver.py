"""An envelope-limited ideal driver over a drive cycle, and the regulation's tolerance band, written for the
tests from the physics and the standards, not from hil's code.

The ideal drive follows the cycle's speed exactly (no lag, no preview needed) with the motor torque that takes
(road load and gear losses of the vehicle's longitudinal dynamics, reflected to the motor), unless that torque is
outside the drive's torque-speed envelope (a brute-force search over (id, iq) inside the current limit and the
inverter's voltage circle at the DC link's voltage, which sags with the pack's current: :class:`Limits`); then it
makes the envelope's torque and catches up with the cycle as soon as the envelope lets it. What it cannot follow
is what no controller could.
"""

from __future__ import annotations

import math

import numpy as np

from hil.config import PlantConfig

RPM = 60.0 / (2.0 * math.pi)
TOLERANCE_KMH = 2.0  # GTR 15 2.6.8.3 / 40 CFR 86.115-78: +-2 km/h ...
TOLERANCE_S = 1.0  # ... within +-1 s


def _torque_grid(cfg: PlantConfig, we: float, v_lim: float, ids: np.ndarray, iqs: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(id, iq, torque, inside both limits) over the grid ids x iqs at electrical speed we, voltage radius v_lim."""
    m, i_max = cfg.motor, cfg.inverter.i_max_a
    i_d, i_q = np.meshgrid(ids, iqs)
    vd = m.rs_ohm * i_d - we * m.lq_h * i_q
    vq = m.rs_ohm * i_q + we * (m.ld_h * i_d + m.flux_wb)
    ok = (i_d**2 + i_q**2 <= i_max**2) & (vd**2 + vq**2 <= v_lim**2)
    return i_d, i_q, 1.5 * m.pole_pairs * (m.flux_wb + (m.ld_h - m.lq_h) * i_d) * i_q, ok


def envelope_edge(cfg: PlantConfig, rpm: float, v_lim: float, n: int = 101, zooms: int = 8) -> np.ndarray:
    """[[T, id, iq] motoring, [-T, id, iq] braking]: the largest |T| of each sign inside the current circle
    and the voltage circle of radius v_lim, by brute force: a grid over (id, iq), then ``zooms`` times a
    61 x 61 grid over the box around every point within two grid steps' torque of the best (the optimum
    lies on a flat ridge of the feasible set's edge, so the box follows the ridge), until the step is ~1e-4 A.
    (A plain grid is low by up to one step's torque, ~0.5 % at high speed, which on a cycle whose demand
    runs along the envelope for seconds is worth a second of the band.)"""
    m, i_max = cfg.motor, cfg.inverter.i_max_a
    we = m.pole_pairs * rpm / RPM
    grid = (np.linspace(-i_max, 0.0, n), np.linspace(-i_max, i_max, 2 * n - 1))
    out = np.zeros((2, 3))
    for row, sign in enumerate((1.0, -1.0)):
        ids, iqs = grid
        for _ in range(zooms + 1):
            i_d, i_q, t, ok = _torque_grid(cfg, we, v_lim, ids, iqs)
            st = np.where(ok, sign * t, -np.inf)
            k = int(np.argmax(st))
            if _ == 0 or st.flat[k] > out[row, 0]:
                out[row] = (st.flat[k], i_d.flat[k], i_q.flat[k])
            d_step, q_step = ids[1] - ids[0], iqs[1] - iqs[0]
            near = st >= st.flat[k] - 2.0 * 1.5 * m.pole_pairs * m.flux_wb * q_step
            d_lo, d_hi = i_d[near].min() - 2 * d_step, i_d[near].max() + 2 * d_step
            q_lo, q_hi = i_q[near].min() - 2 * q_step, i_q[near].max() + 2 * q_step
            ids = np.linspace(max(d_lo, -i_max), min(d_hi, 0.0), 61)
            iqs = np.linspace(max(q_lo, -i_max), min(q_hi, i_max), 61)
    return out


def road_torque_and_inertia(cfg: PlantConfig, w: float, grade_pct: float, t_motor: float) -> tuple[float, float]:
    """Road load reflected to the motor [N m] and the inertia the motor sees [kg m^2] at motor speed w [rad/s]:
    through the gear ÷η when the motor drives the wheels, ×η when the wheels drive the motor."""
    v, mech = cfg.vehicle, cfg.mechanics
    speed = w * v.wheel_radius_m / v.gear_ratio
    alpha = math.atan(grade_pct / 100.0)
    ft = (v.rolling_coeff * v.mass_kg * v.gravity_ms2 * math.cos(alpha) * max(-1.0, min(1.0, speed / 0.05))
          + 0.5 * v.air_density_kgm3 * v.drag_coeff * v.frontal_area_m2 * speed * abs(speed)
          + v.mass_kg * v.gravity_ms2 * math.sin(alpha))
    k = v.mass_kg * v.wheel_radius_m**2 / v.gear_ratio
    j = mech.inertia_kgm2
    if j * v.wheel_radius_m * ft + k * (t_motor - mech.friction_nms_per_rad * w) >= 0.0:
        return v.wheel_radius_m * ft / (v.gear_ratio * v.gear_efficiency), j + k / (v.gear_ratio * v.gear_efficiency)
    return v.wheel_radius_m * ft * v.gear_efficiency / v.gear_ratio, j + k * v.gear_efficiency / v.gear_ratio


def torque_to_follow(cfg: PlantConfig, w: float, grade_pct: float, accel: float) -> float:
    """The motor torque [N m] that gives the shaft the acceleration accel [rad/s^2] at speed w: the gear's
    branch is the one that torque itself selects (÷η if it drives the wheels, else ×η). The branch at zero
    torque is not it: cruising at 100 km/h the shaft's friction alone makes zero torque a braking flow, and
    the motoring torque then came out η² short on the road load and the car's inertia."""
    b = cfg.mechanics.friction_nms_per_rad
    tl, j = road_torque_and_inertia(cfg, w, grade_pct, math.inf)  # the motor drives the wheels
    need = j * accel + tl + b * w
    if road_torque_and_inertia(cfg, w, grade_pct, need) == (tl, j):
        return need
    tl, j = road_torque_and_inertia(cfg, w, grade_pct, -math.inf)  # the wheels drive the motor
    return j * accel + tl + b * w


def kmh_to_rad_s(cfg: PlantConfig, kmh: np.ndarray | float) -> np.ndarray | float:
    return np.asarray(kmh) / 3.6 * cfg.vehicle.gear_ratio / cfg.vehicle.wheel_radius_m


class Limits:
    """The motor torque the drive allows at a speed, as the drive has it: the envelope inside the peak current
    and the inverter's voltage circle Vdc/sqrt(3) (1 - inverter.voltage_margin), the share of the linear
    SVPWM limit the firmware keeps for the current loop's transients. Vdc is fixed (the supply) or, with a
    battery, the pack's terminals: OCV over SOC minus R I (the pack's R-int datasheet model, from the cell
    parameters), where I carries the power the DC link draws: the shaft's electromagnetic power plus the
    windings' copper, the inverter's and the iron losses at the operating point (:meth:`dc_power`, from the
    loss parameters' own definitions in config/plant.yaml); the BMS's current limits bound the mechanical
    power, |T w| <= Vdc I_lim. The envelope is tabulated on an (rpm, Vdc) grid by :func:`envelope_edge`."""

    def __init__(self, cfg: PlantConfig, rpm_max: float, battery: bool, step_rpm: float = 100.0) -> None:
        self.cfg, self.battery, self.step_rpm = cfg, battery, step_rpm
        b = cfg.battery
        self.vdcs = np.arange(600.0, 840.0, 20.0) if battery else np.array([cfg.inverter.vdc_v])
        rpm = np.arange(0.0, rpm_max + step_rpm, step_rpm)
        self.edges = _edges(cfg, rpm, self.vdcs)  # (Vdc, rpm, motoring|braking, [|T|, id, iq])
        self.r_pack = b.cells_series * b.cell_resistance_ohm / b.cells_parallel
        self.q_pack = b.cell_capacity_ah * b.cells_parallel * 3600.0
        self.soc, self.i_bat = b.soc_start, 0.0

    def v_lim(self, vdc: float) -> float:
        return vdc / math.sqrt(3.0) * (1.0 - self.cfg.inverter.voltage_margin)

    def vdc(self) -> float:
        if not self.battery:
            return self.cfg.inverter.vdc_v
        b = self.cfg.battery
        ocv = b.cells_series * float(np.interp(self.soc, b.ocv_soc, b.ocv_cell_v))
        return ocv - self.r_pack * self.i_bat

    def edge(self, w: float) -> np.ndarray:
        """[[|T|, id, iq] motoring, braking] at motor speed w [rad/s] and the present DC voltage (bilinear
        between the table's points)."""
        x = min(abs(w) * RPM / self.step_rpm, self.edges.shape[1] - 1.0)
        i = min(int(x), self.edges.shape[1] - 2)
        fx = x - i
        vs = self.vdcs
        y = 0.0 if len(vs) == 1 else (min(max(self.vdc(), vs[0]), vs[-1]) - vs[0]) / (vs[1] - vs[0])
        j = min(int(y), max(len(vs) - 2, 0))
        fy = y - j
        e = self.edges
        at_v = lambda jj: e[jj, i] * (1.0 - fx) + e[jj, i + 1] * fx  # noqa: E731
        return at_v(j) if len(vs) == 1 else at_v(j) * (1.0 - fy) + at_v(j + 1) * fy

    def at(self, w: float) -> tuple[float, float]:
        """(motoring, braking) |T| at motor speed w [rad/s] and the present DC voltage."""
        edge = self.edge(w)
        t_mot, t_brk = float(edge[0, 0]), float(edge[1, 0])
        if self.battery and abs(w) > 1.0:
            b, vdc = self.cfg.battery, self.vdc()
            t_mot, t_brk = min(t_mot, vdc * b.max_discharge_a / abs(w)), min(t_brk, vdc * b.max_charge_a / abs(w))
        return t_mot, t_brk

    def operating_point(self, te: float, w: float) -> tuple[float, float]:
        """(id, iq) that make the torque te at speed w with the least current inside both limits (MTPA, or
        the least field weakening the voltage needs); the envelope's edge where no grid point makes it."""
        m, i_max = self.cfg.motor, self.cfg.inverter.i_max_a
        we = m.pole_pairs * w
        ids = np.linspace(-i_max, 0.0, 501)
        iqs = te / (1.5 * m.pole_pairs * (m.flux_wb + (m.ld_h - m.lq_h) * ids))
        vd = m.rs_ohm * ids - we * m.lq_h * iqs
        vq = m.rs_ohm * iqs + we * (m.ld_h * ids + m.flux_wb)
        mag = ids**2 + iqs**2
        ok = (mag <= i_max**2) & (vd**2 + vq**2 <= self.v_lim(self.vdc()) ** 2)
        if not ok.any():
            edge = self.edge(w)[0 if te >= 0.0 else 1]
            return float(edge[1]), float(edge[2])
        k = int(np.argmin(np.where(ok, mag, np.inf)))
        return float(ids[k]), float(iqs[k])

    def dc_power(self, te: float, w: float) -> float:
        """The power the DC link draws [W] for torque te at speed w: te w plus copper 1.5 Rs |i|^2, the
        inverter's conduction 3 (V0 2I/pi + r I^2/2) and switching 3 f_sw E_sw (2I/pi)/I_ref (Vdc/V_ref)
        (Infineon AN2009-01, I the phase current's amplitude) and the iron (k_h f + k_e f^2) (psi_d/flux)^2."""
        m, lo = self.cfg.motor, self.cfg.losses
        i_d, i_q = self.operating_point(te, w)
        amp = math.hypot(i_d, i_q)
        f_e = abs(m.pole_pairs * w) / (2.0 * math.pi)
        copper = 1.5 * m.rs_ohm * amp * amp
        inverter = 3.0 * (lo.inverter_v0_v * 2.0 * amp / math.pi + lo.inverter_r_ohm * amp * amp / 2.0)
        inverter += (3.0 * self.cfg.inverter.pwm_hz * lo.inverter_esw_j * (2.0 * amp / math.pi)
                     / lo.inverter_esw_ref_a * self.vdc() / lo.inverter_esw_ref_v)
        iron = (lo.iron_kh_w_per_hz * f_e + lo.iron_ke_w_per_hz2 * f_e**2) * ((m.ld_h * i_d + m.flux_wb) / m.flux_wb) ** 2
        return te * w + copper + inverter + iron

    def draw(self, te: float, w: float, dt: float) -> None:
        """The pack delivers the DC link's power for torque te at speed w for dt: its current and its charge."""
        if not self.battery:
            return
        b = self.cfg.battery
        p_w = self.dc_power(te, w)
        ocv = b.cells_series * float(np.interp(self.soc, b.ocv_soc, b.ocv_cell_v))
        self.i_bat = (ocv - math.sqrt(max(ocv * ocv - 4.0 * self.r_pack * p_w, 0.0))) / (2.0 * self.r_pack)
        self.soc -= self.i_bat * dt / self.q_pack


_EDGES: dict[tuple, np.ndarray] = {}


def _edges(cfg: PlantConfig, rpm: np.ndarray, vdcs: np.ndarray) -> np.ndarray:
    """:func:`envelope_edge` over the grid rpm x vdcs, at the drive's voltage circle (kept per configuration
    and grid: a few seconds of brute force)."""
    key = (cfg.model_dump_json(), rpm.tobytes(), vdcs.tobytes())
    if key not in _EDGES:
        margin = 1.0 - cfg.inverter.voltage_margin
        _EDGES[key] = np.array([[envelope_edge(cfg, r, v / math.sqrt(3.0) * margin) for r in rpm] for v in vdcs])
    return _EDGES[key]


def ideal_drive(cfg: PlantConfig, t: np.ndarray, target_kmh: np.ndarray,
                limits: Limits) -> tuple[np.ndarray, np.ndarray]:
    """(vehicle speed [km/h], envelope-limited flag) at the times t (uniform step) following target_kmh."""
    dt = float(t[1] - t[0])
    b = cfg.mechanics.friction_nms_per_rad
    target = np.asarray(kmh_to_rad_s(cfg, target_kmh))
    w = float(target[0])
    speed = np.empty(len(t))
    limited = np.zeros(len(t), dtype=bool)
    for k in range(len(t)):
        speed[k] = w
        nxt = float(target[min(k + 1, len(t) - 1)])
        t_mot, t_brk = limits.at(w)
        need = torque_to_follow(cfg, w, 0.0, (nxt - w) / dt)
        te = min(max(need, -t_brk), t_mot)
        limits.draw(te, w, dt)
        if te == need:
            w = nxt
            continue
        limited[k] = True
        tl, j = road_torque_and_inertia(cfg, w, 0.0, te)
        w = max(0.0, w + dt * (te - tl - b * w) / j)
    return speed * 3.6 * cfg.vehicle.wheel_radius_m / cfg.vehicle.gear_ratio, limited


def outside_band(cycle_t: np.ndarray, cycle_kmh: np.ndarray, t: np.ndarray, speed_kmh: np.ndarray) -> np.ndarray:
    """Where speed_kmh(t) is outside the band: no instant s in [t - 1 s, t + 1 s] with |v(t) - cycle(s)| <= 2.
    The cycle is piecewise linear (continuous), so that is v outside [min - 2, max + 2] of the cycle over the
    window; the window's extremes are at its ends or at the cycle's own points inside it."""
    lo_t = np.clip(t - TOLERANCE_S, cycle_t[0], cycle_t[-1])
    hi_t = np.clip(t + TOLERANCE_S, cycle_t[0], cycle_t[-1])
    ends = np.stack([np.interp(lo_t, cycle_t, cycle_kmh), np.interp(hi_t, cycle_t, cycle_kmh)])
    vmin, vmax = ends.min(axis=0), ends.max(axis=0)
    first = np.searchsorted(cycle_t, lo_t, side="right")
    last = np.searchsorted(cycle_t, hi_t, side="left")
    for i in np.unique(np.stack([first, last], axis=1), axis=0):
        a, b = int(i[0]), int(i[1])
        if b > a:
            sel = (first == a) & (last == b)
            vmin[sel] = np.minimum(vmin[sel], cycle_kmh[a:b].min())
            vmax[sel] = np.maximum(vmax[sel], cycle_kmh[a:b].max())
    return (speed_kmh < vmin - TOLERANCE_KMH) | (speed_kmh > vmax + TOLERANCE_KMH)
