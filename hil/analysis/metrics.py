"""The paper's Table 2 metrics, computed from a run's signals.

Definitions (all from the true plant signals, speeds in rpm):

- ``rise_time_s``: time from 10 % to 90 % of the speed step (first crossings).
- ``overshoot_pct``: largest excursion beyond the new reference, in % of the step (0 if none).
- ``settling_time_s``: from the step until the speed error stays within ±1 rpm (:data:`SETTLE_BAND_RPM`) of
  its final value (its mean over the last ``steady_window_s`` before the next event) up to that event;
  ``null`` if it is still outside the band at the end.
- ``steady_state_error_rpm``: mean |ref - speed| over the last ``steady_window_s`` before the next event, but
  only when the speed has settled (as above) before that window starts; ``null`` ("not settled within the
  window") when the window still holds the transient (a creep or a slow tail is not a steady state).
- ``speed_drop_rpm``: largest ref - speed after the load step.
- ``recovery_time_s``: from the load step until the speed is back within ±10 rpm
  (:data:`RECOVERY_BAND_RPM`) of the reference and stays there (``null`` if it never does before the window
  ends; 0 if it never left the band).
- ``recovery_time_1rpm_s``: the same for a ±1 rpm band (:data:`RECOVERY_TIGHT_BAND_RPM`): the ±10 rpm band
  is barely below a well-tuned loop's drop, so there the recovery mostly measures the width of the peak.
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
RECOVERY_TIGHT_BAND_RPM = 1.0
SETTLE_BAND_RPM = 1.0
METRIC_KEYS = ("rise_time_s", "overshoot_pct", "steady_state_error_rpm", "speed_drop_rpm",
               "recovery_time_s", "iq_ripple_a", "estimation_delay_s", "estimation_error_nm",
               "settling_time_s", "recovery_time_1rpm_s")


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


def _time_back_in_band(tw: np.ndarray, err: np.ndarray, band: float, t0: float) -> float | None:
    """From t0 until ``|err|`` <= band for good (0 if never outside; None if outside at the end)."""
    outside = np.nonzero(np.abs(err) > band)[0]
    if len(outside) == 0:
        return 0.0
    if outside[-1] == len(err) - 1:
        return None
    return float(tw[outside[-1] + 1] - t0)


def settled_error(tw: np.ndarray, err: np.ndarray, t0: float,
                  steady_s: float) -> tuple[float | None, float | None]:
    """(settling_time_s, steady_state_error_rpm) of the error ``err`` (ref - speed) over a window from t0.

    Settled: within ±SETTLE_BAND_RPM of its final value (mean over the last ``steady_s``) from then on. The
    steady-state error is the mean |err| over the last ``steady_s``, reported only if the error settled
    before that stretch began (otherwise the stretch still holds the transient: None).
    """
    steady = tw >= tw[-1] - steady_s
    final = float(np.mean(err[steady]))
    settle = _time_back_in_band(tw, err - final, SETTLE_BAND_RPM, t0)
    if settle is None:
        return None, None
    settled_before_window = t0 + settle <= tw[steady][0] + 1e-12
    return settle, (float(np.mean(np.abs(err[steady]))) if settled_before_window else None)


def speed_step_metrics(t: np.ndarray, speed: np.ndarray, ref: np.ndarray, t0: float, t_end: float,
                       steady_s: float) -> tuple[float | None, float | None, float | None, float | None]:
    """(rise_time_s, overshoot_pct, steady_state_error_rpm, settling_time_s) for a step at t0 in [t0, t_end)."""
    win = (t >= t0 - 1e-12) & (t < t_end - 1e-12)
    if not win.any():
        return None, None, None, None
    tw, sw, rw = t[win], speed[win], ref[win]
    r0, r1 = sw[0], rw[-1]
    delta = r1 - r0
    if abs(delta) < 1e-9:
        return None, None, None, None
    prog = (sw - r0) / delta
    above10 = np.nonzero(prog >= 0.1)[0]
    above90 = np.nonzero(prog >= 0.9)[0]
    rise = None
    if len(above10) and len(above90):
        rise = tw[above90[0]] - tw[above10[0]]
    over = max(0.0, float(np.max(prog) - 1.0) * 100.0)
    settle, sse = settled_error(tw, rw - sw, t0, steady_s)
    return rise, over, sse, settle


def load_step_metrics(t: np.ndarray, speed: np.ndarray, ref: np.ndarray, t0: float,
                      t_end: float) -> tuple[float | None, float | None, float | None]:
    """(speed_drop_rpm, recovery_time_s, recovery_time_1rpm_s) for a load step at t0 within [t0, t_end)."""
    win = (t >= t0 - 1e-12) & (t < t_end - 1e-12)
    if not win.any():
        return None, None, None
    tw = t[win]
    err = ref[win] - speed[win]
    return (float(np.max(err)), _time_back_in_band(tw, err, RECOVERY_BAND_RPM, t0),
            _time_back_in_band(tw, err, RECOVERY_TIGHT_BAND_RPM, t0))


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
        (out["rise_time_s"], out["overshoot_pct"], out["steady_state_error_rpm"],
         out["settling_time_s"]) = speed_step_metrics(t, speed, ref, m.speed_step_t,
                                                      _window_end(scenario, m.speed_step_t), m.steady_window_s)
    if m.load_step_t is not None:
        out["speed_drop_rpm"], out["recovery_time_s"], out["recovery_time_1rpm_s"] = load_step_metrics(
            t, speed, ref, m.load_step_t, _window_end(scenario, m.load_step_t))
    if len(t):
        steady = t >= t[-1] - m.steady_window_s
        out["iq_ripple_a"] = float(np.ptp(signals["iq"][steady]))
    if has_observer and m.observer_t is not None:
        out["estimation_delay_s"], out["estimation_error_nm"] = observer_metrics(
            t, signals["d_hat"], signals["d_true"], m.observer_t, _window_end(scenario, m.observer_t),
            m.steady_window_s)
    return {k: _clean(v) for k, v in out.items()}
