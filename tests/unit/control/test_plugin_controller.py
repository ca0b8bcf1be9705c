"""A controller defined only in tests/ (tests/plugins/toy_controller.py), registered as a plugin, runs through
`hil sim`, `hil report` (tables and figures) and hil.analysis.linear with no edit under hil/ (issue 8, item 4).
The lock-step run over the bus is tests/integration/test_plugin_controller_bus.py."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import yaml

from hil.cli.main import main
from tests.plugins import TOY, gains_file_with_toy, isolated_registry


@pytest.fixture
def toy_gains(tmp_path):
    with isolated_registry():
        yield gains_file_with_toy(tmp_path / "gains.yaml")


def _sim(capsys, *args: str) -> dict:
    assert main(["sim", "paper-load-step", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_without_the_plugin_the_toy_is_unknown(capsys, toy_gains):
    assert main(["sim", "paper-load-step", "-c", "toy-pi"]) == 2
    assert "unknown controller 'toy-pi' (known: pi, smc-sign, smc-sat, smc-smdo)" in capsys.readouterr().err
    # and a gain file that names it is refused as naming an unknown controller
    assert main(["sim", "paper-load-step", "--gains-file", str(toy_gains)]) == 2
    assert "toy-pi: unknown controller" in capsys.readouterr().err


def test_hil_sim_runs_the_plugin_controller(capsys, toy_gains, tmp_path, monkeypatch):
    got = _sim(capsys, "-c", "toy-pi", "--plugin", str(TOY), "--gains-file", str(toy_gains))
    assert got["controller"] == "toy-pi"
    m = got["metrics"]
    # a PI as stiff as the fair one: it holds 3000 rpm under the 40 N*m step within a few tens of rpm
    assert 1.0 < m["speed_drop_rpm"] < 40.0
    assert m["recovery_time_s"] is not None and m["recovery_time_s"] < 0.2
    assert m["estimation_delay_s"] is None  # no observer declared

    # independent of its metrics: with ki = 0 the toy *is* the built-in PI with ki = 0, sample for sample
    data = yaml.safe_load(toy_gains.read_text())
    data["sets"]["fair"]["toy-pi"] = data["sets"]["fair"]["pi"] = {"kp": 30.0, "ki": 0.0}
    p_only = tmp_path / "p_only.yaml"
    p_only.write_text(yaml.safe_dump(data))
    a, b = tmp_path / "toy", tmp_path / "pi"
    monkeypatch.setenv("HIL_PLUGINS", str(TOY))  # the environment route this time
    _sim(capsys, "-c", "toy-pi", "--gains-file", str(p_only), "--out", str(a))
    _sim(capsys, "-c", "pi", "--gains-file", str(p_only), "--out", str(b))
    toy, pi = np.load(a / "signals.npz"), np.load(b / "signals.npz")
    assert np.array_equal(toy["speed"], pi["speed"]) and np.array_equal(toy["iq_ref"], pi["iq_ref"])
    assert np.ptp(toy["iq_ref"]) > 10.0  # and the run did something


def test_the_declared_linearisation_is_the_controller_and_a_pi_with_kp_plus_ki_t(toy_gains):
    from hil.analysis.linear import loop, sensitivity_peak
    from hil.config import gain_set, load_plant_config
    from hil.control import make_controller, nominal_model
    from hil.plugins import load_plugins

    load_plugins([str(TOY)], environ=False)
    cfg = load_plant_config()
    _, gains = gain_set("fair", toy_gains)
    toy = gains.of("toy-pi")
    # 1) its state-space model reproduces its step() on small random inputs (reference 0)
    ctrl = make_controller("toy-pi", gains, nominal_model(cfg))
    lin = loop("toy-pi", gains, cfg).ctrl
    rng = np.random.default_rng(3)
    w = rng.normal(0.0, 0.2, 300)
    x = np.zeros(lin.a.shape[0])
    for wk in w:
        want = ctrl.step(0.0, wk / (2 * math.pi / 60), 0.0).iq_ref_a
        u = np.array([wk, 0.0])
        got = float((lin.c @ x + lin.d @ u)[0])
        x = lin.a @ x + lin.b @ u
        assert got == pytest.approx(want, abs=1e-9)
    # 2) by hand: integrating first is a PI whose kp is kp + ki*T, so the sensitivity peaks agree
    ts = 1.0 / cfg.simulation.cycle_hz
    as_pi = gains.replaced(pi={"kp": toy.kp + toy.ki * ts, "ki": toy.ki})
    assert sensitivity_peak("toy-pi", gains, cfg) == pytest.approx(sensitivity_peak("pi", as_pi, cfg), rel=1e-9)


def _pixels(png, rgb: tuple[int, int, int]) -> int:
    from matplotlib.image import imread

    img = np.round(imread(png)[..., :3] * 255).astype(int)
    return int(np.sum(np.all(img == np.array(rgb), axis=-1)))


@pytest.mark.timeout(180)
def test_hil_report_tables_and_figures_carry_the_plugin_controller(toy_gains, tmp_path, capsys):
    from hil.analysis.linear import sensitivity_peak
    from hil.config import gain_set, load_plant_config

    out = tmp_path / "report"
    assert main(["report", "--plugin", str(TOY), "--gains-file", str(toy_gains), "--controllers",
                 "pi,toy-pi", "--out", str(out), "--quiet", "--no-vehicle"]) == 0  # vehicle: test_report.py
    md = (out / "report.md").read_text(encoding="utf-8")
    label = "Toy PI (integrate first)"
    # all-controllers table: a paper-style and a fair column for the toy, with numbers in them
    section = md.split("## 2. All controllers")[1].split("\n## ")[0].splitlines()
    head = next(line for line in section if line.startswith("| metric | scenario |"))
    assert f"{label}: paper-style" in head and f"{label}: fair" in head
    drop = next(line for line in section if line.startswith("| Speed drop") and "`paper-load-step`" in line)
    assert len(re.findall(r"\d+\.\d+", drop)) == 4  # PI and the toy, both sets
    # Ms table: the report's value is hil.analysis.linear's for the toy's fair gains
    ms_row = next(line for line in md.splitlines() if line.startswith(f"| {label} |") and "." in line)
    fair_ms = sensitivity_peak("toy-pi", gain_set("fair", toy_gains)[1], load_plant_config())
    assert f"{fair_ms:.3f}" in ms_row
    # gains table: its own gain text
    assert any(line.startswith(f"| {label} |") and "kp = 30, ki = 1500" in line for line in md.splitlines())
    data = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert data["gain_sets"]["fair"]["toy-pi"] == {"kp": 30.0, "ki": 1500.0}
    assert data["loops"]["fair"]["toy-pi"]["stable"] is True
    # figures: the toy's declared colour is drawn in every speed figure, and in none it is not part of
    magenta = (255, 0, 255)
    for fig in ("fig2_speed_step.png", "fig3_load_step.png", "fig5_iq.png"):
        assert _pixels(out / fig, magenta) > 50, fig
    assert not (out / "fig6_disturbance.png").exists() or _pixels(out / "fig6_disturbance.png", magenta) == 0
