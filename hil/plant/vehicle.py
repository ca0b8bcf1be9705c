"""Road load of the car, reflected to the motor shaft through the gear.

    v  = w * Rw / G                       vehicle speed from motor speed (no slip)
    Ft = Cr m g cos(a) sgn(v) + 0.5 rho Cd A v|v| + m g sin(a),   a = atan(grade/100)
    TL = Rw Ft / (G eta)                  load torque at the motor

The m dv/dt term is the reflected inertia m Rw^2 / (G^2 eta), added to the shaft inertia, so there is no
algebraic loop. sgn(v) is smoothed over |v| < 0.05 m/s so that standstill does not chatter.
"""

from __future__ import annotations

import math

from numba import njit

ROLL_SMOOTH_MS = 0.05


@njit(cache=True)
def road_force(v: float, grade_pct: float, mass: float, cr: float, cd: float, area: float,
               rho: float, g: float) -> float:
    """Tractive force the road asks for at speed v [m/s] on a grade [%]  [N]."""
    alpha = math.atan(grade_pct / 100.0)
    sgn = max(-1.0, min(1.0, v / ROLL_SMOOTH_MS))
    roll = cr * mass * g * math.cos(alpha) * sgn
    aero = 0.5 * rho * cd * area * v * abs(v)
    climb = mass * g * math.sin(alpha)
    return roll + aero + climb


@njit(cache=True)
def road_load_torque(w_m: float, grade_pct: float, mass: float, cr: float, cd: float, area: float,
                     rho: float, g: float, rw: float, gear: float, eta: float) -> float:
    """Load torque at the motor shaft [N*m] for motor speed w_m [rad/s]."""
    v = w_m * rw / gear
    return rw * road_force(v, grade_pct, mass, cr, cd, area, rho, g) / (gear * eta)
