"""hil.analysis.metrics against analytic responses: settling, steady-state error only after settling, and the
two recovery bands, each expectation solved by hand (or with brentq on the closed form), not by the module."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from hil.analysis.metrics import load_step_metrics, settled_error, speed_step_metrics

T = np.arange(0, 2000) * 1e-3  # 2 s at 1 kHz


def test_first_order_step_settles_when_the_exponential_enters_the_band_and_has_its_offset_as_sse():
    tau, offset = 0.05, 3.0  # settles at 3000 - 3 rpm: a steady error of 3 rpm
    speed = (3000.0 - offset) * (1.0 - np.exp(-T / tau))
    ref = np.full_like(T, 3000.0)
    rise, over, sse, settle = speed_step_metrics(T, speed, ref, 0.0, 2.0, 0.2)
    # error - final = (3000 - offset) e^{-t/tau}: inside ±1 rpm from t = tau ln(2997), first sample after it
    t_band = tau * math.log(3000.0 - offset)
    assert settle == pytest.approx(math.ceil(t_band / 1e-3) * 1e-3, abs=1e-9)
    assert sse == pytest.approx(offset, abs=1e-6)
    assert over == 0.0
    assert rise == pytest.approx(tau * math.log(9.0), abs=1.5e-3)  # 10 -> 90 % of a first-order step


def test_a_tail_that_settles_only_inside_the_last_window_has_no_steady_state_error():
    # a creep that dies out at 0.9 s: -200 (1 - t/0.9)^2, then 0. The last 0.2 s [0.8, 1) still hold it.
    tw = T[:1000]
    err = -200.0 * np.clip(1.0 - tw / 0.9, 0.0, None) ** 2
    settle, sse = settled_error(tw, err, 0.0, 0.2)
    final = float(np.mean(err[tw >= tw[-1] - 0.2]))  # the definition's "final value"
    # by hand: |err - final| <= 1 once err >= final - 1, i.e. (1 - t/0.9)^2 <= (1 - final) / 200
    t_in = 0.9 * (1.0 - math.sqrt((1.0 - final) / 200.0))
    assert settle == pytest.approx(t_in, abs=1.5e-3)
    assert t_in > tw[-1] - 0.2  # inside the last 0.2 s, not before them
    assert sse is None
    # the same creep over a longer window has settled before its last 0.2 s: then it has a steady error
    settle2, sse2 = settled_error(T, -200.0 * np.clip(1.0 - T / 0.9, 0.0, None) ** 2, 0.0, 0.2)
    assert settle2 == pytest.approx(0.9 * (1.0 - math.sqrt(1.0 / 200.0)), abs=1.5e-3) and sse2 == 0.0


def test_an_oscillation_that_never_dies_is_not_settled():
    tw = T[:1000]
    err = 5.0 * np.sin(2 * np.pi * 7 * tw + 0.3)  # 5 rpm at 7 Hz to the end
    settle, sse = settled_error(tw, err, 0.0, 0.2)
    assert sse is None and (settle is None or settle > tw[-1] - 0.2)


def test_recovery_in_both_bands_of_a_closed_form_dip():
    # error after the load step at t0: A (s/tau) e^{1 - s/tau}, peak A at s = tau, then a slow exponential tail
    t0, a, tau = 1.0, 12.0, 0.01
    s = np.clip(T - t0, 0.0, None)
    err = a * (s / tau) * np.exp(1.0 - s / tau)
    ref = np.full_like(T, 3000.0)
    speed = ref - err
    drop, rec10, rec1 = load_step_metrics(T, speed, ref, t0, 2.0)

    def leave(band: float) -> float:  # the later crossing of the band, past the peak
        return brentq(lambda x: a * (x / tau) * math.exp(1.0 - x / tau) - band, tau, 50 * tau)

    assert drop == pytest.approx(a, rel=1e-6)
    assert rec10 == pytest.approx(math.ceil(round(leave(10.0) / 1e-3, 6)) * 1e-3, abs=1e-9)
    assert rec1 == pytest.approx(math.ceil(round(leave(1.0) / 1e-3, 6)) * 1e-3, abs=1e-9)
    assert rec1 > rec10 * 2.5  # the tight band sees the tail, the wide one only the peak


def test_a_dip_inside_the_wide_band_recovers_at_once_there_but_not_in_the_tight_one():
    t0 = 1.0
    s = np.clip(T - t0, 0.0, None)
    err = 6.0 * np.exp(-s / 0.05) * (T >= t0)
    ref = np.full_like(T, 3000.0)
    drop, rec10, rec1 = load_step_metrics(T, ref - err, ref, t0, 2.0)
    assert rec10 == 0.0
    assert rec1 == pytest.approx(math.ceil(round(0.05 * math.log(6.0) / 1e-3, 6)) * 1e-3, abs=1e-9)
