"""Signals and crashes keep the run (issue 11, item 4).

``hil run`` gets SIGTERM or SIGINT at 0.2, 1 and 2.5 s (5 times each): it exits 143/130, no process of the
run is alive 2 s after it exited, ``run.rrd`` passes the Rerun CLI's own ``rerun rrd verify``, the CAN log
reads back with python-can's candump reader and ends with a whole line, ``result.json`` says the run was
cut short. A SIGKILLed hil-ctrl is a fault of the run with every output written; a daemon whose parent dies
ends; a daemon stopped during its start-up never hangs on its recorder child.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

pytestmark = pytest.mark.bus

REPO = Path(__file__).resolve().parents[2]
SIGNAL_TIMES_S = (0.2, 1.0, 2.5)
REPEATS = 5


def _rerun_verify(path: Path) -> subprocess.CompletedProcess[str]:
    from hil.record.telemetry import rerun_cli

    return subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)


def _processes_of(parent_pid: int) -> list[str]:
    """Every live process started for the run: the daemons and their children carry HIL_PARENT_PID."""
    found = []
    marker = f"HIL_PARENT_PID={parent_pid}".encode()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            env = (entry / "environ").read_bytes()
            if marker in env.split(b"\0"):
                stat = (entry / "stat").read_text().split()
                if stat[2] != "Z":
                    found.append(f"{entry.name}: {(entry / 'cmdline').read_bytes()[:120]!r}")
        except OSError:
            continue
    return found


def _assert_can_log_whole(path: Path) -> int:
    data = path.read_bytes()
    assert not data or data.endswith(b"\n"), f"{path}: last line cut: {data[-80:]!r}"
    return sum(1 for _ in can.CanutilsLogReader(str(path)))


def _hil_run(bus: str, out: Path, *extra: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "hil.cli.main", "run", "paper-load-step", "-c", "pi",
                             "--bus", bus, "--out", str(out), "--no-twin", *extra], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=open(out.parent / f"{out.name}.err", "wb"))


def _wait_until_it_catches(pid: int, sig: int, timeout_s: float) -> None:
    """Until the process has a handler for ``sig`` (``SigCgt`` in /proc/PID/status). A signal before that meets
    the interpreter's own start-up (no Python code of the rig has run yet); on a quiet machine this is long
    before 0.2 s, on a loaded one it can be later, and then the signal is sent as soon as it can be caught."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = Path(f"/proc/{pid}/status").read_text()
        caught = int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("SigCgt:")), 16)
        if caught >> (sig - 1) & 1 and (sig != signal.SIGINT or caught >> (signal.SIGTERM - 1) & 1):
            return
        time.sleep(0.002)
    pytest.fail(f"hil run (pid {pid}) installed no handler for {signal.Signals(sig).name} in {timeout_s} s")


CASES = [(sig, at, i) for sig in (signal.SIGTERM, signal.SIGINT) for at in SIGNAL_TIMES_S for i in range(REPEATS)]


