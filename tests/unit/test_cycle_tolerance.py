"""Drive cycles with every controller: `time_outside_tolerance_s` is zero wherever the drive's envelope can meet
the cycle's demand, and elsewhere within 1 s of an envelope-limited ideal driver (tests/ideal_driver.py: the
vehicle's longitudinal dynamics and a brute-force envelope inside the inverter's voltage circle at the pack's
sagging voltage, no hil simulation code).

Cost: the whole cycles (5113 s x 4 controllers) take ~3-4 min of CPU even on the compiled path (`hil sim`'s
default; the ideal driver and the band over 1 ms samples are a good part of it), ~20 min on the node path. The
suite drives one excerpt of each cycle (:data:`hil.cycles.DEMANDING_EXCERPTS`: from a standstill of the cycle
through its most demanding part, where the ideal driver is envelope-limited; HWFET, which never is, its first
acceleration to 80 km/h); ``HIL_FULL_CYCLES=1`` drives the whole cycles (README "Vehicle acceptance").
"""

from __future__ import annotations

import functools
import os

import numpy as np
import pytest

from hil.app.sim import simulate
from hil.config import Scenario, gain_set, load_plant_config, load_scenario
from hil.control import CONTROLLERS
from hil.cycles import DEMANDING_EXCERPTS, excerpt_scenario, scenario_cycle, scenario_cycle_metrics
from tests.ideal_driver import Limits, ideal_drive, outside_band

CFG = load_plant_config()
DT_IDEAL = 0.01
#: cycle -> (start at a standstill [s], duration [s]) of the excerpt the suite drives
EXCERPTS = DEMANDING_EXCERPTS
FULL = os.environ.get("HIL_FULL_CYCLES") == "1"
#: after an envelope-limited stretch the drive catches up with the cycle at its own pace (the ideal one at once)
CATCH_UP_S = 3.0


def limits(sc: Scenario) -> Limits:
    """The drive's limits for the ideal driver: the envelope at the DC link's voltage (the pack's, with a
    battery) and the pack's current limits."""
    return Limits(CFG, 9500.0, battery=getattr(sc, "dc_source", "supply") == "battery")


def excerpt(name: str) -> Scenario:
    base = load_scenario(f"cycle-{name}")
    if FULL:
        return base
    return excerpt_scenario(base, *EXCERPTS[name])


def dilate(mask: np.ndarray, before: int, after: int) -> np.ndarray:
    """mask widened by ``before`` samples before and ``after`` samples after each True sample."""
    out = mask.copy()
    for i in np.flatnonzero(mask):
        out[max(0, i - before): i + after + 1] = True
    return out


@functools.lru_cache(maxsize=None)
def ideal(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, speed [km/h], envelope-limited, outside the band) of the ideal driver on the cycle's stretch."""
    sc = excerpt(name)
    cycle = scenario_cycle(sc, CFG)
    t0 = sc.cycle_start_s
    ti = np.arange(0.0, sc.duration_s, DT_IDEAL)
    kmh, limited = ideal_drive(CFG, ti, cycle.speed_at(t0 + ti), limits(sc))
    return ti, kmh, limited, outside_band(cycle.t_s, cycle.speed_kmh, t0 + ti, kmh)


@pytest.mark.slow
@pytest.mark.timeout(600)  # a whole WLTC under a loaded machine's share of CPU (HIL_FULL_CYCLES=1)
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("name", list(EXCERPTS))
def test_time_outside_the_band_is_the_envelope_limited_ideal_drivers(name: str, controller: str) -> None:
    sc = excerpt(name)
    cycle = scenario_cycle(sc, CFG)
    t0 = sc.cycle_start_s
    # the ideal driver over the same stretch of the cycle, from the same standstill
    ti, _, limited, ideal_out = ideal(name)

    signals = simulate(sc, controller, gain_set(None)[1], CFG)
    reported = scenario_cycle_metrics(sc, CFG, signals)
    t = signals["t"]
    dt = float(t[1] - t[0])
    veh = CFG.vehicle
    speed_kmh = signals["speed"] * (np.pi / 30.0) * veh.wheel_radius_m / veh.gear_ratio * 3.6
    sim_out = outside_band(cycle.t_s, cycle.speed_kmh, t0 + t, speed_kmh)
    # the reported figure is the band as the standards define it (counted here independently)
    assert reported["time_outside_tolerance_s"] == pytest.approx(sim_out.sum() * dt, abs=0.01)

    # zero wherever the envelope can meet the demand: outside the band only during (or just after) a stretch
    # where the ideal driver itself is envelope-limited
    lim_at_sim = np.interp(t, ti, dilate(limited, 0, int(CATCH_UP_S / DT_IDEAL)).astype(float)) > 0
    assert not np.any(sim_out & ~lim_at_sim), (
        f"outside the band at t = {t0 + t[sim_out & ~lim_at_sim][:3]} s where the envelope meets the demand")
    ideal_s = float(ideal_out.sum() * DT_IDEAL)
    assert abs(reported["time_outside_tolerance_s"] - ideal_s) <= 1.0, (reported, ideal_s)
    if not limited.any():
        assert reported["time_outside_tolerance_s"] == 0.0
