"""Bad input gets one line naming what was wrong and exit code 2; `hil sim --json` has the promised shape."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hil.cli.main import main
from hil.config import load_scenario
from hil.errors import ConfigError
from hil.analysis.metrics import METRIC_KEYS


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_sim_json_has_the_promised_keys(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    rc, out, err = run_cli(capsys, "sim", "paper-load-step", "--controller", "smc-smdo", "--json",
                           "--out", str(tmp_path))
    assert rc == 0, err
    obj = json.loads(out)
    assert obj["scenario"] == "paper-load-step" and obj["controller"] == "smc-smdo"
    assert set(obj["metrics"]) == set(METRIC_KEYS)
    assert obj["metrics"]["speed_drop_rpm"] > 0 and obj["metrics"]["estimation_delay_s"] > 0
    with np.load(tmp_path / "signals.npz") as s:
        for key in ("t", "speed", "speed_ref", "iq", "id", "iq_ref", "torque", "load_torque", "d_hat"):
            assert len(s[key]) == 2000


def test_metrics_not_exercised_are_null(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run_cli(capsys, "sim", "paper-speed-step", "-c", "pi", "--json")
    m = json.loads(out)["metrics"]
    assert rc == 0
    assert m["speed_drop_rpm"] is None and m["estimation_delay_s"] is None and m["rise_time_s"] is not None


@pytest.mark.parametrize("argv, needle", [
    (("sim", "no-such-scenario"), "unknown scenario 'no-such-scenario'"),
    (("sim", "paper-load-step", "-c", "lqr"), "unknown controller 'lqr'"),
    (("sim", "paper-load-step", "--gains", "nope"), "unknown gain set 'nope'"),
])
def test_bad_names_one_line_exit_2(capsys: pytest.CaptureFixture[str], argv: tuple[str, ...], needle: str) -> None:
    rc, _, err = run_cli(capsys, *argv)
    assert rc == 2
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize("text, needle", [
    ("duration_s: [oops\n", "invalid YAML"),
    ("duration_s: fast\nspeed_ref: [{t: 0, rpm: 3000}]\n", "duration_s: Input should be a valid number"),
    ("duration_s: 2\nspeed_ref: [{t: 0, rpm: 99999}]\n", "speed_ref.0.rpm"),
    ("duration_s: 2\nspeed_ref: [{t: 0, rpm: 1}]\nload_torque: [{t: 5, nm: 1}]\n", "after duration_s"),
    ("duration_s: 2\nspeed_ref: [{t: 0, rpm: 1}]\nbogus: 1\n", "bogus: Extra inputs are not permitted"),
])
def test_bad_scenario_file_names_file_and_key(capsys: pytest.CaptureFixture[str], tmp_path: Path, text: str,
                                              needle: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_scenario(path)
    assert str(path) in str(exc.value) and needle in str(exc.value)
    rc, _, err = run_cli(capsys, "sim", str(path))
    assert rc == 2 and needle in err and err.count("\n") == 1


def test_bad_plant_config_names_key(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = tmp_path / "plant.yaml"
    path.write_text("motor:\n  rs_ohm: -1\n")
    rc, _, err = run_cli(capsys, "sim", "paper-speed-step", "--config", str(path))
    assert rc == 2 and "motor.rs_ohm" in err and "greater than 0" in err


def test_pwm_rate_must_be_the_current_loop_rate(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    # the model's voltage delay is one current-loop period: a different PWM rate would be silently ignored
    path = tmp_path / "plant.yaml"
    path.write_text("inverter:\n  pwm_hz: 16000\n")
    rc, _, err = run_cli(capsys, "sim", "paper-speed-step", "--config", str(path))
    assert rc == 2 and "inverter.pwm_hz must equal current_loop.rate_hz" in err and err.count("\n") == 1
