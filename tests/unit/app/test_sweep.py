"""`hil sweep`: the DIST syntax, parameters by config name, reproducibility from the seed, rows equal to
single runs, the summary against the table read back, the CLI's outputs and its one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from hil.analysis.metrics import compute_metrics
from hil.app.sweep import build_job, run_sweep
from hil.app.sweep.dist import parse_dist, sample_rng
from hil.app.sweep.job import run_chunk, sample_values
from hil.app.sweep.outputs import table
from hil.cli.main import main
from hil.compiled import simulate_compiled
from hil.config import PlantConfig, gain_set, load_plant_config, load_scenario
from hil.errors import ConfigError


@pytest.fixture(scope="module")
def plant() -> PlantConfig:
    return load_plant_config()


@pytest.fixture(scope="module")
def job(plant):
    return build_job(load_scenario("paper-load-step"), plant, ["pi", "smc-smdo"], [gain_set("fair")],
                     ["mechanics.inertia_kgm2=±50%", "load_torque[0].nm=0..60"], seed=7)


@pytest.mark.parametrize("text, base, kind, a, b, values", [
    ("0..60", None, "uniform", 0.0, 60.0, ()),
    ("±50%", 0.1, "uniform", 0.05, 0.15000000000000002, ()),
    ("+-10%", 0.145, "uniform", 0.145 * 0.9, 0.145 * 1.1, ()),
    ("N(0.48, 0.05)", None, "normal", 0.48, 0.05, ()),
    ("N(±3%)", 2.0, "normal", 2.0, 0.06, ()),
    ("[400,600,750]", None, "choice", 0.0, 0.0, (400.0, 600.0, 750.0)),
    ("0.2", None, "constant", 0.2, 0.0, ()),
])
def test_dist_syntax(text, base, kind, a, b, values):
    d = parse_dist(text, base, "--vary x")
    assert (d.kind, d.values) == (kind, values)
    assert d.a == pytest.approx(a) and d.b == pytest.approx(b)


@pytest.mark.parametrize("text, message", [
    ("5..1", "needs A <= B"), ("±x%", "is not one of"), ("N(1)", "is not one of"),
    ("[a,b]", "must hold numbers"),
    ("±5%", "has no configured value"), ("", "is not one of"),
])
def test_dist_errors_are_one_line(text, message):
    with pytest.raises(ConfigError, match=message) as err:
        parse_dist(text, None, "--vary x")
    assert "\n" not in str(err.value)


def test_draws_follow_the_distributions():
    rng = sample_rng(3, 0)
    d = parse_dist("±50%", 0.1, "x")
    xs = np.array([d.draw(rng) for _ in range(4000)])
    assert xs.min() >= 0.05 and xs.max() <= 0.15 and abs(xs.mean() - 0.1) < 0.002
    n = parse_dist("N(10, 2)", None, "x")
    ys = np.array([n.draw(rng) for _ in range(4000)])
    assert abs(ys.mean() - 10) < 0.15 and abs(ys.std() - 2) < 0.1
    c = parse_dist("[1,2,3]", None, "x")
    assert set(c.draw(rng) for _ in range(200)) == {1.0, 2.0, 3.0}


def test_a_sample_depends_on_seed_and_index_only(job):
    forward = [sample_values(job, i) for i in range(6)]
    backward = [sample_values(job, i) for i in reversed(range(6))][::-1]
    assert forward == backward
    assert forward[0] != forward[1]
    assert run_chunk(job, [4, 2]) == run_chunk(job, [4]) + run_chunk(job, [2])


def test_a_row_equals_the_single_run_with_its_parameters(job, plant):
    row = run_chunk(job, [5])[1]  # smc-smdo
    inertia, load = row["mechanics.inertia_kgm2"], row["load_torque[0].nm"]
    assert 0.05 <= inertia <= 0.15 and 0.0 <= load <= 60.0
    true = PlantConfig.model_validate({**plant.model_dump(), "mechanics": {**plant.mechanics.model_dump(),
                                                                          "inertia_kgm2": inertia}})
    scen = load_scenario("paper-load-step")
    scen = scen.model_validate({**scen.model_dump(), "load_torque": [{"t": 1.0, "nm": load}]})
    signals = simulate_compiled(scen, "smc-smdo", gain_set("fair")[1], true, nominal_cfg=plant)
    expected = compute_metrics(signals, scen, has_observer=True)
    assert {k: row[k] for k in expected} == expected
    assert row["verdict"] == ("pass" if expected["recovery_time_s"] is not None
                              and expected["recovery_time_s"] <= 0.5 else "fail")


def test_local_engine_tables_do_not_depend_on_the_workers(job):
    one = run_sweep(job, 12, workers=1, progress=False)
    two = run_sweep(job, 12, workers=2, progress=False)
    assert table(one.rows, job).equals(table(two.rows, job))
    assert [r["sample"] for r in one.rows] == [i for i in range(12) for _ in range(2)]


def test_invalid_sample_values_become_error_rows(plant):
    job = build_job(load_scenario("paper-load-step"), plant, ["pi"], [gain_set("fair")],
                    ["mechanics.inertia_kgm2=N(0.0,1.0)"], seed=1)
    rows = run_chunk(job, range(8))
    bad = [r for r in rows if r["mechanics.inertia_kgm2"] <= 0]
    assert bad and all(r["verdict"] == "error" and "greater than 0" in r["reason"] for r in bad)
    assert all(r["verdict"] != "error" for r in rows if r["mechanics.inertia_kgm2"] > 0)


def test_cli_acceptance_summary_table_and_figures(tmp_path, capsys):
    rc = main(["sweep", "paper-load-step", "-c", "pi,smc-smdo", "--vary", "mechanics.inertia_kgm2=±50%",
               "--samples", "30", "--seed", "1", "--json", "--out", str(tmp_path), "--workers", "2"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    t = pq.read_table(tmp_path / "sweep.parquet").to_pylist()
    assert len(t) == 60 and {r["controller"] for r in t} == {"pi", "smc-smdo"}
    for g in summary["groups"]:
        rows = [r for r in t if r["controller"] == g["controller"]]
        drops = np.array([r["speed_drop_rpm"] for r in rows])
        got = g["metrics"]["speed_drop_rpm"]
        assert got["p50"] == pytest.approx(np.percentile(drops, 50), abs=1e-6)
        assert got["p95"] == pytest.approx(np.percentile(drops, 95), abs=1e-6)
        assert got["p100"] == pytest.approx(drops.max(), abs=1e-6)
        outside = sum(not (r["recovery_time_s"] is not None and r["recovery_time_s"] <= 0.5)
                      or not (r["overshoot_pct"] is not None and r["overshoot_pct"] <= 10) for r in rows)
        assert g["outside_criteria"] == outside
        worst = max(rows, key=lambda r: (r["recovery_time_s"] is None, r["recovery_time_s"] or 0))
        assert g["worst"]["parameters"]["mechanics.inertia_kgm2"] == worst["mechanics.inertia_kgm2"]
    assert json.loads((tmp_path / "summary.json").read_text())["groups"] == summary["groups"]
    figures = sorted(p.name for p in (tmp_path / "figures").iterdir())
    assert "hist_speed_drop_rpm.png" in figures and "vs_mechanics.inertia_kgm2.png" in figures
    assert all((tmp_path / "figures" / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in figures)


def test_preset_paper_robustness_runs(capsys):
    rc = main(["sweep", "--preset", "paper-robustness", "--samples", "2", "--json", "--workers", "1"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert len(s["groups"]) == 8 and {g["gains"] for g in s["groups"]} == {"fair", "paper"}
    assert set(s["parameters"]) == {"mechanics.inertia_kgm2", "motor.rs_ohm", "motor.flux_wb",
                                    "load_torque[0].nm", "faults[0].value"}


@pytest.mark.parametrize("argv, message", [
    (["--vary", "motor.nope=1"], "no such plant value"),
    (["--vary", "mechanics.inertia_kgm2=±x%"], "is not one of"),
    (["--vary", "mechanics.inertia_kgm2"], "expected PARAM=DIST"),
    (["-c", "pid"], "unknown pid"),
    (["--criterion", "speed_drop<=3"], "unknown metric"),
    (["--samples", "0"], "at least 1"),
    (["--scheduler", "tcp://127.0.0.1:1"], "needs --engine dask"),
])
def test_cli_errors_are_one_line(argv, message, capsys):
    assert main(["sweep", "paper-load-step", "--no-progress", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and "Traceback" not in err


def test_report_robustness_section(tmp_path):
    from hil.app.report.robustness import report_section

    assert report_section(tmp_path, ["paper-speed-step"], ["pi"]) == ("", None)
    md, summary = report_section(tmp_path, ["paper-load-step"], ["pi", "smc-smdo"], workers=1)
    assert "## Robustness as a distribution" in md and "![robustness](robustness.png)" in md
    assert (tmp_path / "robustness.png").read_bytes()[:4] == b"\x89PNG"
    assert [(g["controller"], g["gains"]) for g in summary["groups"]] == [
        ("pi", "fair"), ("pi", "paper"), ("smc-smdo", "fair"), ("smc-smdo", "paper")]
    rows = [line for line in md.splitlines() if line.startswith("| pi |") or line.startswith("| smc-smdo |")]
    assert len(rows) == 4
    for line, g in zip(rows, summary["groups"]):
        assert f"{g['outside_criteria']}/{g['runs']}" in line
        assert f"{g['metrics']['speed_drop_rpm']['p50']:.1f}" in line
