"""The drive's torque-speed envelope, measured in simulation, against an independent brute-force envelope;
the current loop recovering from every point of it (no latch)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.config import PlantConfig, load_plant_config
from hil.plant.system import X_W, Plant, firmware_refs

CFG = load_plant_config()
M = CFG.motor
RPM = 60.0 / (2.0 * math.pi)
KT = M.torque_constant
SPEEDS_RPM = (0.0, 500.0, 1068.0, 1500.0, 2000.0, 3000.0, 4500.0, 6000.0, 8000.0, 10000.0)


def _cfg(**motor: float) -> PlantConfig:
    data = CFG.model_dump()
    data["mechanics"]["inertia_kgm2"] = 1e9  # the speed is held: a dyno in speed mode
    data["motor"].update(motor)
    return PlantConfig.model_validate(data)


def brute_force_envelope(cfg: PlantConfig, rpm: float, n: int = 1201) -> tuple[float, float]:
    """(max motoring, max braking |T|) over a dense (id, iq) grid inside the current and voltage limits."""
    m, inv = cfg.motor, cfg.inverter
    we = m.pole_pairs * rpm / RPM
    ids, iqs = np.meshgrid(np.linspace(-inv.i_max_a, 0.0, n), np.linspace(-inv.i_max_a, inv.i_max_a, 2 * n - 1))
    vd = m.rs_ohm * ids - we * m.lq_h * iqs
    vq = m.rs_ohm * iqs + we * (m.ld_h * ids + m.flux_wb)
    ok = (ids**2 + iqs**2 <= inv.i_max_a**2) & (vd**2 + vq**2 <= (inv.vdc_v / math.sqrt(3.0)) ** 2)
    t = 1.5 * m.pole_pairs * (m.flux_wb + (m.ld_h - m.lq_h) * ids) * iqs
    return float(t[ok].max()), float(-t[ok].min())


def measured_torque(cfg: PlantConfig, rpm: float, torque_demand: float, cycles: int = 60) -> float:
    plant = Plant(cfg)
    plant.x[X_W] = rpm / RPM
    for _ in range(cycles):
        plant.step_cycle(torque_demand / KT)
    return plant.torque_nm


def test_brute_force_envelope_reproduces_the_design_facts() -> None:
    # DESIGN.md 1b (750 V, 250 A): 217 N*m to 1068 rpm, 121 at 2000, 81 at 3000, 41 at 6000, 31 at 8000, 24 at 10k
    for rpm, t in ((1000, 217.5), (2000, 121), (3000, 81), (6000, 41), (8000, 31), (10000, 24.5)):
        assert brute_force_envelope(CFG, rpm)[0] == pytest.approx(t, rel=0.02)


@pytest.mark.parametrize("ld,lq", [(3.5e-3, 3.5e-3), (2.0e-3, 5.0e-3)])
def test_steady_envelope_in_simulation_matches_the_analytic_one(ld: float, lq: float) -> None:
    cfg = _cfg(ld_h=ld, lq_h=lq)
    for rpm in SPEEDS_RPM:
        t_mot, t_brk = brute_force_envelope(cfg, rpm)
        for sign, t_env in ((1.0, t_mot), (-1.0, t_brk)):
            for frac in (0.25, 0.5, 0.9, 1.0, 1.5):
                demand = sign * frac * t_env
                got = measured_torque(cfg, rpm, demand)
                expected = sign * min(frac, 1.0) * t_env
                assert got == pytest.approx(expected, abs=0.02 * t_env), (rpm, sign, frac)
        # a demand far beyond the envelope gets its edge, not less
        assert measured_torque(cfg, rpm, 2000.0) == pytest.approx(t_mot, rel=0.02)
        assert measured_torque(cfg, rpm, -2000.0) == pytest.approx(-t_brk, rel=0.02)


def _reference_iq(plant: Plant, command_a: float) -> float:
    return firmware_refs(plant.drive[0], plant.speed_rad_s, command_a, 0.0)[1]


@pytest.mark.parametrize("rpm", [0.0, 2200.0, 6000.0, 10000.0])
def test_a_current_step_from_any_envelope_point_to_any_other_is_followed(rpm: float) -> None:
    cfg = _cfg()
    t_mot, t_brk = brute_force_envelope(cfg, rpm)
    points = [f * t_brk for f in (-1.0, -0.5)] + [0.0] + [f * t_mot for f in (0.5, 1.0)]
    for start in points:
        for target in points:
            if start == target:
                continue
            plant = Plant(cfg)
            plant.x[X_W] = rpm / RPM
            for _ in range(40):
                plant.step_cycle(start / KT)
            iq_star = _reference_iq(plant, target / KT)
            for _ in range(5):  # 5 ms
                plant.step_cycle(target / KT)
            assert abs(plant.i_q - iq_star) < 2.0, (rpm, start, target, plant.i_q, iq_star)
            for _ in range(5):  # and it stays there
                plant.step_cycle(target / KT)
                assert abs(plant.i_q - iq_star) < 2.0, (rpm, start, target, plant.i_q, iq_star)


def test_full_regeneration_at_2200_rpm_no_longer_latches() -> None:
    # issue 9: the d-first limiter held iq near -138 A at 2200 rpm whatever was commanded
    cfg = _cfg()
    plant = Plant(cfg)
    plant.x[X_W] = 2200 / RPM
    for _ in range(50):
        plant.step_cycle(-250.0)
    assert plant.i_q < -120
    for _ in range(10):
        plant.step_cycle(50.0)
    assert plant.i_q == pytest.approx(50.0, abs=1.0)
