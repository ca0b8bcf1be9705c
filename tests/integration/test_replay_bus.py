"""Open-loop replay over the real cross-process bus: the plant's side of the golden lock-step log drives a
live ``hil-ctrl`` process, which must answer with exactly the logged commands (it sees the same feedback).

Bus: ``HIL_TEST_BUS`` (``tools/run-tests.sh``: vcan0 where it exists, else udp_multicast in a private network
namespace), a port of its own (``bus_spec`` fixture, tests/conftest.py); without it the test fails, never skips.

The golden log was recorded in lock-step, 500 cycles in 0.12 s of wall time. It is replayed at
``--speed 0.25`` (about one cycle per millisecond, the real-time pace; at full lock-step pace an open-loop
replay can outrun a Python controller and overflow a socket buffer). Its largest feedback gap (1.25 ms) then
becomes 5 ms, hil-ctrl's default feedback timeout, and a stall of the shared test host would add to it; a
timeout makes the live controller FAULT and reset, a timing artefact rather than a controller difference,
so hil-ctrl runs with ``--fb-timeout-ms 100`` here.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from hil.canbus.bus import open_bus
from hil.canbus.codec import Codec
from hil.record.canlog import read_log
from hil.cli.main import main

pytestmark = [pytest.mark.bus, pytest.mark.timeout(120)]

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
GOLDEN = DATA / "golden_smc_smdo_lockstep.log"
FROZEN = ["--gains-file", str(DATA / "golden_gains.yaml"), "--config", str(DATA / "golden_plant.yaml")]
CMD_ID, STATUS_ID = 0x050, 0x210


class Listener:
    """A third node on the bus: records every MCU_CurrentCmd it hears (bounded in time)."""

    def __init__(self, spec: str, seconds: float) -> None:
        self.bus = open_bus(spec)
        self.cmds: list[bytes] = []
        self.status_seen = threading.Event()
        self._stop = threading.Event()
        self._end = time.monotonic() + seconds
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set() and time.monotonic() < self._end:
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            if msg.arbitration_id == STATUS_ID:
                self.status_seen.set()
            elif msg.arbitration_id == CMD_ID:
                self.cmds.append(bytes(msg.data))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(5)
        self.bus.shutdown()


def _commands(frames: list[can.Message], codec: Codec) -> tuple[list[dict], list[dict]]:
    """(answers to feedback, the controller's cyclic commands: safe ones and repeats of the newest) among the
    MCU_CurrentCmd frames, each in order, as decoded payloads with their alive counter. A repeat carries the
    same FbEcho as the enabled command before it."""
    answers, cyclic = [], []
    prev: dict | None = None
    for m in frames:
        if m.arbitration_id != CMD_ID:
            continue
        d = codec.decode(m)
        v = {**d.values, "counter": d.counter}
        repeat = prev is not None and prev["CurrentCmd_Enable"] == 1 and prev["CurrentCmd_FbEcho"] == v["CurrentCmd_FbEcho"]
        (answers if v["CurrentCmd_Enable"] == 1 and not repeat else cyclic).append(v)
        prev = v
    return answers, cyclic


def _payload(v: dict) -> tuple:
    return tuple(v[k] for k in ("CurrentCmd_IqRef", "CurrentCmd_IdRef", "CurrentCmd_Enable", "CurrentCmd_FbEcho"))


def test_plant_side_replay_drives_live_ctrl_to_the_logged_commands(bus_spec, tmp_path, capsys):
    codec = Codec()
    golden = list(read_log(GOLDEN))
    logged, logged_faults = _commands(golden, codec)
    assert len(logged) == 500 and not logged_faults

    ctrl_log = tmp_path / "ctrl.log"
    err = open(tmp_path / "ctrl.stderr.txt", "wb")  # noqa: SIM115
    ctrl = subprocess.Popen([sys.executable, "-m", "hil.cli.ctrl", "--bus", bus_spec, "--controller", "smc-smdo",
                             "--no-rt", "--can-log", str(ctrl_log), "--duration", "60", "--fb-timeout-ms", "100",
                             *FROZEN], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
    listener = Listener(bus_spec, seconds=90)
    try:
        deadline = time.monotonic() + 30
        while not listener.status_seen.wait(0.1):
            assert ctrl.poll() is None, f"hil-ctrl exited early: {(tmp_path / 'ctrl.stderr.txt').read_text()}"
            assert time.monotonic() < deadline, "hil-ctrl sent no MCU_Status within 30 s"
        rc = main(["replay", str(GOLDEN), "--bus", bus_spec, "--sender", "PLANT,VCU", "--speed", "0.25"])
        out = capsys.readouterr().out
        assert rc == 0, out
        time.sleep(0.3)  # the last answers on their way
    finally:
        if ctrl.poll() is None:
            ctrl.send_signal(signal.SIGTERM)
            try:
                ctrl.wait(15)
            except subprocess.TimeoutExpired:
                ctrl.kill()
                ctrl.wait(5)
        err.close()
        listener.close()
    assert ctrl.returncode == 0, (tmp_path / "ctrl.stderr.txt").read_text()
    print(out)

    # the live controller's answers, from its own CAN log, are the logged ones signal for signal (the
    # controller is a cyclic sender: between the replay's feedback frames, 4 ms apart at 1/4 speed, it
    # repeats its newest command, so its alive counter runs ahead of the lock-step log's); the counter
    # moves +1 on every frame it sent
    ctrl_frames = list(read_log(ctrl_log))
    live, live_cyclic = _commands(ctrl_frames, codec)
    assert len(live) == len(logged)
    first_bad = next((i for i, (a, b) in enumerate(zip(live, logged)) if _payload(a) != _payload(b)), None)
    assert first_bad is None, f"command #{first_bad}: live {live[first_bad]} logged {logged[first_bad]}"
    # a third node on the bus heard the same commands, and the alive counter +1 on every one
    on_bus = [can.Message(arbitration_id=CMD_ID, data=d, is_extended_id=False, check=False) for d in listener.cmds]
    heard, _ = _commands(on_bus, codec)
    assert [_payload(v) for v in heard] == [_payload(v) for v in logged]
    counters = [codec.decode(m).counter for m in on_bus]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))

    # and the controller-side, real-time log re-runs offline to the same commands
    capsys.readouterr()
    assert main(["replay", str(ctrl_log), "--rerun-controller", "smc-smdo", *FROZEN]) == 0
    out = capsys.readouterr().out
    # its cyclic commands (safe ones before and after the feedback, repeats between) are reproduced as well
    assert f"{500 + len(live_cyclic)} commands match (500 answers to 500 feedback frames" in out, out
