"""A full or read-only disk (issue 11, item 5): one line naming the file, exit 2, and what was written so far
stays valid (JSON parses, NPZ loads, .rrd passes `rerun rrd verify`, CAN log lines whole), no temp files left.

Each case runs inside a private mount namespace (``unshare -m``) with a small tmpfs mounted over its output
directory; before the namespace ends, the directory is copied out for the checks below.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


def _in_small_tmpfs(tmp: Path, size: str, cmd: list[str], *, read_only: bool = False,
                    timeout_s: float = 150) -> tuple[subprocess.CompletedProcess[str], Path]:
    """Run ``cmd`` with ``tmp/disk`` a tmpfs of ``size``; returns its result and a copy of the disk."""
    if shutil.which("unshare") is None:
        pytest.fail("unshare (util-linux) is needed for the disk-full tests", pytrace=False)
    disk, copy = tmp / "disk", tmp / "copy"
    disk.mkdir()
    copy.mkdir()
    opts = f"size={size}" + (",ro" if read_only else "")
    script = ('mount -t tmpfs -o "$1" tmpfs "$2" || exit 99; shift 3; "$@"; rc=$?; '
              'cp -a "$0"/. "$COPY"/ 2>/dev/null; exit $rc')
    child = subprocess.Popen(["unshare", "-m", "--propagation", "private", "sh", "-c", script, str(disk), opts,
                              str(disk), "x", *cmd], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env={**os.environ, "COPY": str(copy)}, start_new_session=True)
    try:
        out, err = child.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)  # everything the case started, not only unshare
        child.communicate()
        pytest.fail(f"{' '.join(cmd)} did not end within {timeout_s} s on a {size} disk", pytrace=False)
    proc = subprocess.CompletedProcess(child.args, child.returncode, out, err)
    assert proc.returncode != 99, f"cannot mount a tmpfs here: {proc.stderr}"
    return proc, copy


def _one_error_line(proc: subprocess.CompletedProcess[str], prog: str) -> str:
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith(prog) and ": error: " in ln]
    assert len(errors) == 1, proc.stderr
    return errors[0]


def _assert_every_output_valid(d: Path) -> list[str]:
    """Whatever is in ``d`` is whole; returns the names found."""
    from hil.record.telemetry import rerun_cli

    names = sorted(p.name for p in d.iterdir())
    assert not [n for n in names if n.endswith(".tmp") or n.startswith(".")], names
    for p in d.iterdir():
        if p.suffix == ".json":
            json.loads(p.read_text())
        elif p.suffix == ".npz":
            with np.load(p) as z:
                assert z.files
        elif p.suffix == ".rrd":
            v = subprocess.run([rerun_cli(), "rrd", "verify", str(p)], capture_output=True, text=True, timeout=120)
            assert v.returncode == 0, (p, v.stdout + v.stderr)
        elif p.suffix == ".log":
            data = p.read_bytes()
            assert not data or data.endswith(b"\n"), (p, data[-60:])
            sum(1 for _ in can.CanutilsLogReader(str(p)))
    return names


def test_sim_on_a_full_disk_names_the_file_and_leaves_nothing_torn(tmp_path) -> None:
    proc, copy = _in_small_tmpfs(tmp_path, "16k", [sys.executable, "-m", "hil.cli.main", "sim", "paper-load-step",
                                                  "-c", "pi", "--out", str(tmp_path / "disk")])
    line = _one_error_line(proc, "hil")
    assert "signals.npz" in line and "no space left" in line, line
    assert _assert_every_output_valid(copy) == []


@pytest.mark.parametrize("command", (["sim", "paper-load-step", "-c", "pi"], ["run", "paper-load-step", "-c", "pi"],
                                     ["report"], ["run-all"]))
def test_a_read_only_out_is_refused_before_any_work(command, tmp_path) -> None:
    proc, _copy = _in_small_tmpfs(tmp_path, "1m", [sys.executable, "-m", "hil.cli.main", *command, "--out",
                                                  str(tmp_path / "disk" / "out")], read_only=True, timeout_s=60)
    line = _one_error_line(proc, "hil")
    assert "read-only file system" in line and "--out" in line, line


@pytest.mark.bus
@pytest.mark.timeout(240)
def test_plant_recording_on_a_full_disk_is_an_output_error_not_a_success(bus_spec, daemons, tmp_path) -> None:
    """hil-plant --rrd on a full disk: exit 2, ``output_errors`` names the file, no corrupt .rrd is left."""
    stats = tmp_path / "plant.json"
    ctrl = daemons.start("ctrl", "--bus", bus_spec, "--no-rt")
    proc, copy = _in_small_tmpfs(tmp_path, "48k", [
        sys.executable, "-m", "hil.cli.plant", "--bus", bus_spec, "--no-rt", "--scenario", "paper-load-step",
        "--rrd", str(tmp_path / "disk" / "plant.rrd"), "--stats", str(stats)])
    daemons.stop(ctrl)
    line = _one_error_line(proc, "hil-plant")
    assert "plant.rrd" in line, line
    errors = json.loads(stats.read_text())["output_errors"]
    assert errors and any("plant.rrd" in e for e in errors), errors
    _assert_every_output_valid(copy)


@pytest.mark.bus
@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("size", ("96k", "400k"))
def test_hil_run_on_a_disk_that_fills_mid_run(size, bus_spec, tmp_path) -> None:
    """The daemons fill the disk while they record: one line naming a file, exit 2, the rest whole."""
    proc, copy = _in_small_tmpfs(tmp_path, size, [
        sys.executable, "-m", "hil.cli.main", "run", "paper-load-step", "-c", "pi", "--bus", bus_spec,
        "--no-twin", "--out", str(tmp_path / "disk")], timeout_s=280)
    line = _one_error_line(proc, "hil")
    assert str(tmp_path / "disk") in line, line
    _assert_every_output_valid(copy)
