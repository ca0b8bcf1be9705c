"""The battery against hand calculations: OCV over SOC from the cell table, the R-int sag under a known
DC power, the charge drawn, and the controllers' envelope following the measured DC voltage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.config import load_plant_config
from hil.control import nominal_model
from hil.control.base import follow_vdc
from hil.plant.battery import battery_current, ocv
from hil.plant.system import Plant, drive_record

CFG = load_plant_config()
B = CFG.battery


def _cell_ocv(soc: float) -> float:
    """The configured cell curve, piecewise linear between its breakpoints (by hand, no numpy)."""
    pts = list(zip(B.ocv_soc, B.ocv_cell_v))
    for (s0, v0), (s1, v1) in zip(pts, pts[1:]):
        if s0 <= soc <= s1:
            return v0 + (soc - s0) / (s1 - s0) * (v1 - v0)
    raise AssertionError(soc)


@pytest.mark.parametrize("soc", [0.0, 0.15, 0.5, 0.9, 1.0])
def test_pack_ocv_is_the_cell_curve_times_the_cells_in_series(soc: float) -> None:
    d = drive_record(CFG, battery=True)[0]
    # on the record's 0.05 grid the pack curve is the cell's exactly; between its points within 0.5 %
    assert ocv(d, soc) == pytest.approx(B.cells_series * _cell_ocv(soc), rel=1e-12 if soc in (0.0, 0.5, 0.9, 1.0)
                                        else 5e-3)
    assert ocv(d, 0.9) == pytest.approx(192 * (4.0637 + (0.9 - 0.8342) / (0.9497 - 0.8342) * (4.1009 - 4.0637)))


def test_battery_current_solves_the_r_int_equation() -> None:
    r = B.resistance_ohm
    assert r == pytest.approx(0.020 * 192 / 12)  # 0.32 ohm
    v_oc, p = 780.0, 40e3
    i = battery_current(v_oc, r, p)
    assert i == pytest.approx((v_oc - math.sqrt(v_oc**2 - 4 * r * p)) / (2 * r), rel=1e-12)
    assert (v_oc - r * i) * i == pytest.approx(p, rel=1e-12)  # the terminals deliver p
    assert battery_current(v_oc, r, -20e3) < 0.0  # charging
    assert battery_current(v_oc, 0.0, p) == pytest.approx(p / v_oc)


def test_dc_link_sags_by_r_times_the_current_a_held_rotor_draws() -> None:
    """Rotor held by the dyno (zero speed, no back-EMF, no iron loss): the DC power is the copper loss plus
    the inverter's, both by hand; Vdc = OCV - R I with I from P, and the SOC falls by I t / Q."""
    plant = Plant(CFG, "bench", None, "battery")
    for k in range(1000):
        plant.step_cycle(100.0, load_torque_nm=150.0)
        if k == 499:
            half = plant.energies()  # past the current's rise (its field energy is in the first half)
    assert plant.speed_rpm == 0.0 and plant.i_q == pytest.approx(100.0, abs=1e-3)
    lo = CFG.losses
    mean_abs = 2 * 100.0 / math.pi
    v_oc = B.cells_series * _cell_ocv(0.9)  # the SOC moves by 1e-5 in this second
    r = B.resistance_ohm
    p_copper = 1.5 * CFG.motor.rs_ohm * 100.0**2
    # the inverter's switching loss depends on Vdc itself: solve the fixed point by hand
    vdc = v_oc
    for _ in range(20):
        p_inv = 3 * (lo.inverter_v0_v * mean_abs + lo.inverter_r_ohm * 0.5 * 100.0**2) \
            + 3 * CFG.inverter.pwm_hz * lo.inverter_esw_j * mean_abs / lo.inverter_esw_ref_a * vdc / lo.inverter_esw_ref_v
        p = p_copper + p_inv
        i = (v_oc - math.sqrt(v_oc**2 - 4 * r * p)) / (2 * r)
        vdc = v_oc - r * i
    assert plant.vdc_v == pytest.approx(vdc, abs=0.05)
    assert v_oc - plant.vdc_v == pytest.approx(r * i, rel=2e-3)  # the sag: 0.32 ohm x ~10 A
    q_ah = B.capacity_ah
    assert plant.soc == pytest.approx(0.9 - i * 1.0 / 3600.0 / q_ah, abs=2e-7)
    e = {k: v - half[k] for k, v in plant.energies().items()}
    assert e["battery"] == pytest.approx(p * 0.5, rel=1e-4)
    assert e["copper"] == pytest.approx(p_copper * 0.5, rel=1e-4)
    assert e["inverter"] == pytest.approx(p_inv * 0.5, rel=1e-4)
    assert e["battery_internal"] == pytest.approx(r * i * i * 0.5, rel=1e-4)


def test_a_supply_stays_stiff_and_has_no_soc() -> None:
    plant = Plant(CFG, "bench", None, "supply")
    for _ in range(200):
        plant.step_cycle(100.0, load_torque_nm=150.0)
    assert plant.vdc_v == CFG.inverter.vdc_v and plant.soc is None


def test_the_controllers_envelope_follows_the_measured_vdc() -> None:
    class Ctl:
        model = nominal_model(CFG, "vehicle")

    c = Ctl()
    lo0, hi0 = c.model.iq_limits(6000.0)
    follow_vdc(c, 750.02)  # within half the DBC's 0.1 V step: the same model
    assert c.model is Ctl.model
    follow_vdc(c, 650.0)
    lo1, hi1 = c.model.iq_limits(6000.0)
    assert c.model.machine.vdc_v == 650.0 and hi1 < hi0 and lo1 > lo0  # less voltage, less field-weakened torque
    assert np.isclose(c.model.a0, Ctl.model.a0)
