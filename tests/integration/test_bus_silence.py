"""A peer that falls silent, and a bus that is not there.

The daemons run as real processes in real time (``python -m hil.cli.plant`` / ``hil.cli.ctrl``), each writing
its ``--stats`` JSON and ``--can-log`` (candump) into the test's directory; one of them is SIGKILLed
mid-scenario. The times are read from the CAN log (wall clock of the frames) and from the survivor's stats.

- controller killed: the plant must enter SAFE within its command timeout (5 ms) plus one cycle of the last
  command it received, flag it in INV_Status (state SAFE, fault bit 0) within one more INV_Status period, and
  command no current from then on;
- plant killed: the controller must enter FAULT (stats ``faults_s``), and say so in MCU_Status
  (CtrlSt_State = 2) while commanding zero current.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.canbus import netns
from hil.canbus.bus import vcan_available
from hil.record.canlog import read_log
from tests.integration.conftest import REPO, SCENARIO, Daemons, wait_for

pytestmark = [pytest.mark.bus, pytest.mark.timeout(90)]

CYCLE_S = 0.001
CMD_TIMEOUT_S = 0.005  # hil-plant --cmd-timeout-ms default
FB_TIMEOUT_S = 0.005  # hil-ctrl --fb-timeout-ms default
STATUS_PERIOD_S = 0.010  # INV_Status / MCU_Status GenMsgCycleTime
MARGIN_S = 0.001  # receive-to-handle delay and wake lateness of the detecting cycle
STARTUP_S = 40.0  # imports, numba kernel load, waiting for the peer

SPEED_LSB_RPM = 0.0625  # Fb_Speed scale in the DBC
INV_SAFE = 2
CTRL_RUN, CTRL_FAULT = 1, 2
FAULT_CMD_TIMEOUT = 1 << 0


def _frames(log: Path, dbc, name: str) -> list[tuple[float, dict]]:
    fid = dbc.get_message_by_name(name).frame_id
    return [(f.timestamp, dbc.decode_message(fid, bytes(f.data), decode_choices=False))
            for f in read_log(log) if f.arbitration_id == fid]


def _has_frame(log: Path, frame_id: int) -> bool:
    """True once the (periodically flushed) candump log holds a frame with ``frame_id``."""
    try:
        return f" {frame_id:03X}#".encode() in log.read_bytes()
    except FileNotFoundError:
        return False


def _plant_t0(fb: list[tuple[float, dict]], status: list[tuple[float, dict]]) -> float:
    """Wall-clock time of the plant's cycle 0 (t_sim = 0), from the log.

    INV_Status goes out in cycles k = 5, 15, 25, ... right after the cycle's deadline, so each one gives
    ``t0 + (5 + 10 j) ms + its send delay``; the smallest estimate (of those near their median, which drops a
    frame sent late by a VM pause) is t0 to within tens of µs. The first INV_Feedback alone can be a fraction
    of a millisecond late: the plant drains its receive queue first.
    """
    ts0 = fb[0][0]
    est = [t - (0.005 + STATUS_PERIOD_S * round((t - ts0 - 0.005) / STATUS_PERIOD_S)) for t, _ in status
           if t >= ts0]
    if not est:
        return ts0
    mid = float(np.median(est))
    return min(e for e in est if abs(e - mid) <= CYCLE_S)


def _skipped_slots(stamps: list[float], t_from: float, t_to: float, period: float) -> int:
    """Cycles the sender skipped (no frame sent) between ``t_from`` and ``t_to``, from its frame gaps."""
    inside = [t for t in stamps if t_from - period <= t <= t_to + period]
    return sum(max(0, round((b - a) / period) - 1) for a, b in zip(inside, inside[1:]))


def _daemon_args(bus: str, tmp: Path, node: str) -> list[str]:
    return ["--bus", bus, "--stats", str(tmp / f"{node}.json"), "--can-log", str(tmp / f"{node}.log"),
            "--signals", str(tmp / f"{node}.npz")]


def _scenario_running(daemons, log: Path, frame_id: int, procs) -> None:
    def started() -> bool:
        for p, name in procs:
            if p.poll() is not None:
                pytest.fail(f"{name} exited early (code {p.returncode}): {daemons.stderr(name)}",
                            pytrace=False)
        return _has_frame(log, frame_id)

    wait_for(started, STARTUP_S, f"INV_Feedback frames in {log.name}")


def test_plant_enters_safe_state_when_the_controller_is_killed(bus_spec, daemons, tmp_path, dbc):
    ctrl = daemons.start("ctrl", *_daemon_args(bus_spec, tmp_path, "ctrl"), "--controller", "smc-smdo")
    plant = daemons.start("plant", *_daemon_args(bus_spec, tmp_path, "plant"), "--scenario", SCENARIO)
    plant_log = tmp_path / "plant.log"
    _scenario_running(daemons, plant_log, dbc.get_message_by_name("INV_Feedback").frame_id,
                      [(ctrl, "ctrl"), (plant, "plant")])
    time.sleep(0.4)  # well into the 2 s scenario (the log is flushed every 0.2 s)
    ctrl.send_signal(signal.SIGKILL)
    ctrl.wait(10)
    assert plant.wait(30) == 0, daemons.stderr("plant")

    stats = json.loads((tmp_path / "plant.json").read_text())
    assert stats["result"] == "completed", stats["result"]
    fb = _frames(plant_log, dbc, "INV_Feedback")
    cmds = _frames(plant_log, dbc, "MCU_CurrentCmd")
    status = _frames(plant_log, dbc, "INV_Status")
    assert cmds, "no command frame in the plant's CAN log"
    t0 = _plant_t0(fb, status)
    t_cmd = cmds[-1][0]  # the last command the plant heard (wall clock of the log)
    t_cmd_sim = t_cmd - t0
    assert 0.2 < t_cmd_sim < 1.8, \
        f"the controller was not killed mid-scenario (last command at {t_cmd_sim:.3f} s)"

    # the plant's own account: the first SAFE entry after the last command, and no resume after it
    entries = [t for t in stats["safe_state_entries_s"] if t >= t_cmd_sim - CYCLE_S]
    assert entries, f"plant never entered SAFE after the last command at {t_cmd_sim:.4f} s: {stats['events']}"
    t_safe = entries[0]
    t_safe_wall = t0 + t_safe
    delay = t_safe - t_cmd_sim
    # the plant checks once per cycle it runs: slots it skipped meanwhile (a missed deadline) delay the check
    skipped = _skipped_slots([t for t, _ in fb], t_cmd, t_safe_wall + CYCLE_S / 2, CYCLE_S)
    limit = CMD_TIMEOUT_S + CYCLE_S + MARGIN_S + skipped * CYCLE_S
    assert CMD_TIMEOUT_S - MARGIN_S <= delay <= limit, (
        f"SAFE {delay * 1e3:.2f} ms after the last command; expected the {CMD_TIMEOUT_S * 1e3:g} ms "
        f"timeout + at most one {CYCLE_S * 1e3:g} ms cycle + {MARGIN_S * 1e3:g} ms margin"
        + (f" + {skipped} skipped slot(s)" if skipped else ""))
    assert not [t for t in stats["resumes_s"] if t > t_safe], "plant resumed without a controller"
    print(f"plant SAFE {delay * 1e3:.3f} ms after the last command (skipped slots {skipped})")

    # on the bus: the first INV_Status sent from the SAFE cycle on says SAFE (fault bit 0: command timeout)
    after = [(t, v) for t, v in status if t > t_cmd]
    running = [v["InvSt_State"] for t, v in after if t < t_safe_wall - MARGIN_S]
    assert all(s != INV_SAFE for s in running), "INV_Status said SAFE before the plant entered SAFE"
    # frames within ±MARGIN_S of the SAFE entry may belong to the cycle before it (a status tick one cycle
    # earlier, seen through the wall-clock estimate of the plant's t0): judge the first one clearly after
    flagged = [(i, t) for i, (t, v) in enumerate(after) if t >= t_safe_wall + MARGIN_S]
    assert flagged, "no INV_Status frame after the SAFE entry"
    i_first, t_first = flagged[0]
    assert after[i_first][1]["InvSt_State"] == INV_SAFE, \
        f"the first INV_Status after the SAFE entry says state {after[i_first][1]['InvSt_State']}"
    assert all(v["InvSt_State"] == INV_SAFE and int(v["InvSt_Faults"]) & FAULT_CMD_TIMEOUT
               for _, v in after[i_first:]), \
        "INV_Status left SAFE (or lost the timeout bit) with no controller"
    prev = [t for t, _ in status if t < t_first]
    skipped_status = max(0, round((t_first - prev[-1]) / STATUS_PERIOD_S) - 1) if prev else 0
    t_flag = t_first - t_cmd
    print(f"first SAFE INV_Status {t_flag * 1e3:.3f} ms after the last command (skipped {skipped_status})")
    assert t_flag <= limit + STATUS_PERIOD_S * (1 + skipped_status), (
        f"first SAFE INV_Status {t_flag * 1e3:.2f} ms after the last command"
        + (f" ({skipped_status} INV_Status slot(s) skipped)" if skipped_status else ""))

    # and the plant commanded no current from its SAFE entry to the end of the scenario
    with np.load(tmp_path / "plant.npz") as rec:
        t, iq_ref, id_ref, state = rec["t"], rec["iq_ref"], rec["id_ref"], rec["inv_state"]
    k_safe = int(np.searchsorted(t, t_safe - 1e-9))
    assert k_safe < len(t) - 100, "too little of the scenario left after SAFE to check"
    assert np.all(iq_ref[k_safe:] == 0.0) and np.all(id_ref[k_safe:] == 0.0), "current commanded after SAFE"
    assert np.all(state[k_safe:] == INV_SAFE)
    assert np.any(iq_ref[:k_safe] != 0.0), "the controller never commanded current before it was killed"


def test_controller_faults_when_the_plant_goes_silent(bus_spec, daemons, tmp_path, dbc):
    ctrl = daemons.start("ctrl", *_daemon_args(bus_spec, tmp_path, "ctrl"), "--controller", "smc-smdo")
    plant = daemons.start("plant", *_daemon_args(bus_spec, tmp_path, "plant"), "--scenario", SCENARIO)
    ctrl_log = tmp_path / "ctrl.log"
    _scenario_running(daemons, ctrl_log, dbc.get_message_by_name("INV_Feedback").frame_id,
                      [(ctrl, "ctrl"), (plant, "plant")])
    time.sleep(0.4)
    plant.send_signal(signal.SIGKILL)
    plant.wait(10)
    time.sleep(0.3)  # several MCU_Status periods without feedback
    assert ctrl.poll() is None, f"hil-ctrl exited when the plant went silent: {daemons.stderr('ctrl')}"
    assert daemons.stop(ctrl) == 0, daemons.stderr("ctrl")

    stats = json.loads((tmp_path / "ctrl.json").read_text())
    assert stats["result"] == "stopped by SIGTERM"
    assert stats["faults_s"], f"controller never entered FAULT: {stats['events']}"
    assert any("FAULT" in e["text"] for e in stats["events"])

    fb = _frames(ctrl_log, dbc, "INV_Feedback")
    status = _frames(ctrl_log, dbc, "MCU_Status")
    cmds = _frames(ctrl_log, dbc, "MCU_CurrentCmd")
    assert len(fb) > 100, "the plant was killed before the scenario was under way"
    t_fb = fb[-1][0]  # the last feedback the controller heard
    before = [v["CtrlSt_State"] for t, v in status if fb[0][0] + 0.05 < t < t_fb]
    assert CTRL_RUN in before, f"MCU_Status never RUN while fed: {set(before)}"
    after = [(t, v) for t, v in status if t > t_fb]
    fault = [(t, v) for t, v in after if v["CtrlSt_State"] == CTRL_FAULT]
    assert fault, f"no MCU_Status with CtrlSt_State FAULT (2) after the last feedback: {after[:3]}"
    t_flag = fault[0][0] - t_fb
    # the controller checks the timeout on every pass of its loop (<= 1 ms apart) and sends MCU_Status on
    # entering FAULT; a stall of the controller itself shows as a gap in its MCU_Status frames
    prev = [t for t, _ in status if t < fault[0][0]]
    stall = max(0.0, fault[0][0] - prev[-1] - STATUS_PERIOD_S) if prev else 0.0
    print(f"first FAULT MCU_Status {t_flag * 1e3:.3f} ms after the last feedback "
          f"(stall {stall * 1e3:.1f} ms)")
    assert t_flag <= FB_TIMEOUT_S + CYCLE_S + STATUS_PERIOD_S + MARGIN_S + stall, \
        f"first FAULT MCU_Status {t_flag * 1e3:.2f} ms after the last feedback"
    first = after.index(fault[0])
    assert all(v["CtrlSt_State"] == CTRL_FAULT for _, v in after[first:]), "left FAULT with no feedback"
    assert len(after[first:]) >= 10, "MCU_Status stopped while in FAULT"
    # the commands it keeps sending in FAULT are zero current, gates disabled
    late_cmds = [v for t, v in cmds if t >= fault[0][0]]
    assert late_cmds, "no command frames in FAULT"
    assert all(v["CurrentCmd_IqRef"] == 0 and v["CurrentCmd_IdRef"] == 0 and v["CurrentCmd_Enable"] == 0
               for v in late_cmds), "non-zero command in FAULT"


PAUSE_S = 0.030  # a daemon is frozen (SIGSTOP) this long mid-scenario, then continued (SIGCONT)


@pytest.fixture(scope="module")
def frozen_run(new_bus_spec, tmp_path_factory, dbc):
    """``frozen_run(node)``: a real-time run in which ``node`` ("plant" or "ctrl") is frozen for PAUSE_S
    mid-scenario; returns its output directory (one run per node and module).

    Plant frozen: the controller hears no feedback for 30 ms (FAULT), then hears it again (recovery); the
    plant, woken, skips the ~30 slots it slept through (no frames for them). Controller frozen: the plant
    goes SAFE; the controller, woken, answers the ~30 feedback frames queued for it in one burst.
    """
    cache: dict[str, Path] = {}
    procs: list[Daemons] = []

    def get(node: str) -> Path:
        if node in cache:
            return cache[node]
        tmp = tmp_path_factory.mktemp(f"frozen-{node}")
        d = Daemons(tmp)
        procs.append(d)
        bus = new_bus_spec()
        ctrl = d.start("ctrl", *_daemon_args(bus, tmp, "ctrl"), "--controller", "smc-smdo")
        plant = d.start("plant", *_daemon_args(bus, tmp, "plant"), "--scenario", SCENARIO)
        _scenario_running(d, tmp / "plant.log", dbc.get_message_by_name("INV_Feedback").frame_id,
                          [(ctrl, "ctrl"), (plant, "plant")])
        time.sleep(0.3)
        frozen = plant if node == "plant" else ctrl
        frozen.send_signal(signal.SIGSTOP)
        try:
            time.sleep(PAUSE_S)
        finally:
            frozen.send_signal(signal.SIGCONT)
        assert plant.wait(30) == 0, d.stderr("plant")
        time.sleep(0.2)  # the controller answers what is still queued for it
        assert d.stop(ctrl) == 0, d.stderr("ctrl")
        cache[node] = tmp
        return tmp

    try:
        yield get
    finally:
        for d in procs:
            d.cleanup()


@pytest.mark.timeout(60)
def test_controller_recovers_when_a_frozen_plant_resumes(frozen_run):
    out = frozen_run("plant")
    plant = json.loads((out / "plant.json").read_text())
    ctrl = json.loads((out / "ctrl.json").read_text())
    assert plant["result"] == "completed" and plant["cycles"] == 2000
    assert plant["deadline_misses"] >= 0.5 * PAUSE_S / CYCLE_S, \
        "the plant did not skip the slots it slept through"
    assert ctrl["faults_s"], f"no FAULT while the plant was frozen: {ctrl['events']}"
    assert ctrl["recoveries_s"], f"the controller did not recover when feedback returned: {ctrl['events']}"
    with np.load(out / "plant.npz") as rec:
        iq_ref = rec["iq_ref"]
    assert np.any(iq_ref[-100:] != 0.0), "no current commanded at the end: the loop did not resume"


@pytest.mark.timeout(60)
def test_plant_resumes_when_a_frozen_controller_answers_again(frozen_run):
    out = frozen_run("ctrl")
    plant = json.loads((out / "plant.json").read_text())
    assert plant["result"] == "completed" and plant["cycles"] == 2000
    assert plant["safe_state_entries_s"], f"no SAFE while the controller was frozen: {plant['events']}"
    last_safe = plant["safe_state_entries_s"][-1]
    assert [t for t in plant["resumes_s"] if t > last_safe], f"the plant stayed SAFE: {plant['events']}"
    with np.load(out / "plant.npz") as rec:
        iq_ref, state = rec["iq_ref"], rec["inv_state"]
    assert np.all(state[-100:] == 1) and np.any(iq_ref[-100:] != 0.0), "the loop did not resume"


@pytest.mark.timeout(60)
@pytest.mark.parametrize("frozen", ["plant", "ctrl"])
def test_controller_record_stays_on_the_plant_cycle_grid(frozen_run, frozen):
    """The controller's per-feedback record names, as its k, the plant cycle whose feedback it answered,
    whichever side stalled (merge() puts d_hat, s and the controller state on the plant's grid by k).

    Checked frame by frame: the speed the controller recorded for k is the plant's true speed of cycle k
    quantised as INV_Feedback carries it (0.0625 rpm/bit), k only moves forward, and the last feedback (of
    cycle 1999, or of the last cycle the plant did not skip) is recorded with its cycle. A k off by 16 means
    the slot number was unwrapped wrongly.
    """
    out = frozen_run(frozen)
    plant = json.loads((out / "plant.json").read_text())
    n = plant["cycles"]
    with np.load(out / "ctrl.npz") as rec:
        k, speed_meas = rec["k"].astype(np.int64), rec["speed_meas"]
    with np.load(out / "plant.npz") as rec:
        speed_true = rec["speed"]
    steps = np.diff(k)
    assert np.all(steps >= 1), \
        f"controller's k steps back or repeats: {sorted(set(steps[steps < 1].tolist()))}"
    assert 0 <= k.min() and k.max() < n, f"controller's k {k.min()}..{k.max()} outside the plant's 0..{n - 1}"
    off = np.abs(speed_meas - speed_true[k]) > SPEED_LSB_RPM / 2 + 1e-9
    if off.any():
        i = int(np.argmax(off))
        near = [j - k[i] for j in range(max(0, k[i] - 40), min(n, k[i] + 40))
                if abs(speed_meas[i] - speed_true[j]) <= SPEED_LSB_RPM / 2 + 1e-9]
        pytest.fail(f"{int(off.sum())} of {len(k)} controller records are off the plant's cycle grid; "
                    f"first at record {i}, k = {k[i]}: recorded speed {speed_meas[i]:.4f} rpm, plant's speed "
                    f"of cycle k {speed_true[k[i]]:.4f} rpm (matching cycles at k{near[:4]}); plant skipped "
                    f"{plant['deadline_misses']} slots, k jumps {sorted(set(steps[steps > 1].tolist()))}",
                    pytrace=False)
    # the plant's last feedback is of its last cycle unless it skipped the slots at the end (a loaded host:
    # "the scenario's end passed during the pause", simulated, unsent)
    skipped = {round(s["t"] / CYCLE_S) + i for s in plant["skipped_slots"] for i in range(s["n"])}
    last_sent = max(set(range(n)) - skipped)
    assert k[-1] == last_sent, (f"controller's last k {k[-1]}, the plant's last feedback was of cycle {last_sent} "
                                f"(its last cycle {n - 1}, {len(skipped)} slots skipped)")


@pytest.mark.timeout(60)
def test_plant_on_a_missing_vcan0_says_how_to_create_it():
    """``hil-plant --bus vcan0`` without vcan0: non-zero exit and ONE stderr line naming vcan0 and the fix.

    Where vcan0 exists, the plant runs in a fresh network namespace of its own, which has no vcan0; where no
    such namespace can be made either, it is pointed at a vcan channel that does not exist.
    """
    channel = "vcan0"
    prefix: list[str] = []
    if vcan_available("vcan0"):
        if netns.can_create_netns():
            prefix = ["unshare", "-n", "--"]
        else:
            channel = next(f"vcan{n}" for n in range(90, 200) if not vcan_available(f"vcan{n}"))
    cmd = [*prefix, sys.executable, "-m", "hil.cli.plant", "--bus", channel, "--wait-peer", "1"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=50, cwd=REPO)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{r.stderr}"
    line = lines[0]
    assert line.startswith("hil-plant: error:") and channel in line, line
    assert f"ip link add dev {channel} type vcan" in line, f"does not say how to create {channel}: {line}"
    assert r.stdout == ""
