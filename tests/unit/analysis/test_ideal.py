"""hil.analysis.ideal (the report's envelope-limited ideal drive) against the tests' own ideal driver
(tests/ideal_driver.py, brute-force envelope): the same speed and the same limited stretches."""

from __future__ import annotations

import numpy as np
import pytest

from hil.analysis.ideal import ideal_drive
from hil.config import load_plant_config, load_scenario
from hil.scenario import Schedule
from tests.unit.test_vehicle_tracking import ideal_drive as reference_drive

CFG = load_plant_config()


@pytest.mark.parametrize("scenario", ["vehicle-hill-climb", "vehicle-urban"])
def test_the_reports_ideal_drive_is_the_tests_own(scenario: str) -> None:
    sched = Schedule.build(load_scenario(scenario), 0.001, CFG)
    ref, grade = np.array(sched.speed_ref_rpm), np.array(sched.grade_pct)
    speed, limited = ideal_drive(CFG, sched.t, ref, grade)
    want, want_limited = reference_drive(ref, grade, 0.001)
    assert 0.5 < limited.sum() * 0.001 < 2.5  # both scenarios outrun the envelope for a while
    # the report's envelope is the controllers' clamp (a 1 % voltage margin), the test's the full circle
    assert abs(limited.sum() - want_limited.sum()) * 0.001 <= 0.1
    assert np.max(np.abs(speed - want) / np.maximum(want, 100.0)) <= 0.005