@pytest.mark.slow
@pytest.mark.timeout(180)
@pytest.mark.parametrize("sig,at,i", CASES, ids=[f"{s.name}-at-{a:g}s-{i}" for s, a, i in CASES])
def test_a_stop_signal_to_hil_run_keeps_the_run(sig, at, i, new_bus_spec, tmp_path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    t0 = time.monotonic()
    proc = _hil_run(new_bus_spec(), out)
    try:
        _wait_until_it_catches(proc.pid, sig, 30)
        time.sleep(max(0.0, at - (time.monotonic() - t0)))
        proc.send_signal(sig)
        rc = proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = (tmp_path / "run.err").read_text(errors="replace")
    assert rc == 128 + sig, (rc, err)
    assert "Traceback" not in err, err
    time.sleep(2.0)
    assert _processes_of(proc.pid) == [], "processes of the run still alive 2 s after hil run exited"
    verified = _rerun_verify(out / "run.rrd")
    assert verified.returncode == 0, verified.stdout + verified.stderr
    _assert_can_log_whole(out / "bus.log")
    result = json.loads((out / "result.json").read_text())
    assert result["interrupted"] == sig.name and result["cut_short"] is True
    assert result["verdict"]["valid"] is False
    with np.load(out / "signals.npz") as s:
        assert len(s["t"]) == len(s["speed"]) <= 2000


def _wait_for(path: Path, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert time.monotonic() < deadline, f"{path} did not appear within {timeout_s} s"
        time.sleep(0.02)


@pytest.mark.timeout(180)
def test_a_killed_controller_is_a_fault_of_the_run_with_every_output_written(new_bus_spec, tmp_path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    proc = _hil_run(new_bus_spec(), out)
    try:
        _wait_for(out / "plant.started", 90)
        time.sleep(0.5)
        ctrl = [int(p.split(":")[0]) for p in _processes_of(proc.pid) if "hil.cli.ctrl" in p]
        assert len(ctrl) == 1, _processes_of(proc.pid)
        os.kill(ctrl[0], signal.SIGKILL)
        rc = proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = (tmp_path / "run.err").read_text(errors="replace")
    assert rc == 3, (rc, err)  # EXIT_INVALID: the run went on, its verdict says why it is not valid
    result = json.loads((out / "result.json").read_text())
    assert any("hil-ctrl died (killed by SIGKILL)" in f for f in result["run_faults"]), result["run_faults"]
    assert any("hil-ctrl died" in r for r in result["verdict"]["reasons"])
    assert result["interrupted"] is None
    assert _rerun_verify(out / "run.rrd").returncode == 0
    assert _assert_can_log_whole(out / "bus.log") > 1000  # frames of both nodes, then the plant alone
    with np.load(out / "signals.npz") as s:
        assert len(s["t"]) == 2000  # the plant finished its scenario (in SAFE after the kill)
        assert s["inv_state"][-1] != s["inv_state"][0]


@pytest.mark.timeout(120)
def test_a_daemon_ends_when_its_parent_dies(bus_spec, tmp_path) -> None:
    """A parent that is SIGKILLed cannot stop its child; PR_SET_PDEATHSIG does, and the child still writes."""
    stats = tmp_path / "ctrl.json"
    parent = subprocess.Popen([sys.executable, "-c", (
        "import subprocess, sys, time\n"
        f"p = subprocess.Popen([sys.executable, '-m', 'hil.cli.ctrl', '--bus', {bus_spec!r}, '--no-rt', "
        f"'--stats', {str(stats)!r}])\n"
        "print(p.pid, flush=True)\n"
        "time.sleep(600)\n")], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        deadline = time.monotonic() + 60
        while not Path(f"/proc/{child}/cmdline").exists() or b"hil.cli.ctrl" not in Path(
                f"/proc/{child}/cmdline").read_bytes():
            assert time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(3.0)  # well into its loop
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 30
        while _alive(child):
            assert time.monotonic() < deadline, "hil-ctrl outlived its parent by 30 s"
            time.sleep(0.05)
    finally:
        if parent.poll() is None:
            parent.kill()
    data = json.loads(stats.read_text())
    assert data["result"] == "stopped by SIGTERM", data["result"]


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.timeout(150)
@pytest.mark.parametrize("at", (0.3, 1.0, 2.0))
def test_a_daemon_stopped_during_start_up_closes_its_recording_and_never_hangs(at, bus_spec, tmp_path) -> None:
    rrd, stats = tmp_path / "ctrl.rrd", tmp_path / "ctrl.json"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli.ctrl", "--bus", bus_spec, "--no-rt", "--rrd", str(rrd),
                             "--stats", str(stats)], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        time.sleep(at)
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(90)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read().decode(errors="replace")
    assert "Traceback" not in err, err
    if rc == -signal.SIGTERM:  # default death before Python ran any of hil: nothing was opened yet
        assert not rrd.exists() and not stats.exists()
        return
    assert rc == 0, err
    assert json.loads(stats.read_text())["result"] == "stopped by SIGTERM"
    assert _rerun_verify(rrd).returncode == 0
