"""The authenticated profile (``--secoc-key``) against a live pair: a rogue node that knows the protocol but
not the key (`hil fault spoof-valid` with a key of its own: valid CRC, next counter, next freshness value),
and a replay of genuine frames (`hil fault stale`), are never acted on and every such frame is counted; the
pair runs the scenario as if they were not there. What the rogues sent is read back from the daemons' CAN
logs with cantools, independently of the daemons' own accounts."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import cantools
import numpy as np
import pytest

from tests.integration.conftest import wait_for

pytestmark = [pytest.mark.bus, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
DB = cantools.database.load_file(str(ROOT / "dbc" / "hil_ev_fd_secoc.dbc"), strict=True)
CMD = DB.get_message_by_name("MCU_CurrentCmd").frame_id


def _keys(tmp: Path) -> tuple[Path, Path]:
    good, wrong = tmp / "run.key", tmp / "rogue.key"
    good.write_text("8f1c2a6b9d0e4f3a7b5c1d2e3f4a5b6c\n")
    wrong.write_text("00000000000000000000000000000000\n")
    return good, wrong


def _args(bus: str, tmp: Path, node: str, key: Path) -> list[str]:
    return ["--bus", bus, "--secoc-key", str(key), "--stats", str(tmp / f"{node}.json"),
            "--can-log", str(tmp / f"{node}.log"), "--signals", str(tmp / f"{node}.npz")]


def _commands(path: Path) -> list[bytes]:
    """The payload of every MCU_CurrentCmd frame in a candump-format log."""
    out = []
    for line in path.read_text().splitlines():
        ident, _, data = line.split()[2].partition("#")
        if int(ident, 16) == CMD:
            out.append(bytes.fromhex(data[2:] if data.startswith("#") else data))  # FD: "##<flags><data>"
    return out


def _pair(daemons, bus: str, tmp: Path, key: Path):
    ctrl = daemons.start("ctrl", *_args(bus, tmp, "ctrl", key), "--controller", "smc-smdo")
    plant = daemons.start("plant", *_args(bus, tmp, "plant", key), "--scenario", "paper-load-step",
                          "--started-file", str(tmp / "started"))
    return ctrl, plant


def _results(daemons, tmp: Path, ctrl, plant) -> tuple[dict, dict, dict[str, np.ndarray]]:
    assert plant.wait(90) == 0, daemons.stderr("plant")
    assert daemons.stop(ctrl) == 0, daemons.stderr("ctrl")
    with np.load(tmp / "plant.npz") as rec:
        record = {k: rec[k] for k in ("iq_ref", "inv_state")}
    return json.loads((tmp / "plant.json").read_text()), json.loads((tmp / "ctrl.json").read_text()), record


@pytest.mark.timeout(150)
def test_a_spoofer_without_the_key_is_never_acted_on_and_every_frame_is_counted(daemons, bus_spec, tmp_path):
    key, wrong = _keys(tmp_path)
    rogue = daemons.start("fault", "spoof-valid", "--bus", bus_spec, "--secoc-key", str(wrong), "--message",
                          "MCU_CurrentCmd", "--after", "500", "--duration", "60", "--count", "1000")
    wait_for(lambda: "listening" in daemons.stderr("fault"), 60, "the rogue node's start")
    ctrl, plant_proc = _pair(daemons, bus_spec, tmp_path, key)
    plant, ctrl_st, rec = _results(daemons, tmp_path, ctrl, plant_proc)
    daemons.stop(rogue)
    rogue_frames = [d for d in _commands(tmp_path / "plant.log")
                    if DB.decode_message(CMD, d)["CurrentCmd_IqRef"] == pytest.approx(-40.0)]
    assert len(rogue_frames) > 100, "the rogue's frames are not in the plant's CAN log"
    # never acted on: no -40 A in any cycle, no intrusion reaction (the frames are dropped first); a SAFE
    # episode may come from a host stall under load, never from the rogue
    assert not np.any(np.isclose(rec["iq_ref"], -40.0))
    assert plant["intrusions"] == [] and ctrl_st["intrusions"] == [], (plant["events"], ctrl_st["events"])
    assert not any("intrusion" in e["text"] for e in plant["events"] + ctrl_st["events"])
    # every rogue frame counted, by both receivers (the controller hears its own ID from the rogue)
    assert plant["secoc"]["rejected"] == {"mac": len(rogue_frames)}
    ctrl_rogue = [d for d in _commands(tmp_path / "ctrl.log")
                  if DB.decode_message(CMD, d)["CurrentCmd_IqRef"] == pytest.approx(-40.0)]
    assert ctrl_st["secoc"]["rejected_by_message"] == {"MCU_CurrentCmd": len(ctrl_rogue)}
    assert plant["e2e"]["ok"] > 1000  # the genuine commands went on (2000 cycles; fewer frames when stalled)


@pytest.mark.timeout(150)
def test_replayed_genuine_frames_are_never_acted_on_and_every_one_is_counted(daemons, bus_spec, tmp_path):
    key, wrong = _keys(tmp_path)
    ctrl, plant_proc = _pair(daemons, bus_spec, tmp_path, key)
    wait_for(lambda: (tmp_path / "started").exists(), 60, "the plant's start")
    rogue = daemons.start("fault", "stale", "--bus", bus_spec, "--secoc-key", str(wrong), "--message",
                          "MCU_CurrentCmd", "--rate", "500", "--duration", "1", "--count", "500")
    plant, _ctrl_st, _rec = _results(daemons, tmp_path, ctrl, plant_proc)
    assert rogue.wait(30) == 0, daemons.stderr("fault")
    frames = _commands(tmp_path / "plant.log")
    replays = sum(n - 1 for n in Counter(frames).values())  # a replay is a frame the log holds already
    assert replays > 100
    assert plant["secoc"]["rejected"] == {"freshness": replays}
    assert plant["intrusions"] == [], plant["events"]  # refused at the door: no reaction


def _hil(*args: str, timeout: float) -> "subprocess.CompletedProcess[str]":
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "hil.cli.main", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.timeout(240)
def test_an_authenticated_hil_run_equals_hil_sim_with_the_same_key_and_a_keyless_spoofer_changes_nothing(
        daemons, bus_spec, tmp_path):
    # `hil run --lockstep --secoc-key` (both daemons on the authenticated profile) with a keyless spoofer on
    # the bus the whole time, against `hil sim --secoc-key` (the nodes in-process, sealing and verifying every
    # frame with the same key): the same signals, bit for bit, so the spoofer was never acted on
    key, wrong = _keys(tmp_path)
    rogue = daemons.start("fault", "spoof-valid", "--bus", bus_spec, "--secoc-key", str(wrong), "--message",
                          "MCU_CurrentCmd", "--after", "200", "--duration", "120", "--count", "100000")
    wait_for(lambda: "listening" in daemons.stderr("fault"), 60, "the rogue node's start")
    run = _hil("run", "paper-load-step", "--lockstep", "--bus", bus_spec, "--secoc-key", str(key), "--no-rrd",
               "--no-twin", "--out", str(tmp_path / "run"), timeout=180)
    daemons.stop(rogue)
    assert run.returncode == 0, run.stderr
    sim = _hil("sim", "paper-load-step", "--secoc-key", str(key), "--out", str(tmp_path / "sim"), "--json",
               timeout=120)
    assert sim.returncode == 0, sim.stderr
    assert json.loads(sim.stdout)["sim_path"] == "nodes"  # sealed and verified, not the compiled loop
    from hil.record.signals import load

    got, ref = load(tmp_path / "run" / "signals.npz"), load(tmp_path / "sim" / "signals.npz")
    assert set(got) == set(ref) and len(ref["t"]) == 2000
    for name in ref:
        np.testing.assert_array_equal(got[name], ref[name], err_msg=name)
    assert not np.any(np.isclose(got["iq_ref"], -40.0))
    # the run was on the authenticated profile, and every rogue frame in the plant's CAN log was refused
    plant = json.loads((tmp_path / "run" / "plant.json").read_text())
    rogue_frames = [d for d in _commands(tmp_path / "run" / "bus.log")
                    if DB.decode_message(CMD, d)["CurrentCmd_IqRef"] == pytest.approx(-40.0)]
    assert len(rogue_frames) > 100, "the rogue's frames are not in the run's CAN log"
    assert plant["secoc"]["rejected"] == {"mac": len(rogue_frames)}
    assert plant["intrusions"] == [] and plant["safe_state_entries_s"] == []


def test_hil_run_and_hil_sim_refuse_a_bad_key_in_one_line_before_any_work(tmp_path):
    bad = tmp_path / "short.key"
    bad.write_text("0011\n")
    for cmd in (["run", "paper-load-step", "--lockstep", "--out", str(tmp_path / "run")],
                ["sim", "paper-load-step"]):
        done = _hil(*cmd, "--secoc-key", str(bad), timeout=60)
        assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and "--secoc-key" in lines[0], lines
    assert not (tmp_path / "run").exists() or not any((tmp_path / "run").iterdir())
