"""The energy ledger closes: battery = losses + load + stored, within 0.5 % (the kernel's substep integrals),
with the car's wheel energy split into the road's work and its kinetic energy, the gear's loss on the power
it carries in either direction, and `hil sim cycle-...` printing the `energy` object."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.analysis.energy import ledger
from hil.cli.main import main
from hil.config import load_plant_config
from hil.plant.system import Plant

CFG = load_plant_config()
ETA = CFG.vehicle.gear_efficiency
ENERGY_KEYS = {"battery_wh", "wh_per_km", "regen_wh", "wheel_wh", "losses_wh", "road_wh", "soc_start", "soc_end"}


def _drive(plant: Plant, seconds: float, iq: float, grade: float = 0.0) -> None:
    for _ in range(round(seconds * 1000)):
        plant.step_cycle(iq, grade_pct=grade)


def test_the_ledger_closes_over_a_drive_with_regeneration_uphill_and_down() -> None:
    plant = Plant(CFG, "vehicle", None, "battery")
    _drive(plant, 6.0, 200.0)  # accelerate
    _drive(plant, 4.0, 60.0, grade=4.0)  # uphill
    motoring = plant.energies()
    _drive(plant, 3.0, 150.0)  # accelerate again: the motor drives the wheels throughout
    e_end_motoring = plant.energies()
    _drive(plant, 0.05, -200.0, grade=-4.0)  # the torque reverses within the current loop's response
    e1 = plant.energies()
    _drive(plant, 4.95, -200.0, grade=-4.0)  # regenerative braking downhill: the wheels drive the motor
    e2 = plant.energies()
    _drive(plant, 3.0, 0.0)  # coast
    led = ledger(plant)
    assert led["regen"] > 10e3 and led["battery"] > 0
    assert abs(led["residual"]) <= 0.005 * abs(led["battery"])
    assert abs(led["residual"]) <= 1e-4 * abs(led["battery"])  # what the substep integration gives (measured 1e-5)
    assert abs(led["wheel_residual"]) <= 1e-9 * led["wheel"] + 1e-6  # wheel = road + the car's kinetic energy
    assert led["aero"] > 0 and led["rolling"] > 0 and led["grade"] != 0
    # the gear loses (1 - eta) of what crosses it: of its input driving, of the wheels' power when driven
    d_in = e_end_motoring["load"] - motoring["load"]
    assert e_end_motoring["gear"] - motoring["gear"] == pytest.approx((1 - ETA) * d_in, rel=1e-9)
    d_wheel = e2["wheel"] - e1["wheel"]
    assert d_wheel < 0
    assert e2["gear"] - e1["gear"] == pytest.approx((1 - ETA) * -d_wheel, rel=1e-9)
    # braking energy reaches the battery: its net energy fell while regenerating
    assert e2["battery"] < e1["battery"] and e2["regen"] - e1["regen"] > 0


@pytest.fixture(scope="module")
def excerpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The first 70 s of UDDS (idle, the first hill and its braking) with the battery, written as a scenario."""
    d = tmp_path_factory.mktemp("excerpt")
    (d / "udds70.yaml").write_text("name: udds70\nduration_s: 70.0\nload: vehicle\ndc_source: battery\n"
                                   "cycle: udds\ncycle_preview_s: 0.2\nmetrics: {steady_window_s: 1.0}\n")
    return d


def test_hil_sim_prints_the_energy_object_and_its_ledger_closes(capsys: pytest.CaptureFixture[str],
                                                                excerpt: Path) -> None:
    out = excerpt / "out"
    rc = main(["sim", str(excerpt / "udds70.yaml"), "--controller", "pi", "--json", "--out", str(out)])
    text, err = capsys.readouterr()
    assert rc == 0, err
    obj = json.loads(text)
    e = obj["energy"]
    assert set(e) == ENERGY_KEYS
    assert set(e["losses_wh"]) == {"copper", "iron", "inverter", "gear", "friction"}
    assert set(e["road_wh"]) == {"aero", "rolling", "grade"}
    assert e["regen_wh"] > 1.0 and e["soc_end"] < e["soc_start"] == CFG.battery.soc_start
    assert e["wh_per_km"] == pytest.approx(e["battery_wh"] / obj["cycle"]["distance_km"], rel=0.01)
    saved = json.loads((out / "energy.json").read_text())
    assert saved["energy"] == e
    check = saved["ledger"]
    assert obj["ledger"] == check  # --json prints the ledger's check beside the energy object
    assert abs(check["residual_pct"]) <= 0.5
    # the JSON's own figures add up: battery = losses + wheels + stored (+ the residual)
    total = sum(e["losses_wh"].values()) + e["wheel_wh"] + check["stored_drive_wh"]
    assert e["battery_wh"] == pytest.approx(total + check["residual_wh"], abs=0.01)
    for name in ("cycle_speed.png", "operating_points.png", "energy_flows.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "energy_series.npz").stat().st_size > 0
