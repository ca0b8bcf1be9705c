"""Drive cycles against the standards' own figures, the WLTC class rules, the tolerance band, and a short
cycle excerpt driven by every controller."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from hil.app.sim import simulate
from hil.config import PlantConfig, Scenario, gain_set, load_plant_config, load_scenario
from hil.control import CONTROLLERS
from hil.cycles import DriveCycle, cycle_metrics, load_cycle, scenario_cycle_metrics, wltc_class, wltc_for

CFG = load_plant_config()


def _with(**sections: dict) -> PlantConfig:
    data = CFG.model_dump()
    for key, values in sections.items():
        data[key].update(values)
    return PlantConfig.model_validate(data)


@pytest.mark.parametrize("name,duration_s,max_kmh,distance_km", [
    ("udds", 1369, 91.2, 11.99),  # EPA: 1369 s, 56.7 mph, 7.45 mi
    ("hwfet", 765, 96.4, 16.51),  # EPA: 765 s, 59.9 mph, 10.26 mi
    ("wltc_class3b", 1800, 131.3, 23.27),  # GTR 15: 1800 s, 131.3 km/h, 23 266 m
    ("wltc_class2", 1800, 123.1, 22.65),  # GTR 15: 22 649 m
    ("wltc_class1", 1022, 64.4, 8.09),  # GTR 15: low + medium + low, 8 091 m
    ("nedc", 1179, 120.0, 11.02),  # ECE R83: 1180 s, 11.03 km
])
def test_cycles_match_the_standards(name: str, duration_s: float, max_kmh: float, distance_km: float) -> None:
    c = load_cycle(name)
    assert c.source and ("fastsim" in c.source or "wltp" in c.source)
    assert c.duration_s == duration_s
    assert c.speed_kmh.max() == pytest.approx(max_kmh, abs=0.1)
    assert np.trapezoid(c.speed_kmh, c.t_s) / 3600.0 == pytest.approx(distance_km, rel=0.005)


def test_wltc_class_follows_the_power_to_mass_ratio() -> None:
    assert wltc_class(CFG, 130.0) == "wltc_class2"  # 35 kW / 1200 kg = 29.2 W/kg: 22 < PMR <= 34
    assert wltc_class(_with(motor={"rated_power_w": 20000}), 130.0) == "wltc_class1"
    assert wltc_class(_with(motor={"rated_power_w": 80000}), 130.0) == "wltc_class3b"
    assert wltc_class(_with(motor={"rated_power_w": 80000}), 115.0) == "wltc_class3a"
    c = wltc_for(CFG)
    assert "wltc_class2" in c.note and "no downscaling" in c.note


def test_a_weak_class_3_vehicle_is_downscaled_as_gtr15_says() -> None:
    # 41 kW, 1200 kg, a van's drag (Cd 0.8): class 3b; at t = 1566 s (111.9 km/h, 0.50 m/s^2) the road and
    # the mass need (f0 v + f2 v^3 + 1.03 m v a) / 3600 kW, r_max = that / 41 kW;
    # f_dsc = 0.65 r_max - 0.65 above r0 = 1.3
    cfg = _with(motor={"rated_power_w": 41000}, vehicle={"mass_kg": 1200, "drag_coeff": 0.8})
    v, a = 111.9, 0.50
    f0 = 0.012 * 1200 * 9.81
    f2 = 0.5 * 1.2 * 0.8 * 2.1 / 3.6**2
    r_max = (f0 * v + f2 * v**3 + 1.03 * 1200 * v * a) / 3600.0 / 41.0
    assert r_max > 1.3
    f_dsc = round(0.65 * r_max - 0.65, 3)
    c = wltc_for(cfg)
    assert f"f_dsc {f_dsc:.3f}" in c.note
    base = load_cycle("wltc_class3b")
    assert c.speed_kmh.max() < base.speed_kmh.max() - 1.0
    np.testing.assert_array_equal(c.speed_kmh[:1533], base.speed_kmh[:1533])


def test_tolerance_band_counts_the_time_outside() -> None:
    t = np.arange(0.0, 100.0, 0.001)
    cyc = DriveCycle("ramp", np.arange(101.0), np.arange(101.0) * 0.5, "test")
    speed = cyc.speed_at(t).copy()
    assert cycle_metrics(cyc, t, speed)["time_outside_tolerance_s"] == 0.0
    # +1 s of delay stays inside (the band is +-1 s, +-2 km/h), +3 km/h for 5 s does not
    assert cycle_metrics(cyc, t, cyc.speed_at(t - 1.0))["time_outside_tolerance_s"] == 0.0
    speed[(t >= 40) & (t < 45)] += 3.0
    m = cycle_metrics(cyc, t, speed)
    assert m["time_outside_tolerance_s"] == pytest.approx(5.0, abs=0.002)
    assert m["speed_max_error_kmh"] == pytest.approx(3.0, abs=1e-6)
    assert m["distance_km"] == pytest.approx((0.5 * 100**2 / 2 + 15) / 3600, rel=1e-3)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_every_controller_drives_the_first_two_minutes_of_udds_inside_the_band(controller: str) -> None:
    sc = Scenario.model_validate({**load_scenario("cycle-udds").model_dump(), "duration_s": 120.0})
    signals = simulate(sc, controller, gain_set(None)[1], CFG)
    m = scenario_cycle_metrics(sc, CFG, signals)
    assert m["time_outside_tolerance_s"] == 0.0
    assert m["speed_rms_error_kmh"] < 0.5
    # the distance is the cycle's over those 120 s
    c = load_cycle("udds")
    sel = c.t_s <= 120
    assert m["distance_km"] == pytest.approx(np.trapezoid(c.speed_kmh[sel], c.t_s[sel]) / 3600, rel=0.01)


def test_cycle_scenarios_are_validated() -> None:
    base = {"name": "x", "duration_s": 10.0, "load": "vehicle"}
    with pytest.raises(ValueError, match="needs speed references or a cycle"):
        Scenario.model_validate(base)
    with pytest.raises(ValueError, match="needs load: vehicle"):
        Scenario.model_validate({**base, "load": "bench", "cycle": "udds"})


def _excerpt(start: float, duration: float, cycle: str = "udds") -> Scenario:
    return Scenario.model_validate({"name": "x", "load": "vehicle", "cycle": cycle, "cycle_preview_s": 0.2,
                                    "cycle_start_s": start, "duration_s": duration})


def test_an_excerpt_requests_its_stretch_of_the_cycle() -> None:
    from hil.scenario import Schedule

    sched = Schedule.build(_excerpt(163.0, 60.0), 0.001, CFG)
    rows = np.array([[float(x) for x in ln.split(",")] for ln in CYCLE_FILE.read_text().splitlines()
                     if ln and ln[0].isdigit()])
    t_cycle = 163.0 + np.arange(60_000) * 0.001 + 0.2
    kmh = np.interp(t_cycle, rows[:, 0], rows[:, 1])
    rpm = kmh / 3.6 * 7.0 / 0.29 * 60.0 / (2.0 * np.pi)  # gear 7, wheel 0.29 m (config/plant.yaml)
    np.testing.assert_allclose(sched.speed_ref_rpm, rpm, rtol=1e-12, atol=1e-9)
    assert max(sched.speed_ref_rpm) > 5000.0  # UDDS's 91 km/h is in this stretch


CYCLE_FILE = Path(__file__).resolve().parents[2] / "config" / "cycles" / "udds.csv"


@pytest.mark.parametrize("start,duration,message", [
    (100.0, 60.0, "cycle udds is at 48.8 km/h there; an excerpt starts at a standstill (nearest: 20, 125 s)"),
    (163.0, 1300.0, "cycle_start_s 163 + duration_s 1300 = 1463 s is past the end of cycle udds (1369 s)"),
])
def test_an_excerpt_outside_its_cycle_or_in_motion_is_refused_with_one_line(
        start: float, duration: float, message: str, tmp_path, capsys) -> None:
    from hil.cli.main import main
    from hil.cycles import scenario_cycle
    from hil.errors import ConfigError

    with pytest.raises(ConfigError, match=re.escape(message)):
        scenario_cycle(_excerpt(start, duration), CFG)
    path = tmp_path / "bad.yaml"
    path.write_text(f"cycle: udds\nload: vehicle\ncycle_start_s: {start}\nduration_s: {duration}\n")
    for argv in (["sim", str(path)], ["run", str(path), "--lockstep", "--out", str(tmp_path / "o")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())  # no process started
    with pytest.raises(ValueError, match="cycle_start_s: selects an excerpt of a drive cycle"):
        Scenario.model_validate({"name": "x", "load": "vehicle", "duration_s": 1.0, "cycle_start_s": 5.0,
                                 "speed_ref": [{"t": 0.0, "rpm": 100.0}]})
    with pytest.raises(ValueError):
        _excerpt(-1.0, 10.0)
