"""The envelope-limited ideal drive of a vehicle scenario: what the best possible speed loop would do.

It follows the speed reference exactly, with the motor torque that takes (the car's road load and gear of
:mod:`hil.plant.loads.vehicle`, the inertia it reflects), unless that torque is outside the drive's envelope at
that speed (the clamp every controller applies, :meth:`hil.control.base.NominalModel.iq_limits`, times Kt); then
it makes the envelope's torque and catches up with the reference as soon as the envelope lets it. Where it is
limited is where the envelope, not the controller, sets the speed: ``hil report``'s vehicle section judges the
controllers against it. (The tests check the same acceptance against an ideal driver of their own.)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hil.config import PlantConfig
from hil.plant.loads.vehicle import gear_torque, road_force

RAD_S_PER_RPM = math.pi / 30.0


@njit(cache=True)
def _torque_to_follow(lp, w, accel, ft, j, b):  # noqa: ANN001, ANN201
    """The motor torque that gives the shaft ``accel`` at speed ``w``, through the gear's branch that torque
    selects (the branch at zero torque is the braking one whenever friction outweighs the road force's
    share, as at 100 km/h, and gave a motoring torque short by the gear efficiency squared)."""
    tl, j_eq, _ = gear_torque(lp, w, math.inf, ft, j, b)  # the motor drives the wheels
    need = j_eq * accel + tl + b * w
    tl, j_eq, driving = gear_torque(lp, w, need, ft, j, b)
    if driving:
        return need
    return j_eq * accel + tl + b * w


@njit(cache=True)
def _drive(lp, ref_w, grade, dt, j, b, grid_w, t_lo, t_hi):  # noqa: ANN001, ANN201
    n = len(ref_w)
    w = ref_w[0]
    speed = np.empty(n)
    limited = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        speed[k] = w
        target = ref_w[min(k + 1, n - 1)]
        lo = np.interp(abs(w), grid_w, t_lo)
        hi = np.interp(abs(w), grid_w, t_hi)
        ft = road_force(w * lp.rw / lp.gear, grade[k], lp.mass, lp.cr, lp.cd, lp.area, lp.rho, lp.g)
        need = _torque_to_follow(lp, w, (target - w) / dt, ft, j, b)
        if lo <= need <= hi:
            w = target
            continue
        te = min(max(need, lo), hi)
        limited[k] = True
        tl, j_eq, _ = gear_torque(lp, w, te, ft, j, b)
        w = w + dt * (te - tl - b * w) / j_eq
    return speed, limited


def ideal_drive(cfg: PlantConfig, t: np.ndarray, ref_rpm: np.ndarray, grade_pct: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """(speed [rpm], envelope-limited flag) of the ideal drive at the uniform times ``t``, car attached."""
    from hil.control import nominal_model
    from hil.plant.loads import load_model

    model = nominal_model(cfg, "vehicle")
    top = float(np.max(np.abs(ref_rpm))) * 1.2 + 100.0
    grid = np.arange(0.0, top, 10.0)
    lims = np.array([model.iq_limits(float(r)) for r in grid]) * cfg.motor.torque_constant
    lp = load_model("vehicle").record(cfg)[0]
    speed, limited = _drive(lp, np.asarray(ref_rpm, dtype=np.float64) * RAD_S_PER_RPM,
                            np.asarray(grade_pct, dtype=np.float64), float(t[1] - t[0]),
                            cfg.mechanics.inertia_kgm2, cfg.mechanics.friction_nms_per_rad,
                            grid * RAD_S_PER_RPM, lims[:, 0].copy(), lims[:, 1].copy())
    return speed / RAD_S_PER_RPM, limited
