"""hil.analysis.linear: the linearised speed loops and their sensitivity peaks, against independent expectations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.config import GainSet, PlantConfig, gain_set, load_plant_config
from hil.control import make_controller, nominal_model
from hil.control.base import RAD_S_PER_RPM
from hil.analysis.linear import (Loop, loop, pi_equivalent, pi_ss, plant_model, sensitivity_peak, smc_ss,
                        worst_ms)
from hil.plant.system import Plant


def _cfg(**mech) -> PlantConfig:
    base = load_plant_config()
    return base.model_copy(update={"mechanics": base.mechanics.model_copy(update=mech)})


def _gains(**groups) -> GainSet:
    _, g = gain_set("fair")
    return g.replaced(**groups)


# ------------------------------------------------------------------------------- hand-checkable loop
def test_p_loop_on_integrator_with_delay_matches_hand_calculation():
    """Ideal current loop, B = 0, P control: L(z) = k / (z (z - 1)) with k = kp*a*T.

    By hand: arg L = -(3*theta/2 + pi/2) reaches -pi at theta = pi/3, where |z (z - 1)| = 1, so the gain
    margin is exactly 1/k. Ms is checked against a brute-force evaluation of |z(z-1)| / |z^2 - z + k|.
    """
    cfg = _cfg(friction_nms_per_rad=0.0)
    model = nominal_model(cfg)
    a, ts = model.a0, model.ts_s
    k = 0.5
    kp = k / (a * ts)
    lp = Loop(plant_model(cfg, "ideal"), pi_ss(kp, 0.0, ts))
    mg = lp.margins()
    assert mg["gain_margin"] == pytest.approx(1.0 / k, rel=1e-6)
    assert mg["gain_margin_w"] == pytest.approx(math.pi / 3.0 / ts, rel=1e-6)

    theta = np.linspace(1e-6, math.pi, 2_000_001)
    z = np.exp(1j * theta)
    ms_direct = float(np.max(np.abs(z * (z - 1.0)) / np.abs(z * z - z + k)))
    ms, _w = lp.ms()
    assert ms == pytest.approx(ms_direct, rel=1e-6)
    # and the textbook bound Ms >= GM / (GM - 1)
    assert ms >= mg["gain_margin"] / (mg["gain_margin"] - 1.0) - 1e-9


def test_p_loop_closed_loop_poles_are_the_roots_of_the_characteristic_polynomial():
    cfg = _cfg(friction_nms_per_rad=0.0)
    model = nominal_model(cfg)
    k = 0.2
    lp = Loop(plant_model(cfg, "ideal"), pi_ss(k / (model.a0 * model.ts_s), 0.0, model.ts_s))
    poles = np.sort_complex(lp.closed_loop_poles())
    expected = np.sort_complex(np.roots([1.0, -1.0, k]))  # states: speed, held command
    np.testing.assert_allclose(poles, expected, atol=1e-9)


@pytest.mark.parametrize("name", ["pi", "smc-sat", "smc-smdo"])
def test_gain_margin_predicts_instability(name):
    """Scaling the whole controller by GM moves a closed-loop pole onto the unit circle."""
    cfg = load_plant_config()
    lp = loop(name, gain_set("fair")[1], cfg)
    gm = lp.margins()["gain_margin"]
    c = lp.ctrl
    for factor, stable in ((0.97 * gm, True), (1.03 * gm, False)):
        scaled = type(c)(c.a, c.b, c.c * factor, c.d * factor, c.ts)
        assert Loop(lp.plant, scaled).stable is stable


# ------------------------------------------------------------------------- models vs the real code
def test_exact_plant_model_matches_the_numba_plant():
    """Open loop from rest under small iq commands: the linear 1 kHz model vs Plant.step_cycle."""
    cfg = load_plant_config()
    pm = plant_model(cfg, "exact")
    plant = Plant(cfg, "bench")
    rng = np.random.default_rng(1)
    u = rng.uniform(-5.0, 5.0, 300)
    x = np.zeros(pm.a.shape[0])
    prev = 0.0
    for k in range(len(u)):
        y_lin = pm.c @ x
        w_nl, iq_nl = plant.speed_rad_s, plant.i_q
        assert y_lin[0] == pytest.approx(w_nl, rel=2e-3, abs=2e-4)
        assert y_lin[1] == pytest.approx(iq_nl, rel=2e-3, abs=2e-3)
        x = pm.a @ x + pm.b[:, 0] * u[k]
        plant.step_cycle(prev)  # the command of cycle k-1 is applied over cycle k
        prev = u[k]


def test_first_order_current_model_is_close_to_exact():
    cfg = load_plant_config()
    g = gain_set("fair")[1]
    for name in ("pi", "smc-smdo"):
        exact = loop(name, g, cfg, current="exact").ms()[0]
        first = loop(name, g, cfg, current="first-order").ms()[0]
        assert first == pytest.approx(exact, rel=0.03)


def _drive(name: str, gains: GainSet, cfg: PlantConfig, w: np.ndarray, iq: np.ndarray) -> np.ndarray:
    ctrl = make_controller(name, gains, nominal_model(cfg))
    ctrl.reset(0.0)
    return np.array([ctrl.step(0.0, wk / RAD_S_PER_RPM, ik).iq_ref_a for wk, ik in zip(w, iq)])


def _linear(ss, w: np.ndarray, iq: np.ndarray) -> np.ndarray:
    x = np.zeros(ss.a.shape[0])
    out = []
    for wk, ik in zip(w, iq):
        y = np.array([wk, ik])
        out.append(float((ss.c @ x + ss.d @ y)[0]))
        x = ss.a @ x + ss.b @ y
    return np.array(out)


@pytest.mark.parametrize("name", ["pi", "smc-sat", "smc-smdo"])
def test_controller_models_match_the_controllers_inside_their_layers(name):
    """Random small inputs (reference 0): the state-space controllers reproduce the real step()."""
    cfg = load_plant_config()
    gains = _gains(**{"smc-sat": {"c": 40.0, "k1": 90.0, "k3": 30.0, "phi": 50.0},
                      "smc-smdo": {"c": 20.0, "k1": 120.0, "k3": 20.0, "phi": 50.0,
                                   "omega_o": 300.0, "phi0": 50.0}})
    rng = np.random.default_rng(7)
    w = rng.normal(0.0, 0.2, 400)
    iq = rng.normal(0.0, 2.0, 400)
    got = _linear(loop(name, gains, cfg).ctrl, w, iq)
    want = _drive(name, gains, cfg, w, iq)
    assert np.max(np.abs(want)) < gains.of("pi").kp * 10  # stayed far from the current limit
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_smc_sat_is_a_pi_inside_the_layer():
    cfg = load_plant_config()
    a0, ts = nominal_model(cfg).a0, nominal_model(cfg).ts_s
    c, k1, g = 30.0, 80.0, 4.0
    kp, ki = pi_equivalent(c, k1, g, a0)
    a = Loop(plant_model(cfg), smc_ss(c, k1, g, a0, ts))
    b = Loop(plant_model(cfg), pi_ss(kp, ki, ts))
    th = np.geomspace(1e-4, math.pi, 200)
    np.testing.assert_allclose(a.loop_gain(th), b.loop_gain(th), rtol=1e-10)


def test_break_points_coincide_without_iq_feedback_and_worst_ms():
    cfg = load_plant_config()
    g = gain_set("fair")[1]
    for name in ("pi", "smc-sat"):
        assert loop(name, g, cfg, break_at="speed").ms()[0] == pytest.approx(loop(name, g, cfg).ms()[0])
        assert worst_ms(name, g, cfg) == pytest.approx(sensitivity_peak(name, g, cfg))
    both = [loop("smc-smdo", g, cfg, break_at=b).ms()[0] for b in ("input", "speed")]
    assert worst_ms("smc-smdo", g, cfg) == pytest.approx(max(both))


def test_fair_set_respects_the_bound_and_unstable_loops_report_inf():
    cfg = load_plant_config()
    g = gain_set("fair")[1]
    for name in ("pi", "smc-sign", "smc-sat", "smc-smdo"):
        assert worst_ms(name, g, cfg) <= 1.6 + 1e-6
    hot = _gains(pi={"kp": 500.0, "ki": 0.0})
    assert sensitivity_peak("pi", hot, cfg) == math.inf


def test_c_zero_smdo_has_no_spurious_pole_at_one():
    cfg = load_plant_config()
    g = _gains(**{"smc-smdo": {"c": 0.0, "k1": 100.0, "k3": 1.0, "phi": 1.0, "omega_o": 300.0, "phi0": 1.0}})
    lp = loop("smc-smdo", g, cfg)
    assert lp.stable
    assert math.isfinite(lp.ms()[0])
