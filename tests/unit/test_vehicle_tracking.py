"""vehicle-* scenarios with every controller: speed tracking within 30 rpm after the first second, except
where the torque-speed envelope itself limits; there, within 2 % of an envelope-limited ideal drive computed
here independently (road load, gear losses and the envelope written out by hand)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.app.sim import simulate
from hil.config import gain_set, load_plant_config, load_scenario
from hil.control import CONTROLLERS
from tests.ideal_driver import road_torque_and_inertia, torque_to_follow
from tests.unit.test_envelope import brute_force_envelope

CFG = load_plant_config()
RPM = 60.0 / (2.0 * math.pi)
RPM_TABLE = np.linspace(0.0, 4000.0, 81)
ENVELOPE = np.array([brute_force_envelope(CFG, r, n=401) for r in RPM_TABLE])  # (motoring, braking) |T|


def ideal_drive(ref_rpm: np.ndarray, grade: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(speed [rpm], envelope-limited flag): a drive that follows the reference exactly with the torque it
    needs, or the envelope's torque when it needs more."""
    b = CFG.mechanics.friction_nms_per_rad
    w = ref_rpm[0] / RPM
    speed = np.empty_like(ref_rpm)
    limited = np.zeros(len(ref_rpm), dtype=bool)
    for k in range(len(ref_rpm)):
        speed[k] = w * RPM
        target = ref_rpm[min(k + 1, len(ref_rpm) - 1)] / RPM
        t_mot = float(np.interp(abs(w) * RPM, RPM_TABLE, ENVELOPE[:, 0]))
        t_brk = float(np.interp(abs(w) * RPM, RPM_TABLE, ENVELOPE[:, 1]))
        need = torque_to_follow(CFG, w, grade[k], (target - w) / dt)
        te = min(max(need, -t_brk), t_mot)
        tl, j = road_torque_and_inertia(CFG, w, grade[k], te)
        limited[k] = te != need
        w = w + dt * (te - tl - b * w) / j if te != need else target
    return speed, limited


@pytest.mark.parametrize("scenario", ["vehicle-hill-climb", "vehicle-urban"])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_vehicle_speed_tracking_within_30_rpm_or_the_envelope(scenario: str, controller: str) -> None:
    sc = load_scenario(scenario)
    r = simulate(sc, controller, gain_set(None)[1], CFG)
    t, ref, speed = r["t"], r["speed_ref"], r["speed"]
    ideal, limited = ideal_drive(ref, r["grade"], t[1] - t[0])
    # a margin of 0.3 s after an envelope-limited stretch, for the controller to catch up with the reference
    near_limit = np.convolve(limited.astype(float), np.ones(300), mode="full")[: len(t)] > 0
    after_1s = t >= 1.0
    free = after_1s & ~near_limit
    assert free.sum() > 0.5 * after_1s.sum()
    assert np.max(np.abs(ref[free] - speed[free])) <= 30.0
    lim = after_1s & limited
    if lim.any():
        assert np.max(np.abs(speed[lim] - ideal[lim]) / np.maximum(ideal[lim], 100.0)) <= 0.02
