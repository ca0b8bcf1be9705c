"""Inverter and iron losses against hand calculations, and the kernel books them as it runs."""

from __future__ import annotations

import math

import pytest

from hil.config import load_plant_config
from hil.plant.losses import inverter_loss, iron_loss
from hil.plant.system import X_W, Plant, drive_record

CFG = load_plant_config()
D = drive_record(CFG)[0]
RPM = 60.0 / (2.0 * math.pi)


def test_inverter_loss_by_hand() -> None:
    # 100 A amplitude: mean |i| = 200/pi = 63.66 A, mean i^2 = 5000 A^2 per phase, three phases
    conduction = 3 * (0.9 * 200 / math.pi + 2.5e-3 * 5000)  # 209.4 W
    switching = 3 * 10e3 * 0.040 * (200 / math.pi) / 400 * (750 / 600)  # 238.7 W
    assert inverter_loss(D, 0.0, 100.0, 750.0) == pytest.approx(conduction + switching, rel=1e-12)
    assert inverter_loss(D, -60.0, 80.0, 750.0) == pytest.approx(conduction + switching, rel=1e-12)  # |i| = 100
    assert inverter_loss(D, 0.0, 100.0, 375.0) == pytest.approx(conduction + switching / 2, rel=1e-12)
    assert inverter_loss(D, 0.0, 0.0, 750.0) == 0.0


def test_iron_loss_by_hand() -> None:
    w = 3000.0 / RPM  # 200 Hz electrical with 4 pole pairs
    assert iron_loss(D, 0.0, w, 3.5e-3, 0.145, 4.0) == pytest.approx(0.5 * 200 + 1e-3 * 200**2, rel=1e-12)
    # field weakening lowers the d-axis flux: (0.145 - 3.5e-3 * 20) / 0.145 squared
    scale = ((0.145 - 0.07) / 0.145) ** 2
    assert iron_loss(D, -20.0, w, 3.5e-3, 0.145, 4.0) == pytest.approx(140.0 * scale, rel=1e-12)
    assert iron_loss(D, 0.0, -w, 3.5e-3, 0.145, 4.0) == pytest.approx(140.0, rel=1e-12)  # either direction
    assert iron_loss(D, 0.0, 0.0, 3.5e-3, 0.145, 4.0) == 0.0


def test_the_kernel_books_the_losses_of_a_steady_operating_point() -> None:
    """3000 rpm held by the dyno's torque (Te - B w), 50 A: over one second the kernel's integrals are the
    hand-computed powers times one second (the supply is stiff at 750 V)."""
    plant = Plant(CFG, "bench")
    w = 3000.0 / RPM
    plant.x[X_W] = w
    te = 1.5 * 4 * 0.145 * 50.0
    for _ in range(300):  # the current settles
        plant.step_cycle(50.0, load_torque_nm=te - CFG.mechanics.friction_nms_per_rad * w)
    start = plant.energies()
    for _ in range(1000):
        plant.step_cycle(50.0, load_torque_nm=te - CFG.mechanics.friction_nms_per_rad * w)
    e = {k: v - start[k] for k, v in plant.energies().items()}
    assert plant.speed_rpm == pytest.approx(3000.0, abs=5.0)  # 2 rpm of drift in 1.3 s: 0.1 % on the iron loss
    assert e["iron"] == pytest.approx(140.0, rel=3e-3)
    assert e["inverter"] == pytest.approx(inverter_loss(D, 0.0, 50.0, 750.0), rel=1e-3)
    assert e["copper"] == pytest.approx(1.5 * 0.48 * 50.0**2, rel=1e-3)
    assert e["load"] == pytest.approx((te - CFG.mechanics.friction_nms_per_rad * w) * w, rel=1e-3)
    # the supply delivers the machine's terminal power plus the inverter's and the iron's losses
    assert e["battery"] == pytest.approx(e["electrical_in"] + e["inverter"] + e["iron"], rel=1e-12)
    assert e["electrical_in"] == pytest.approx(e["copper"] + te * w, rel=1e-3)
