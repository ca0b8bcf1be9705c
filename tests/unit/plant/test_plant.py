"""The plant against independent expectations: analytic solutions, solve_ivp, hand-computed forces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hil.config import PlantConfig, load_plant_config
from hil.plant.motor import electrical_step, torque
from hil.plant.system import X_W, Plant
from hil.plant.loads.vehicle import road_force

CFG = load_plant_config()
M = CFG.motor
RPM = 60.0 / (2.0 * math.pi)


def with_changes(cfg: PlantConfig, **sections: dict) -> PlantConfig:
    data = cfg.model_dump()
    for section, values in sections.items():
        data[section].update(values)
    return PlantConfig.model_validate(data)


def test_locked_rotor_rl_step_matches_analytic_exponential() -> None:
    v, h = 24.0, 50e-6
    i_d = i_q = 0.0
    for n in range(1, 401):
        i_d, i_q = electrical_step(i_d, i_q, v, v, 0.0, M.rs_ohm, M.ld_h, M.lq_h, M.flux_wb, h)
        t = n * h
        expected = v / M.rs_ohm * (1.0 - math.exp(-M.rs_ohm * t / M.ld_h))
        assert i_d == pytest.approx(expected, rel=1e-10, abs=1e-10)
        assert i_q == pytest.approx(expected, rel=1e-10, abs=1e-10)


@pytest.mark.parametrize("ld,lq", [(3.5e-3, 3.5e-3), (2.0e-3, 5.5e-3)])
def test_electrical_step_matches_solve_ivp_at_speed(ld: float, lq: float) -> None:
    rs, flux, we, vd, vq, h = M.rs_ohm, M.flux_wb, 900.0, -120.0, 260.0, 50e-6

    def f(_t: float, x: np.ndarray) -> list[float]:
        i_d, i_q = x
        return [(vd - rs * i_d + we * lq * i_q) / ld, (vq - rs * i_q - we * ld * i_d - we * flux) / lq]

    ref = solve_ivp(f, (0.0, 40 * h), [10.0, 50.0], rtol=1e-11, atol=1e-11, t_eval=[40 * h]).y[:, -1]
    i_d, i_q = 10.0, 50.0
    for _ in range(40):
        i_d, i_q = electrical_step(i_d, i_q, vd, vq, we, rs, ld, lq, flux, h)
    assert i_d == pytest.approx(ref[0], abs=1e-6)
    assert i_q == pytest.approx(ref[1], abs=1e-6)


def test_torque_constant_is_one_and_a_half_p_flux() -> None:
    kt = 1.5 * M.pole_pairs * M.flux_wb
    assert M.torque_constant == pytest.approx(0.87)
    assert torque(0.0, 100.0, M.flux_wb, M.ld_h, M.lq_h, M.pole_pairs) == pytest.approx(kt * 100.0)
    # and in the running plant: steady Te / iq
    plant = Plant(with_changes(CFG, mechanics={"inertia_kgm2": 1e9}))
    plant.x[X_W] = 1000 / RPM
    for _ in range(300):  # the current loop leaves a slow Rs/L mode after the step: let it settle
        plant.step_cycle(60.0)
    assert plant.i_q == pytest.approx(60.0, abs=1e-3)
    assert plant.torque_nm / plant.i_q == pytest.approx(kt, rel=1e-4)


def test_torque_limited_acceleration_time_is_j_dw_over_t() -> None:
    # no voltage limit (huge Vdc), no friction: w(t) = Kt*iq*t/J once the current has risen
    cfg = with_changes(CFG, inverter={"vdc_v": 1e6}, mechanics={"friction_nms_per_rad": 0.0})
    plant = Plant(cfg)
    iq = 200.0
    target = 3000 / RPM
    n = 0
    while plant.speed_rad_s < target and n < 10_000:
        plant.step_cycle(iq)
        n += 1
    t_sim = n * 1e-3
    t_expected = cfg.mechanics.inertia_kgm2 * target / (M.torque_constant * iq)
    # the current loop lags by ~1/wc + one PWM period (~0.4 ms); the cycle grid adds up to 1 ms
    assert t_sim == pytest.approx(t_expected, abs=1.5e-3)


def test_steady_speed_under_constant_load() -> None:
    # with iq held at the value that balances load + friction at w, the shaft settles where
    # Kt*iq = TL + B*w: w = (Kt*iq - TL)/B, independently of where it starts
    cfg = CFG
    b, load, kt = cfg.mechanics.friction_nms_per_rad, 40.0, M.torque_constant
    iq = (load + b * 1500 / RPM) / kt
    plant = Plant(with_changes(cfg, mechanics={"inertia_kgm2": 0.002}))
    plant.x[X_W] = 1400 / RPM
    for _ in range(3000):
        plant.step_cycle(iq, load_torque_nm=load)
    w_expected = (kt * iq - load) / b
    assert plant.speed_rad_s == pytest.approx(w_expected, rel=1e-4)
    assert plant.torque_nm == pytest.approx(load + b * plant.speed_rad_s, rel=1e-5)


def test_voltage_limit_caps_current_on_the_voltage_circle() -> None:
    # current mode (no field weakening), (id*, iq*) = (0, 250) at 3000 rpm: more than the voltage allows; the
    # limiter scales the demand back along its direction, and the steady currents sit on the voltage circle
    cfg = with_changes(CFG, mechanics={"inertia_kgm2": 1e9}, inverter={"field_weakening": False})
    plant = Plant(cfg)
    rpm = 3000.0
    plant.x[X_W] = rpm / RPM
    for _ in range(300):
        plant.step_cycle(250.0)
    we = M.pole_pairs * rpm / RPM
    vmax = cfg.inverter.vdc_v / math.sqrt(3)
    i_d, i_q = plant.i_d, plant.i_q
    vd = M.rs_ohm * i_d - we * M.lq_h * i_q
    vq = M.rs_ohm * i_q + we * (M.ld_h * i_d + M.flux_wb)
    assert plant.voltage_limited == 1.0
    assert math.hypot(vd, vq) == pytest.approx(vmax, rel=0.01)
    assert 0.0 < i_q < 250.0
    assert math.hypot(plant.x[3], plant.x[4]) <= vmax * (1 + 1e-12)


def test_power_balance_during_acceleration() -> None:
    plant = Plant(CFG)
    for _ in range(400):
        plant.step_cycle(250.0, load_torque_nm=20.0)
    e = plant.energies()
    w_mag = 1.5 * 0.5 * (M.ld_h * plant.i_d**2 + M.lq_h * plant.i_q**2)
    # electrical in = copper loss + mechanical out (shaft) + stored magnetic energy
    assert e["electrical_in"] == pytest.approx(e["copper"] + e["shaft"] + w_mag, rel=0.01)
    # shaft work = kinetic energy + friction + load
    ke = 0.5 * plant.inertia * plant.speed_rad_s**2
    assert e["shaft"] == pytest.approx(ke + e["friction"] + e["load"], rel=0.01)


def test_vehicle_road_force_matches_hand_computed_forces() -> None:
    v = CFG.vehicle
    speed_ms, grade = 15.0, 6.0
    alpha = math.atan(0.06)
    by_hand = (0.012 * 1200 * 9.81 * math.cos(alpha) + 0.5 * 1.2 * 0.30 * 2.1 * 15.0**2
               + 1200 * 9.81 * math.sin(alpha))
    got = road_force(speed_ms, grade, v.mass_kg, v.rolling_coeff, v.drag_coeff, v.frontal_area_m2,
                     v.air_density_kgm3, v.gravity_ms2)
    assert got == pytest.approx(by_hand, rel=1e-12)
    # reflected inertia m Rw^2 / (G^2 eta) ~ 2.2 kg m^2
    assert v.reflected_inertia == pytest.approx(1200 * 0.29**2 / (49 * 0.95))
    assert 2.1 < v.reflected_inertia < 2.3


def _ft_by_hand(rpm: float, grade_pct: float) -> float:
    v = rpm / RPM * 0.29 / 7.0
    alpha = math.atan(grade_pct / 100.0)
    return (0.012 * 1200 * 9.81 * math.cos(alpha) + 0.5 * 1.2 * 0.30 * 2.1 * v * v
            + 1200 * 9.81 * math.sin(alpha))


def _steady_vehicle_load(rpm: float, grade_pct: float) -> float:
    """Mean load torque at the motor over one cycle at (nearly) constant speed, gates blocked."""
    plant = Plant(with_changes(CFG, mechanics={"inertia_kgm2": 1e9}), load="vehicle")
    plant.x[X_W] = rpm / RPM
    plant.step_cycle(0.0, enabled=False, grade_pct=grade_pct)
    return plant.load_nm


def test_gear_divides_by_eta_when_the_motor_drives_the_wheels() -> None:
    ft = _ft_by_hand(1000.0, 6.0)
    assert ft > 0
    assert _steady_vehicle_load(1000.0, 6.0) == pytest.approx(0.29 * ft / (7.0 * 0.95), rel=1e-6)


def test_gear_multiplies_by_eta_when_the_wheels_drive_the_motor() -> None:
    # downhill at -6 % and 1000 rpm: the road pushes, the gear passes eta of it on (issue 9: -21.92 N*m)
    ft = _ft_by_hand(1000.0, -6.0)
    got = _steady_vehicle_load(1000.0, -6.0)
    assert got == pytest.approx(0.29 * ft * 0.95 / 7.0, rel=1e-6)
    assert got == pytest.approx(-21.92, abs=0.01)


def test_vehicle_power_flow_through_the_gear_loses_in_both_directions() -> None:
    # regenerative braking on the flat: motor torque negative, road and inertia drive the motor; the gear
    # torque at the motor is T_w*eta/G, so the shaft decelerates with the driven-branch inertia
    plant = Plant(CFG, load="vehicle")
    plant.x[X_W] = 3000 / RPM
    w0 = plant.speed_rad_s
    plant.step_cycle(0.0, enabled=False)
    v = CFG.vehicle
    j_driven = CFG.mechanics.inertia_kgm2 + v.mass_kg * v.wheel_radius_m**2 * v.gear_efficiency / v.gear_ratio**2
    tl = 0.29 * _ft_by_hand(3000.0, 0.0) * 0.95 / 7.0
    expected = (tl + CFG.mechanics.friction_nms_per_rad * w0) / j_driven
    assert (w0 - plant.speed_rad_s) / 1e-3 == pytest.approx(expected, rel=1e-3)


def test_bench_dyno_does_not_drive_a_tripped_machine_backwards() -> None:
    plant = Plant(CFG)  # bench
    plant.x[X_W] = 300 / RPM
    speeds = []
    for _ in range(2000):  # 2 s with the gates blocked under a 20 N*m dyno torque
        plant.step_cycle(0.0, enabled=False, load_torque_nm=20.0)
        speeds.append(plant.speed_rpm)
    # it stops (J w / (TL + B w) ~ 0.16 s) and stays at zero, it is not spun backwards
    assert speeds[300] == 0.0 and min(speeds) == 0.0 and speeds[-1] == 0.0
    # the deceleration before standstill is the full dyno torque
    assert speeds[49] == pytest.approx(300 - 50e-3 * RPM * (20.0 + 0.005 * 290 / RPM) / 0.1, abs=1.0)


def test_bench_dyno_drives_reverse_when_the_scenario_asks() -> None:
    plant = Plant(CFG, load_params={"drive_reverse": 1.0})
    for _ in range(100):
        plant.step_cycle(0.0, enabled=False, load_torque_nm=20.0)
    assert plant.speed_rpm == pytest.approx(-0.1 * 20.0 / 0.1 * RPM, rel=0.01)


def test_a_motoring_machine_pulls_away_from_a_held_standstill() -> None:
    plant = Plant(CFG)
    for _ in range(50):
        plant.step_cycle(0.0, enabled=False, load_torque_nm=20.0)
    assert plant.speed_rpm == 0.0
    for _ in range(100):
        plant.step_cycle(100.0, load_torque_nm=20.0)  # 87 N*m > 20 N*m
    assert plant.speed_rpm == pytest.approx((87.0 - 20.0) / 0.1 * 0.1 * RPM, rel=0.03)


def test_vehicle_coasts_down_by_road_load() -> None:
    plant = Plant(CFG, load="vehicle")
    plant.x[X_W] = 3000 / RPM
    plant.step_cycle(0.0, enabled=False, grade_pct=10.0)  # uphill: the road brakes the car through the gear
    w0 = 3000 / RPM
    decel = (w0 - plant.speed_rad_s) / 1e-3
    tl0 = 0.29 * _ft_by_hand(3000.0, 10.0) / (7.0 * 0.95)
    expected = (tl0 + CFG.mechanics.friction_nms_per_rad * w0) / plant.inertia
    assert decel == pytest.approx(expected, rel=1e-3)
