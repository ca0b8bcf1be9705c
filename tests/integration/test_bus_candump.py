"""A capture taken by can-utils' ``candump -L vcan0`` (the kernel's view, not hil's) during the lock-step run
on vcan0 (``lockstep_run``, captured by conftest's ``candump_capture``) decodes with ``cantools decode
dbc/hil_ev.dbc`` without error, and holds the frames the plant logged, none lost or changed. Lock-step adds
its transport handshake (two IDs outside the DBC, hil/daemon/lockstep.py): set aside by ID, nothing else."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hil.daemon.lockstep import DONE_ID, STEP_ID
from tests.conftest import time_scale
from tests.integration.test_bus_frames import _counter_steps, check_frames
from tests.vcan.conftest import needs_socketcan

pytestmark = [pytest.mark.bus, pytest.mark.vcan, needs_socketcan, pytest.mark.timeout(180)]

REPO = Path(__file__).resolve().parents[2]
DBC = REPO / "dbc" / "hil_ev.dbc"

DECODED = re.compile(r"^\(\d+\.\d+\) \S+ [0-9A-F]{3}#[0-9A-F]* :: (\w+)\(.*\)$")


@pytest.mark.skipif(shutil.which("candump") is None, reason="needs can-utils' candump (apt-get install can-utils)")
def test_candump_capture_of_a_lockstep_run_decodes_with_cantools(lockstep_run, dbc):
    from hil.record.canlog import read_log

    run = lockstep_run("smc-smdo")
    capture = run.candump
    assert capture.exists() and run.result["timing"]["frames_lost"] == 0

    # the kernel's capture holds, message by message, the frames the plant logged, none lost, none changed
    # (candump also heard the controller before the plant opened its socket and after it closed it)
    captured, logged = _by_id(read_log(capture)), _by_id(read_log(run.can_log))
    # lock-step's own transport handshake (hil/daemon/lockstep.py: "cycle k out" / "cycle k done") is on the
    # bus but outside the DBC and never in a node's log: the only IDs of the capture that the DBC lacks
    handshake = {STEP_ID, DONE_ID}
    assert set(captured) - set(logged) <= handshake
    assert set(logged) <= set(captured)
    for fid in handshake:
        captured.pop(fid, None)
    for fid, frames_logged in logged.items():
        assert _contiguous_in(frames_logged, captured[fid]), f"{fid:#05x}: the plant's log is not in the capture"
    assert captured[0x060] == logged[0x060]  # INV_Feedback: the plant's own, all of them
    # every frame valid against the DBC (cantools, independent CRC), alive counters +1 mod 16 throughout
    hs = {f"{fid:03X}#" for fid in handshake}
    lines = [ln for ln in capture.read_text().splitlines() if not any(f" {h}" in ln for h in hs)]
    dbc_only = capture.with_name("candump-dbc-only.log")
    dbc_only.write_text("\n".join(lines) + "\n")
    frames = check_frames(dbc_only, dbc)
    assert len(frames["INV_Feedback"]) == 2000 and len(frames["MCU_CurrentCmd"]) >= 2000
    for name in frames:
        assert set(_counter_steps(frames, dbc, name)) <= {1}, f"{name}: alive counter not +1 mod 16"

    # and the foreign tool itself: `cantools decode` names a DBC message on every line, no error
    r = subprocess.run([_cantools(), "decode", "--single-line", str(DBC)], input="\n".join(lines) + "\n",
                       capture_output=True, text=True, timeout=120 * time_scale())
    assert r.returncode == 0, r.stderr
    out = r.stdout.splitlines()
    assert len(out) == len(lines) > 2 * 2000
    names = {m.name for m in dbc.messages}
    bad = [ln for ln in out if not (m := DECODED.match(ln)) or m.group(1) not in names]
    assert not bad, f"{len(bad)} of {len(out)} lines not decoded, e.g. {bad[:3]}"


def _by_id(frames) -> dict[int, list[bytes]]:
    out: dict[int, list[bytes]] = {}
    for m in frames:
        out.setdefault(m.arbitration_id, []).append(bytes(m.data))
    return out


def _contiguous_in(small: list[bytes], big: list[bytes]) -> bool:
    n = len(small)
    return any(big[i:i + n] == small for i in range(len(big) - n + 1))


def _cantools() -> str:
    venv = Path(sys.executable).parent / "cantools"
    return str(venv) if venv.exists() else "cantools"
