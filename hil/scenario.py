"""Scenario schedules: what the reference, the load, the road and the plant parameters do over time.

A :class:`~hil.config.Scenario` is declarative (YAML); :class:`Schedule` turns it into per-cycle values
so that every transport (in-process, lock-step bus, real-time bus) sees exactly the same inputs at cycle k.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hil.config import ParamEvent, PlantConfig, Scenario


def piecewise(points: Sequence[tuple[float, float, float]], t: np.ndarray, initial: float = 0.0) -> np.ndarray:
    """Evaluate held values with optional linear ramps: points are (t_start, value, ramp_s)."""
    out = np.full(t.shape, initial, dtype=float)
    current = initial
    for t0, value, ramp in points:
        if ramp > 0.0:
            frac = np.clip((t - t0) / ramp, 0.0, 1.0)
            seg = current + (value - current) * frac
            out = np.where(t >= t0, seg, out)
        else:
            out = np.where(t >= t0, value, out)
        current = value
    return out


def driver_robot(scenario: Scenario, t: np.ndarray, plant: PlantConfig | None) -> np.ndarray:
    """The VCU's motor speed request [rpm] for a drive cycle: the cycle's vehicle speed ``cycle_preview_s``
    ahead (feed-forward for the speed loop's lag), through the gear and the wheel radius. Run time ``t`` is
    cycle time ``cycle_start_s + t`` (an excerpt)."""
    from hil.cycles import motor_rpm, scenario_cycle

    if plant is None:
        raise ValueError("a cycle scenario needs the plant configuration (gear, wheel radius)")
    cycle = scenario_cycle(scenario, plant)
    return motor_rpm(cycle.speed_at(scenario.cycle_start_s + t + scenario.cycle_preview_s), plant)


@dataclass
class Schedule:
    """Per-cycle inputs of a scenario at the cycle times t_k = k * cycle_s (float64 arrays: 8 B a value, where
    Python float lists took 32 B; an 1800 s WLTC's three inputs are 43 MB instead of 173 MB)."""

    scenario: Scenario
    cycle_s: float
    t: np.ndarray
    speed_ref_rpm: np.ndarray
    load_torque_nm: np.ndarray
    grade_pct: np.ndarray
    param_events: dict[int, ParamEvent]

    @classmethod
    def build(cls, scenario: Scenario, cycle_s: float, plant: PlantConfig | None = None) -> Schedule:
        n = int(round(scenario.duration_s / cycle_s))
        t = np.arange(n) * cycle_s
        # event times are snapped to the cycle grid (round half up, tolerant of float noise)
        def snap(x: float) -> float:
            return np.floor(x / cycle_s + 0.5 + 1e-9) * cycle_s

        ref = piecewise([(snap(p.t), p.rpm, p.ramp_s) for p in scenario.speed_ref], t)
        if scenario.cycle is not None:
            ref = driver_robot(scenario, t, plant)
        load = piecewise([(snap(p.t), p.nm, p.ramp_s) for p in scenario.load_torque], t)
        grade = piecewise([(snap(p.t), p.pct, p.ramp_s) for p in scenario.grade], t)
        events = {int(np.floor(e.t / cycle_s + 0.5 + 1e-9)): e for e in scenario.params}
        as_f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        return cls(scenario, cycle_s, t, as_f64(ref), as_f64(load), as_f64(grade), events)

    @property
    def n_cycles(self) -> int:
        return len(self.t)
