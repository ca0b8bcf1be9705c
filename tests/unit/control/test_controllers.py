"""Controllers and the closed loop against independent expectations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hil.config import gain_set, load_plant_config, load_scenario
from hil.control import has_observer, make_controller, nominal_model
from hil.control.smdo import SlidingModeDisturbanceObserver
from hil.errors import ConfigError
from hil.analysis.metrics import compute_metrics
from hil.app.sim import simulate
from tests.conftest import CONTROLLERS
from tests.unit.test_envelope import brute_force_envelope

CFG = load_plant_config()
RAD = 2 * math.pi / 60


def envelope_rise_time(cfg=CFG) -> float:
    """10->90 % of 0->3000 rpm at the torque envelope (MTPA and field weakening inside I_max and Vdc/sqrt(3),
    brute-force over the (id, iq) plane in tests/unit/test_envelope.py), integrating J dw/dt = T_max(w) - B w
    with solve_ivp."""
    j, b = cfg.mechanics.inertia_kgm2, cfg.mechanics.friction_nms_per_rad
    rpms = np.linspace(0.0, 3300.0, 67)
    table = np.array([brute_force_envelope(cfg, r, n=601)[0] for r in rpms])

    def t_max(w: float) -> float:
        return float(np.interp(w / RAD, rpms, table))

    def hit(frac: float):
        ev = lambda _t, y: y[0] - frac * 3000 * RAD  # noqa: E731
        ev.terminal = frac == 0.9
        return ev

    sol = solve_ivp(lambda _t, y: [(t_max(y[0]) - b * y[0]) / j], (0, 2), [0.0],
                    events=[hit(0.1), hit(0.9)], max_step=1e-4, rtol=1e-9)
    return float(sol.t_events[1][0] - sol.t_events[0][0])


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_speed_step_rise_is_within_5_percent_of_the_torque_envelope(controller: str) -> None:
    limit = envelope_rise_time()
    _, gains = gain_set(None)
    scenario = load_scenario("paper-speed-step")
    m = compute_metrics(simulate(scenario, controller, gains, CFG), scenario, has_observer(controller))
    assert m["rise_time_s"] is not None
    assert limit <= m["rise_time_s"] + 1e-3  # cannot beat physics (1 ms sampling grid)
    assert m["rise_time_s"] <= 1.05 * limit


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_each_controller_settles_on_the_step_without_large_overshoot(controller: str) -> None:
    _, gains = gain_set(None)
    scenario = load_scenario("paper-speed-step")
    s = simulate(scenario, controller, gains, CFG)
    m = compute_metrics(s, scenario, has_observer(controller))
    assert m["overshoot_pct"] < 10.0
    assert m["steady_state_error_rpm"] < 1.0
    assert abs(s["speed"][-1] - 3000.0) < 2.0


def test_observer_converges_to_a_constant_load_and_the_loop_rejects_it() -> None:
    _, gains = gain_set(None)
    scenario = load_scenario("paper-observer")
    s = simulate(scenario, "smc-smdo", gains, CFG)
    tail = s["t"] > 1.8
    # lumped disturbance in torque units: load + friction (40 + 0.005 * 314 N*m)
    expected = 40.0 + CFG.mechanics.friction_nms_per_rad * 3000 * RAD
    assert np.mean(s["d_hat"][tail]) == pytest.approx(expected, abs=0.2)
    assert np.max(np.abs(s["speed"][tail] - 3000.0)) < 2.0


def test_smdo_alone_estimates_a_constant_disturbance() -> None:
    # open loop: w' = a0*iq - d with d constant; the observer's d_hat must converge to d
    model = nominal_model(CFG)
    obs = SlidingModeDisturbanceObserver(model, omega_o=150.0, phi0=2.0)
    d, iq, w = 50.0, 20.0, 100.0
    for _ in range(2000):
        obs.update(w, iq)
        w += model.ts_s * (model.a0 * iq - d)
    assert obs.d_hat == pytest.approx(d, rel=1e-3)
    assert obs.torque_estimate_nm == pytest.approx(d * model.inertia_kgm2, rel=1e-3)


def test_current_limit_is_shared_and_respected() -> None:
    _, gains = gain_set(None)
    model = nominal_model(CFG)
    for name in CONTROLLERS:
        c = make_controller(name, gains, model)
        out = c.step(3000.0, 0.0, 0.0)
        assert out.iq_ref_a == pytest.approx(CFG.inverter.i_max_a)
        out = c.step(-3000.0, 0.0, 0.0)
        assert abs(out.iq_ref_a) <= CFG.inverter.i_max_a


def test_unknown_controller_is_a_config_error() -> None:
    _, gains = gain_set(None)
    with pytest.raises(ConfigError, match="unknown controller 'lqr'"):
        make_controller("lqr", gains, nominal_model(CFG))
