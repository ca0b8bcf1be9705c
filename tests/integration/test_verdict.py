"""The verdict of `hil run` from its own evidence: a run spoiled on purpose (hil-plant stopped with SIGSTOP
for 50 ms mid-run, by this test) is reported not valid with the reason and exit code 3; a clean run is valid.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.integration.conftest import REALTIME_ATTEMPTS, SCENARIO, wait_for

pytestmark = [pytest.mark.bus, pytest.mark.slow]

EXIT_INVALID = 3  # README "Reading a verdict"


def _pid_of(module: str, out: Path) -> int | None:
    """The PID of the ``python -m MODULE`` process writing into ``out`` (read from /proc, no project code)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if module.encode() in argv and any(str(out).encode() in a for a in argv):
            return int(entry.name)
    return None


def _hil_run(bus: str, out: Path, *extra: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "hil.cli.main", "run", SCENARIO, "-c", "smc-smdo",
                             "--bus", bus, "--out", str(out), "--no-rrd", "--json", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_a_run_spoiled_by_a_plant_stall_is_reported_invalid_with_its_reason(new_bus_spec, tmp_path):
    out = tmp_path / "spoiled"
    proc = _hil_run(new_bus_spec(), out)
    try:
        started = out / "plant.started"
        wait_for(lambda: started.exists() and started.read_text().strip() != "", 90, "the plant's start")
        pid = _pid_of("hil.cli.plant", out)
        assert pid is not None, "no hil-plant process of this run in /proc"
        time.sleep(max(0.0, float(started.read_text()) + 1.0 - time.time()))  # 1 s into the scenario
        os.kill(pid, signal.SIGSTOP)
        time.sleep(0.05)
        os.kill(pid, signal.SIGCONT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == EXIT_INVALID, stderr.decode()[-2000:]
    result = json.loads(stdout)
    assert result == json.loads((out / "result.json").read_text())
    v = result["verdict"]
    assert v["valid"] is False
    stall = [r for r in v["reasons"] if r.startswith("host stall")]
    assert stall, v["reasons"]
    # the stall this test made: at least 45 slots skipped about 1 s into the scenario
    plant = json.loads((out / "plant.json").read_text())
    ours = [s for s in plant["skipped_slots"] if s["n"] >= 45 and 0.9 <= s["t"] <= 1.3]
    assert ours, plant["skipped_slots"]
    assert result["twin_metrics"] is not None


def test_a_lockstep_run_is_valid_and_equals_its_twin(lockstep_run):
    result = lockstep_run("smc-smdo").result
    assert result["verdict"] == {"valid": True, "reasons": []}
    assert result["metrics"] == result["twin_metrics"]


def test_a_clean_realtime_run_is_valid(new_bus_spec, tmp_path):
    """Real time on a shared VM is not always clean: up to REALTIME_ATTEMPTS runs, one must be valid, and
    each invalid one must say why."""
    accounts = []
    for i in range(REALTIME_ATTEMPTS):
        proc = _hil_run(new_bus_spec(), tmp_path / f"clean-{i}")
        stdout, stderr = proc.communicate(timeout=120)
        result = json.loads(stdout)
        v = result["verdict"]
        assert proc.returncode == (0 if v["valid"] else EXIT_INVALID), stderr.decode()[-2000:]
        if v["valid"]:
            return
        assert v["reasons"], "an invalid verdict without a reason"
        accounts.append(f"attempt {i}: " + "; ".join(v["reasons"]))
    pytest.fail("no valid real-time run in %d attempts (is the machine loaded?):\n%s"
                % (REALTIME_ATTEMPTS, "\n".join(accounts)), pytrace=False)
