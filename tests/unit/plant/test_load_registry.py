"""The load registry: a load model defined only here (a dyno in speed mode) runs in the unchanged kernel."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from hil.config import Scenario, load_plant_config
from hil.errors import ConfigError
from hil.plant.loads import LOADS, LoadModel, load_names, register
from hil.plant.system import X_W, Plant

CFG = load_plant_config()
RPM = 60.0 / (2.0 * math.pi)

SPEED_DYNO = np.dtype([("w_set", "f8"), ("k_stiff", "f8")])


@njit(cache=False)
def speed_dyno_step(lp, w, te, u, j, b, h):  # noqa: ANN001, ANN201
    # a speed-controlled dyno: a stiff proportional torque holds the shaft at w_set
    tl = lp.k_stiff * (w - lp.w_set) + te
    return w + h * (te - tl - b * w) / j, tl


def _register_once() -> None:
    if "test-speed-dyno" not in LOADS:
        register(LoadModel(name="test-speed-dyno", dtype=SPEED_DYNO,
                           params=lambda cfg: {"w_set": 1000.0 / RPM, "k_stiff": 0.0},
                           reflected_inertia=lambda cfg: 0.0), speed_dyno_step)


def test_a_new_load_is_one_module_plus_config() -> None:
    _register_once()
    assert "test-speed-dyno" in load_names()
    plant = Plant(CFG, "test-speed-dyno", {"k_stiff": 50.0})
    plant.x[X_W] = 900.0 / RPM
    for _ in range(200):
        plant.step_cycle(100.0)
    # the dyno holds 1000 rpm whatever the motor does, and its torque balances the motor's
    assert plant.speed_rpm == pytest.approx(1000.0, abs=0.5)
    assert plant.load_nm == pytest.approx(plant.torque_nm - CFG.mechanics.friction_nms_per_rad * plant.speed_rad_s,
                                          abs=0.5)
    sc = Scenario.model_validate({"name": "x", "duration_s": 1.0, "load": "test-speed-dyno",
                                  "speed_ref": [{"t": 0.0, "rpm": 0.0}]})
    assert sc.load == "test-speed-dyno"


def test_unknown_loads_and_load_params_are_named() -> None:
    with pytest.raises(ValueError, match="unknown load model 'dyno9'"):
        Scenario.model_validate({"name": "x", "duration_s": 1.0, "load": "dyno9",
                                 "speed_ref": [{"t": 0.0, "rpm": 0.0}]})
    with pytest.raises(ConfigError, match="'mass' is not a parameter of load 'bench'"):
        Plant(CFG, "bench", {"mass": 1.0})


def test_two_loads_with_the_same_parameter_group_are_refused() -> None:
    with pytest.raises(ValueError, match="same fields"):
        register(LoadModel(name="test-bench-twin", dtype=np.dtype([("drive_reverse", "f8")]),
                           params=lambda cfg: {"drive_reverse": 0.0}, reflected_inertia=lambda cfg: 0.0),
                 speed_dyno_step)
