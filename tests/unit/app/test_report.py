"""hil.app.report: the torque envelope against analytic cases, the paper table, and a reduced report."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hil.config import load_plant_config
from hil.app.report import (RAD_S_PER_RPM, corner_speed_rpm, envelope_rise_time_s, envelope_time_s,
                        load_paper_table2, max_iq_a, max_torque_nm, vdc_needed_v, write_report)

REPO = Path(__file__).resolve().parents[3]

# -------------------------------------------------------------------------------------- envelope
def test_constant_torque_no_friction_is_j_dw_over_t():
    j, t_const, w0, w1 = 0.1, 200.0, 10.0, 250.0
    assert envelope_time_s(j, 0.0, lambda w: t_const, w0, w1) == pytest.approx(j * (w1 - w0) / t_const,
                                                                               rel=1e-10)


def test_constant_torque_with_friction_is_the_log_law():
    j, b, t_const, w0, w1 = 0.1, 0.05, 100.0, 0.0, 1500.0
    expected = j / b * math.log((t_const - b * w0) / (t_const - b * w1))
    assert envelope_time_s(j, b, lambda w: t_const, w0, w1) == pytest.approx(expected, rel=1e-9)


def test_unreachable_speed_is_infinite():
    assert envelope_time_s(0.1, 1.0, lambda w: 10.0, 0.0, 20.0) == math.inf


def test_envelope_matches_an_independent_ode_integration():
    from scipy.integrate import solve_ivp

    cfg = load_plant_config()
    j, b = cfg.mechanics.inertia_kgm2, cfg.mechanics.friction_nms_per_rad
    w_t = 3000.0 * RAD_S_PER_RPM

    def rhs(_t, y):
        return [(max_torque_nm(y[0], cfg) - b * y[0]) / j]

    def hit(level):
        ev = lambda _t, y: y[0] - level * w_t  # noqa: E731
        ev.terminal = True
        return ev

    s10 = solve_ivp(rhs, (0, 5), [0.0], events=hit(0.1), rtol=1e-10, atol=1e-10, max_step=1e-3)
    s90 = solve_ivp(rhs, (0, 5), [0.0], events=hit(0.9), rtol=1e-10, atol=1e-10, max_step=1e-3)
    rise_ode = s90.t_events[0][0] - s10.t_events[0][0]
    assert envelope_rise_time_s(cfg, 3000.0) == pytest.approx(rise_ode, rel=1e-5)


def test_torque_envelope_facts_for_the_default_drive():
    cfg = load_plant_config()
    m, inv = cfg.motor, cfg.inverter
    assert max_iq_a(0.0, cfg) == inv.i_max_a
    corner = corner_speed_rpm(cfg)
    assert 1000.0 < corner < 1150.0  # DESIGN.md: "~1070 rpm"
    # at the corner speed the steady voltage at I_max sits exactly on the circle
    we = m.pole_pairs * corner * RAD_S_PER_RPM
    i = inv.i_max_a
    assert math.hypot(we * m.lq_h * i, m.rs_ohm * i + we * m.flux_wb) == pytest.approx(inv.v_max, rel=1e-9)
    assert max_iq_a(corner * RAD_S_PER_RPM * 0.99, cfg) == i
    assert max_iq_a(corner * RAD_S_PER_RPM * 1.01, cfg) < i
    # above the no-load speed: no torque with id = 0, the field-weakening envelope with it (DESIGN.md 1b)
    no_load = inv.v_max / (m.pole_pairs * m.flux_wb) * 1.01
    assert max_torque_nm(no_load, cfg.model_copy(update={"inverter": inv.model_copy(
        update={"field_weakening": False})})) == 0.0
    assert max_torque_nm(8000.0 * RAD_S_PER_RPM, cfg) == pytest.approx(31.0, rel=0.02)
    # Table 1's rated point needs ~1390 V at id = 0 (DESIGN.md)
    assert vdc_needed_v(150.0, 3000.0, cfg) == pytest.approx(1390.0, abs=5.0)


# --------------------------------------------------------------------------------- paper table
#: the paper's Table 2, copied from the paper's text (section 4.6): (PI, SMC-SMDO) per index
PAPER_TABLE2 = {"rise_time_s": (0.42, 0.21), "overshoot_pct": (6.8, 0.9), "steady_state_error_rpm": (28, 6),
                "speed_drop_rpm": (185, 52), "recovery_time_s": (0.31, 0.12), "iq_ripple_a": (4.6, 1.7)}


def test_paper_table_holds_all_twelve_values_of_the_paper():
    rows = load_paper_table2()
    known = {(r["metric"], c): v for r in rows for c, v in r["paper"].items() if v is not None}
    assert known == {(m, c): v for m, pair in PAPER_TABLE2.items() for c, v in zip(("pi", "smc-smdo"), pair)}


# ------------------------------------------------------------------------------------ reduced run
@pytest.mark.timeout(120)
def test_reduced_report_has_both_tables_and_its_figures(tmp_path):
    path = write_report(tmp_path, progress=False,
                        scenarios=["paper-speed-step", "paper-load-step", "paper-current"],
                        controllers=["pi", "smc-smdo"], workers=1)
    assert path == tmp_path / "report.md"
    md = path.read_text(encoding="utf-8")
    assert "## 1. The paper's Table 2, reproduced" in md
    assert "## 2. All controllers, all metrics" in md
    assert "PI: paper-style" in md and "PI: fair" in md and "SMC–SMDO: paper |" in md
    assert "## 6. Where our numbers differ from the paper" in md
    # all 12 of the paper's values, each next to our paper-style and fair numbers for the same controller
    data = json.loads((tmp_path / "report.json").read_text(encoding="utf-8"))
    table = md.split("## 1. The paper's Table 2")[1].split("###")[0]
    rows = {r["metric"]: r for r in data["paper_table2"]}
    for metric, (p_pi, p_smdo) in PAPER_TABLE2.items():
        label = rows[metric]["label"]
        line = next(ln for ln in table.splitlines() if ln.startswith(f"| {label} ["))
        cells = [c.strip() for c in line.split("|")[1:-1]]
        assert float(cells[2]) == pytest.approx(p_pi) and float(cells[5]) == pytest.approx(p_smdo), line
        sc = rows[metric]["scenario"]
        for col, ctrl, s in ((3, "pi", "paper"), (4, "pi", "fair"), (6, "smc-smdo", "paper"),
                             (7, "smc-smdo", "fair")):
            ours = data["metrics"][s][sc][ctrl][metric]
            if ours is None:
                assert cells[col] == "not settled within window", line
            else:
                assert float(cells[col]) == pytest.approx(ours, rel=0.01, abs=0.006), line
    # the ratio table: the paper's own drop ratio 185/52 = 3.6x, ours from our two drops
    ratios = md.split("### The paper's claims as ratios")[1].split("## 2.")[0]
    drop = next(ln for ln in ratios.splitlines() if ln.startswith("| Speed drop"))
    ours = (data["metrics"]["paper"]["paper-load-step"]["pi"]["speed_drop_rpm"]
            / data["metrics"]["paper"]["paper-load-step"]["smc-smdo"]["speed_drop_rpm"])
    assert "| 3.6× |" in drop and f"| {ours:.1f}× |" in drop
    assert ("overstates" in drop) == (ours > 1.25 * 185 / 52)
    for fig in ("fig2_speed_step.png", "fig3_load_step.png", "fig5_iq.png"):
        assert (tmp_path / fig).stat().st_size > 10_000
        assert f"]({fig})" in md
    assert not (tmp_path / "fig6_disturbance.png").exists()  # its scenario was not run
    for s in ("paper", "fair"):
        m = data["metrics"][s]["paper-load-step"]["pi"]
        assert m["speed_drop_rpm"] > 0
        assert set(data["loops"][s]) == {"pi", "smc-smdo"}
    assert data["physics"]["envelope_rise_time_s"] == pytest.approx(
        envelope_rise_time_s(load_plant_config(), 3000.0))
    # the rise times are never faster than the envelope allows
    for s in ("paper", "fair"):
        for c in ("pi", "smc-smdo"):
            rise = data["metrics"][s]["paper-speed-step"][c]["rise_time_s"]
            assert rise >= data["physics"]["envelope_rise_time_s"] - 2e-3
    assert np.isfinite(data["timing"]["total_s"])


# ------------------------------------------------------------------------------------ vehicle section
def _vehicle_report(tmp_path, gains_file=None):
    out = tmp_path / ("detuned" if gains_file else "fair")
    write_report(out, progress=False, scenarios=[], controllers=["pi", "smc-smdo"], workers=1,
                 vehicle=["vehicle-urban"], gains_file=gains_file)
    return (out, (out / "report.md").read_text(encoding="utf-8"),
            json.loads((out / "report.json").read_text(encoding="utf-8"))["vehicle"])


@pytest.mark.timeout(120)
def test_the_vehicle_section_shows_every_controller_and_makes_a_failure_visible(tmp_path):
    import yaml

    out, md, veh = _vehicle_report(tmp_path)
    section = md.split("## 8. The car attached")[1].split("## Appendix")[0]
    assert "**All 2 runs pass.**" in section and veh["all_pass"] is True
    for label in ("| vehicle-urban | 0-20 s | PI |", "| vehicle-urban | 0-20 s | SMC-SMDO |"):
        assert label in section
    row = veh["runs"]["vehicle-urban"]["pi"]
    # the 3000 rpm ramp outruns the envelope near its top: ~1.7 s limited (the vehicle-tracking test's own
    # ideal: 1.62 s, without the firmware's voltage margin)
    assert 1.2 < row["envelope_limited_s"] < 2.2
    assert row["max_error_rpm"] <= 30.0 and row["off_ideal_pct"] <= 2.0
    assert f"]({veh['figures'][0]})" in section and (out / veh["figures"][0]).stat().st_size > 20_000
    # a PI detuned to the paper's soft gains cannot hold the car: the section says so, by name
    data = yaml.safe_load((REPO / "config" / "controllers.yaml").read_text(encoding="utf-8"))
    data["sets"]["fair"]["pi"] = data["sets"]["paper"]["pi"]
    detuned = tmp_path / "detuned.yaml"
    detuned.write_text(yaml.safe_dump(data), encoding="utf-8")
    _, md, veh = _vehicle_report(tmp_path, detuned)
    bad = veh["runs"]["vehicle-urban"]["pi"]
    assert veh["all_pass"] is False and bad["pass"] is False and bad["max_error_rpm"] > 30.0
    assert veh["runs"]["vehicle-urban"]["smc-smdo"]["pass"] is True
    assert "**1 of 2 runs FAIL:** vehicle-urban / PI: max speed error" in md
    assert "| vehicle-urban | 0-20 s | PI |" in md and "| **FAIL**: max speed error" in md
