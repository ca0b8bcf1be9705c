"""An envelope-limited ideal driver over a drive cycle, and the regulation's tolerance band, written for the
tests from the physics and the standards, not from hil's code.

The ideal drive follows the cycle's speed exactly (no lag, no preview needed) with the motor torque that takes
(road load and gear losses of the vehicle's longitudinal dynamics, reflected to the motor), unless that torque is
outside the drive's torque-speed envelope (a brute-force search over (id, iq) inside the current and voltage
limits, :func:`tests.unit.test_envelope.brute_force_envelope`); then it makes the envelope's torque and catches
up with the cycle as soon as the envelope lets it. What it cannot follow is what no controller could.
"""

from __future__ import annotations

import math

import numpy as np

from hil.config import PlantConfig

RPM = 60.0 / (2.0 * math.pi)
TOLERANCE_KMH = 2.0  # GTR 15 2.6.8.3 / 40 CFR 86.115-78: +-2 km/h ...
TOLERANCE_S = 1.0  # ... within +-1 s


def envelope_table(cfg: PlantConfig, rpm_max: float, step_rpm: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    """(rpm, [[motoring, braking] |T|]) on a grid from 0 to rpm_max."""
    from tests.unit.test_envelope import brute_force_envelope

    rpm = np.arange(0.0, rpm_max + step_rpm, step_rpm)
    return rpm, np.array([brute_force_envelope(cfg, r, n=301) for r in rpm])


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


def kmh_to_rad_s(cfg: PlantConfig, kmh: np.ndarray | float) -> np.ndarray | float:
    return np.asarray(kmh) / 3.6 * cfg.vehicle.gear_ratio / cfg.vehicle.wheel_radius_m


class Limits:
    """The motor torque the drive allows at a speed: the envelope at a fixed DC voltage, or, with a battery,
    at the pack's terminal voltage (OCV over SOC minus R I, as the pack's datasheet model goes) and inside the
    BMS's current limits. The battery's current comes from the mechanical power (losses neglected: a few %
    of a ~35 A current moves the voltage by ~1 V, 0.1 % of the envelope)."""

    def __init__(self, cfg: PlantConfig, rpm_max: float, battery: bool) -> None:
        self.cfg, self.battery = cfg, battery
        if not battery:
            self.tables = [(cfg.inverter.vdc_v, envelope_table(cfg, rpm_max))]
            return
        b = cfg.battery
        self.r_pack = b.cells_series * b.cell_resistance_ohm / b.cells_parallel
        self.q_pack = b.cell_capacity_ah * b.cells_parallel * 3600.0
        self.soc, self.i_bat = b.soc_start, 0.0
        vdcs = np.arange(600.0, 840.0, 20.0)
        self.tables = [(v, envelope_table(self._at_vdc(v), rpm_max)) for v in vdcs]

    def _at_vdc(self, vdc: float) -> PlantConfig:
        data = self.cfg.model_dump()
        data["inverter"]["vdc_v"] = float(vdc)
        return PlantConfig.model_validate(data)

    def vdc(self) -> float:
        if not self.battery:
            return self.cfg.inverter.vdc_v
        b = self.cfg.battery
        ocv = b.cells_series * float(np.interp(self.soc, b.ocv_soc, b.ocv_cell_v))
        return ocv - self.r_pack * self.i_bat

    def at(self, w: float) -> tuple[float, float]:
        """(motoring, braking) |T| at motor speed w [rad/s] and the present DC voltage."""
        rpm, vdc = abs(w) * RPM, self.vdc()
        vs = [v for v, _ in self.tables]
        both = [np.array([np.interp(rpm, grid, env[:, i]) for _, (grid, env) in self.tables]) for i in (0, 1)]
        t_mot, t_brk = (float(np.interp(vdc, vs, x)) for x in both)
        if self.battery and abs(w) > 1.0:
            b = self.cfg.battery
            t_mot, t_brk = min(t_mot, vdc * b.max_discharge_a / abs(w)), min(t_brk, vdc * b.max_charge_a / abs(w))
        return t_mot, t_brk

    def draw(self, p_w: float, dt: float) -> None:
        """The pack delivers the power p_w [W] for dt: its current and its charge."""
        if not self.battery:
            return
        b = self.cfg.battery
        ocv = b.cells_series * float(np.interp(self.soc, b.ocv_soc, b.ocv_cell_v))
        self.i_bat = (ocv - math.sqrt(max(ocv * ocv - 4.0 * self.r_pack * p_w, 0.0))) / (2.0 * self.r_pack)
        self.soc -= self.i_bat * dt / self.q_pack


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
        tl, j = road_torque_and_inertia(cfg, w, 0.0, 0.0)
        need = j * (nxt - w) / dt + tl + b * w
        te = min(max(need, -t_brk), t_mot)
        limits.draw(te * w, dt)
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
