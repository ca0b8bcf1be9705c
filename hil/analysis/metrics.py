"""The paper's Table 2 metrics, computed from a run's signals.

Definitions (all from the true plant signals, speeds in rpm):

- ``rise_time_s``: time from 10 % to 90 % of the speed step (first crossings).
- ``overshoot_pct``: largest excursion beyond the new reference, in % of the step (0 if none).
- ``steady_state_error_rpm``: mean |ref - speed| over the last ``steady_window_s`` before the next event.
- ``speed_drop_rpm``: largest ref - speed after the load step.
- ``recovery_time_s``: from the load step until the speed is back within ±10 rpm and stays there
  (``null`` if it never settles before the window ends).
- ``iq_ripple_a``: peak-to-peak iq over the last ``steady_window_s`` of the run.
- ``estimation_delay_s``: from the load step until the torque estimate has covered 90 % of the step of the
  true disturbance (load + friction).
- ``estimation_error_nm``: mean |estimate - true disturbance| over the last ``steady_window_s``
  of the observer window.

A metric the scenario does not exercise (no such event, or no observer) is ``None`` (JSON ``null``).
"""

from __future__ import annotations

import math

import numpy as np

from hil.config import Scenario

RECOVERY_BAND_RPM = 10.0
METRIC_KEYS = ("rise_time_s", "overshoot_pct", "steady_state_error_rpm", "speed_drop_rpm",
               "recovery_time_s", "iq_ripple_a", "estimation_delay_s", "estimation_error_nm")


def _event_times(scenario: Scenario) -> list[float]:
    times = {p.t for p in scenario.speed_ref} | {p.t for p in scenario.load_torque}
    times |= {p.t for p in scenario.grade} | {p.t for p in scenario.params}
    return sorted(times)


def _window_end(scenario: Scenario, t0: float) -> float:
    later = [t for t in _event_times(scenario) if t > t0 + 1e-9]
    return min(later) if later else scenario.duration_s


def _clean(x: float | None, digits: int = 6) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), digits)


def speed_step_metrics(t: np.ndarray, speed: np.ndarray, ref: np.ndarray, t0: float, t_end: float,
                       steady_s: float) -> tuple[float | None, float | None, float | None]:
    """(rise_time_s, overshoot_pct, steady_state_error_rpm) for a step at t0 within [t0, t_end)."""
    win = (t >= t0 - 1e-12) & (t < t_end - 1e-12)
    if not win.any():
        return None, None, None
    tw, sw, rw = t[win], speed[win], ref[win]
    r0, r1 = sw[0], rw[-1]
    delta = r1 - r0
    if abs(delta) < 1e-9:
        return None, None, None
    prog = (sw - r0) / delta
    above10 = np.nonzero(prog >= 0.1)[0]
    above90 = np.nonzero(prog >= 0.9)[0]
    rise = None
    if len(above10) and len(above90):
        rise = tw[above90[0]] - tw[above10[0]]
    over = max(0.0, float(np.max(prog) - 1.0) * 100.0)
    steady = tw >= tw[-1] - steady_s
    sse = float(np.mean(np.abs(rw[steady] - sw[steady])))
    return rise, over, sse


def load_step_metrics(t: np.ndarray, speed: np.ndarray, ref: np.ndarray, t0: float,
                      t_end: float) -> tuple[float | None, float | None]:
    """(speed_drop_rpm, recovery_time_s) for a load step at t0 within [t0, t_end)."""
    win = (t >= t0 - 1e-12) & (t < t_end - 1e-12)
    if not win.any():
        return None, None
    tw = t[win]
    err = ref[win] - speed[win]
    drop = float(np.max(err))
    outside = np.nonzero(np.abs(err) > RECOVERY_BAND_RPM)[0]
    if len(outside) == 0:
        recovery: float | None = 0.0
    elif outside[-1] == len(err) - 1:
        recovery = None
    else:
        recovery = float(tw[outside[-1] + 1] - t0)
    return drop, recovery


def observer_metrics(t: np.ndarray, d_hat: np.ndarray, d_true: np.ndarray, t0: float, t_end: float,
                     steady_s: float) -> tuple[float | None, float | None]:
    """(estimation_delay_s, estimation_error_nm) for a disturbance step at t0."""
    before = (t < t0 - 1e-12)
    win = (t >= t0 - 1e-12) & (t < t_end - 1e-12)
    if not win.any() or not before.any():
        return None, None
    tw = t[win]
    steady = win & (t >= tw[-1] - steady_s)
    d0 = d_true[before][-1]
    d1 = float(np.mean(d_true[steady]))
    step = d1 - d0
    err = float(np.mean(np.abs(d_hat[steady] - d_true[steady])))
    if abs(step) < 1e-6:
        return None, err
    prog = (d_hat[win] - d_hat[before][-1]) / step
    reached = np.nonzero(prog >= 0.9)[0]
    delay = float(tw[reached[0]] - t0) if len(reached) else None
    return delay, err


def compute_metrics(signals: dict[str, np.ndarray], scenario: Scenario,
                    has_observer: bool) -> dict[str, float | None]:
    """All :data:`METRIC_KEYS` for one run."""
    t, speed, ref = signals["t"], signals["speed"], signals["speed_ref"]
    m = scenario.metrics
    out: dict[str, float | None] = dict.fromkeys(METRIC_KEYS)
    if m.speed_step_t is not None:
        rise, over, sse = speed_step_metrics(t, speed, ref, m.speed_step_t,
                                             _window_end(scenario, m.speed_step_t), m.steady_window_s)
        out["rise_time_s"], out["overshoot_pct"], out["steady_state_error_rpm"] = rise, over, sse
    if m.load_step_t is not None:
        out["speed_drop_rpm"], out["recovery_time_s"] = load_step_metrics(
            t, speed, ref, m.load_step_t, _window_end(scenario, m.load_step_t))
    if len(t):
        steady = t >= t[-1] - m.steady_window_s
        out["iq_ripple_a"] = float(np.ptp(signals["iq"][steady]))
    if has_observer and m.observer_t is not None:
        out["estimation_delay_s"], out["estimation_error_nm"] = observer_metrics(
            t, signals["d_hat"], signals["d_true"], m.observer_t, _window_end(scenario, m.observer_t),
            m.steady_window_s)
    return {k: _clean(v) for k, v in out.items()}
