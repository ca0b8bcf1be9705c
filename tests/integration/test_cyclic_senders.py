"""Every cyclic message at its GenMsgCycleTime whether or not the peer is there (issue 10, item 2).

hil-ctrl runs alone on a bus (no plant) in real time; a plain python-can bus in the test (no project code)
captures what it sends. The periods are taken from the capture's receive stamps. With a peer present the
same is checked by test_bus_frames.py::test_realtime_periods_match_gen_msg_cycle_time.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

import can
import cantools
import pytest

from hil.canbus.bus import parse_bus_spec
from tests.integration.conftest import DBC_PATH, REPO

pytestmark = [pytest.mark.bus, pytest.mark.timeout(90)]

CAPTURE_S = 2.0


def test_the_controller_sends_its_cyclic_messages_without_a_plant(new_bus_spec, tmp_path):
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    spec = parse_bus_spec(new_bus_spec())
    capture = can.Bus(interface=spec.interface, channel=spec.channel, **spec.kwargs)
    ctrl = subprocess.Popen([sys.executable, "-m", "hil.cli.ctrl", "--bus", str(spec), "--controller", "smc-smdo",
                             "--duration", "20", "--quiet"], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=open(tmp_path / "ctrl.stderr.txt", "wb"))  # noqa: SIM115
    stamps: dict[int, list[float]] = {}
    payloads: list[dict] = []
    cmd = db.get_message_by_name("MCU_CurrentCmd")
    try:
        end = time.monotonic() + 40.0
        started = None
        while time.monotonic() < end:
            msg = capture.recv(0.1)
            if msg is None:
                assert ctrl.poll() is None, (tmp_path / "ctrl.stderr.txt").read_text()
                continue
            started = started or time.monotonic()
            stamps.setdefault(msg.arbitration_id, []).append(msg.timestamp)
            if msg.arbitration_id == cmd.frame_id:
                payloads.append(db.decode_message(cmd.frame_id, bytes(msg.data), decode_choices=False))
            if time.monotonic() - started > CAPTURE_S:
                break
    finally:
        ctrl.terminate()
        ctrl.wait(10)
        capture.shutdown()
    report = []
    for name in ("MCU_CurrentCmd", "MCU_Status", "MCU_Timing", "MCU_Diag"):
        m = db.get_message_by_name(name)
        ts = stamps.get(m.frame_id, [])
        gaps = sorted(b - a for a, b in zip(ts, ts[1:]))
        period = m.cycle_time / 1000.0
        assert len(gaps) >= 0.5 * CAPTURE_S / period, f"{name}: {len(ts)} frames in {CAPTURE_S} s without a plant"
        med = statistics.median(gaps)
        p99 = gaps[int(0.99 * (len(gaps) - 1))]
        report.append(f"{name} median {med * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms (GenMsgCycleTime {m.cycle_time} ms)")
        assert abs(med - period) <= 0.1 * period, report[-1]
    print("; ".join(report))
    # with no plant, the safe command: zero current, gates disabled; the alive counter +1 on every frame
    assert all(p["CurrentCmd_Enable"] == 0 and p["CurrentCmd_IqRef"] == 0 for p in payloads)
    counters = [p["CurrentCmd_Counter"] for p in payloads]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
