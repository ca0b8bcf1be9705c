"""The test-bench load: a dynamometer in torque mode that applies the scenario's load torque profile.

A dyno absorbs torque; it does not spin a tripped machine backwards. So a positive (braking) set-point can
bring the shaft to standstill and hold it there, but not drive it below zero speed, unless the scenario asks
for it (``load_params: {drive_reverse: 1}``). Negative set-points (the dyno motoring) act as given.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hil.config import PlantConfig
from hil.plant.loads import U_TORQUE, LoadModel, register
from hil.plant.mechanics import shaft_step
from hil.plant.state import X_E_LOAD

BENCH = np.dtype([("drive_reverse", "f8")])


@njit(cache=True)
def bench_step(lp, w, te, u, j, b, h, x):  # noqa: ANN001, ANN201
    tl = u[U_TORQUE]
    w1 = shaft_step(w, te - tl, j, b, h)
    if w1 < 0.0 and w >= 0.0 and tl > 0.0 and lp.drive_reverse < 0.5:
        # hold at standstill: the load torque that lands the shaft exactly on zero, within [0, tl]
        if b > 0.0:
            decay = math.exp(-b * h / j)
            hold = te + w * decay * b / (1.0 - decay)
        else:
            hold = te + w * j / h
        tl = min(max(hold, 0.0), tl)
        w1 = shaft_step(w, te - tl, j, b, h)
        if tl > 0.0:
            w1 = max(w1, 0.0)
    x[X_E_LOAD] += tl * 0.5 * (w + w1) * h  # what the dyno absorbs
    return w1, tl


def _params(cfg: PlantConfig) -> dict[str, float]:
    return {"drive_reverse": 0.0}


MODEL = register(LoadModel(name="bench", dtype=BENCH, params=_params,
                           reflected_inertia=lambda cfg: 0.0,
                           description="dynamometer in torque mode (scenario load_torque), holds at zero speed"),
                 bench_step)
