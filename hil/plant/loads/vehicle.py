"""The car on the road, reflected to the motor shaft through a fixed gear.

    v  = w Rw / G                        vehicle speed from motor speed (no slip)
    Ft = Cr m g cos(a) sgn(v) + 0.5 rho Cd A v|v| + m g sin(a),   a = atan(grade/100)

The gear loses (1 - eta) of the power that crosses it, in either direction: with the wheel torque
T_w = Rw (Ft + m dv/dt), the gear torque at the motor is T_w / (G eta) while the motor drives the wheels
(T_w >= 0) and T_w eta / G while the wheels drive the motor (braking, downhill). The m dv/dt part is the
reflected inertia m Rw^2 / (G^2 eta) (driving) or m Rw^2 eta / G^2 (driven) on the shaft, so there is no
algebraic loop. Which way the power flows follows from the motor torque without solving anything:
sign(T_w) = sign(J Rw Ft + (m Rw^2 / G) (Te - B w)) in both branches (they agree at T_w = 0).
sgn(v) is smoothed over |v| < 0.05 m/s so that standstill does not chatter.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hil.config import PlantConfig
from hil.plant.loads import U_GRADE, LoadModel, register
from hil.plant.mechanics import shaft_step
from hil.plant.state import X_E_AERO, X_E_GEAR, X_E_GRADE, X_E_LOAD, X_E_ROLL, X_E_WHEEL

ROLL_SMOOTH_MS = 0.05

VEHICLE = np.dtype([("mass", "f8"), ("cr", "f8"), ("cd", "f8"), ("area", "f8"), ("rho", "f8"), ("g", "f8"),
                    ("rw", "f8"), ("gear", "f8"), ("eta", "f8")])


@njit(cache=True)
def road_forces(v: float, grade_pct: float, mass: float, cr: float, cd: float, area: float,
                rho: float, g: float) -> tuple[float, float, float]:
    """(rolling, aero, grade) shares of the tractive force the road asks for at v [m/s] on a grade [%]  [N]."""
    alpha = math.atan(grade_pct / 100.0)
    sgn = max(-1.0, min(1.0, v / ROLL_SMOOTH_MS))
    roll = cr * mass * g * math.cos(alpha) * sgn
    aero = 0.5 * rho * cd * area * v * abs(v)
    climb = mass * g * math.sin(alpha)
    return roll, aero, climb


@njit(cache=True)
def road_force(v: float, grade_pct: float, mass: float, cr: float, cd: float, area: float,
               rho: float, g: float) -> float:
    """Tractive force the road asks for at speed v [m/s] on a grade [%]  [N]."""
    roll, aero, climb = road_forces(v, grade_pct, mass, cr, cd, area, rho, g)
    return roll + aero + climb


@njit(cache=True)
def gear_torque(lp, w, te, ft, j, b):  # noqa: ANN001, ANN201
    """(static load torque at the motor [N*m], inertia at the motor shaft [kg*m^2], the motor drives the
    wheels) for the road force ``ft`` and this power flow."""
    k = lp.mass * lp.rw * lp.rw / lp.gear
    if j * lp.rw * ft + k * (te - b * w) >= 0.0:  # the motor drives the wheels
        return lp.rw * ft / (lp.gear * lp.eta), j + k / (lp.gear * lp.eta), True
    return lp.rw * ft * lp.eta / lp.gear, j + k * lp.eta / lp.gear, False


@njit(cache=True)
def vehicle_step(lp, w, te, u, j, b, h, x):  # noqa: ANN001, ANN201
    """The shaft over one substep with the car attached, and the substep's energies: into the gear at the
    motor shaft (its static torque and the car's reflected inertia), the gear's loss, the wheels' share,
    and the road's aero, rolling and grade work (forces at the substep's start, as the step used them, times
    its mean speed; so wheel = road + the car's kinetic energy, exactly, substep by substep)."""
    roll, aero, climb = road_forces(w * lp.rw / lp.gear, u[U_GRADE], lp.mass, lp.cr, lp.cd, lp.area, lp.rho,
                                    lp.g)
    tl, j_eq, driving = gear_torque(lp, w, te, roll + aero + climb, j, b)
    w1 = shaft_step(w, te - tl, j_eq, b, h)
    w_avg = 0.5 * (w + w1)
    e_in = tl * w_avg * h + (j_eq - j) * 0.5 * (w1 * w1 - w * w)
    e_wheel = e_in * lp.eta if driving else e_in / lp.eta
    x[X_E_LOAD] += e_in
    x[X_E_GEAR] += e_in - e_wheel
    x[X_E_WHEEL] += e_wheel
    dist = w_avg * lp.rw / lp.gear * h
    x[X_E_ROLL] += roll * dist
    x[X_E_AERO] += aero * dist
    x[X_E_GRADE] += climb * dist
    return w1, tl


def _params(cfg: PlantConfig) -> dict[str, float]:
    v = cfg.vehicle
    return {"mass": v.mass_kg, "cr": v.rolling_coeff, "cd": v.drag_coeff, "area": v.frontal_area_m2,
            "rho": v.air_density_kgm3, "g": v.gravity_ms2, "rw": v.wheel_radius_m, "gear": v.gear_ratio,
            "eta": v.gear_efficiency}


def speed_kmh(cfg: PlantConfig, w_motor: float) -> float:
    return w_motor * cfg.vehicle.wheel_radius_m / cfg.vehicle.gear_ratio * 3.6


MODEL = register(LoadModel(name="vehicle", dtype=VEHICLE, params=_params,
                           reflected_inertia=lambda cfg: cfg.vehicle.reflected_inertia, speed_kmh=speed_kmh,
                           description="the car: rolling, aero and grade through the gear (plant.yaml vehicle)"),
                 vehicle_step)
