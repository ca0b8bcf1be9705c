"""`hil replay` and `hil view`: timed replay on an in-process virtual bus, filters, bad logs, the offline
controller re-run against the golden lock-step log (tests/data/, made by tools/make_golden.py), and
FAULT / lost-frame handling on logs produced by the real hil-ctrl frame handler."""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import pytest
import yaml

from hil.canbus.bus import open_bus
from hil.canbus.codec import Codec
from hil.record.canlog import CanLogWriter, read_log
from hil.cli.main import main
from hil.realtime.clock import SimClock
from hil.config import gain_set, load_plant_config
from hil.control import make_controller, nominal_model
from hil.app.replay import Replayer, load_frames, rerun_controller

ROOT = Path(__file__).resolve().parents[3]
DATA = ROOT / "tests" / "data"
GOLDEN = DATA / "golden_smc_smdo_lockstep.log"
GAINS = DATA / "golden_gains.yaml"
PLANT = DATA / "golden_plant.yaml"
FROZEN = ["--gains-file", str(GAINS), "--config", str(PLANT)]

#: timing tolerance on a virtual bus, measured with the receiver's clock (a shared 2-vCPU CI host)
MEDIAN_TOL_S = 0.002


# ------------------------------------------------------------------------------------------------ helpers
def write_candump(path: Path, frames: list[tuple[float, int, bytes]]) -> Path:
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        for ts, can_id, data in frames:
            f.write(f"({ts:.6f}) vcan0 {can_id:03X}#{data.hex().upper()} R\n")
    return path


def timing_log(path: Path, n: int = 160, spacing: float = 0.002) -> Path:
    """n frames over n*spacing seconds: IDs 0x060, 0x100, 0x050 in turn; every 8th slot has two frames."""
    t0 = 1_700_000_000.0
    frames = []
    ids = (0x060, 0x100, 0x050)
    for i in range(n):
        frames.append((t0 + i * spacing, ids[i % 3], bytes([i % 256, 1, 2, 3])))
        if i % 8 == 0:
            frames.append((t0 + i * spacing + 0.000005, 0x210, bytes([i % 256])))
    return write_candump(path, frames)


class Receiver:
    """Collects frames on a bus with the receiver's own clock (time.monotonic at recv) in a thread."""

    def __init__(self, spec: str, expect: int, timeout_s: float = 30.0) -> None:
        self.bus = open_bus(spec)
        self.expect = expect
        self.got: list[tuple[float, can.Message]] = []
        self._deadline = time.monotonic() + timeout_s
        self._quiet_until: float | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while len(self.got) < self.expect and time.monotonic() < self._deadline:
            msg = self.bus.recv(0.05)
            if msg is not None:
                self.got.append((time.monotonic(), msg))

    def join(self, linger_s: float = 0.2) -> list[tuple[float, can.Message]]:
        self.thread.join(timeout=max(0.0, self._deadline - time.monotonic()) + 1.0)
        time.sleep(linger_s)  # anything beyond `expect` would arrive now
        while (msg := self.bus.recv(0.0)) is not None:
            self.got.append((time.monotonic(), msg))
        self.bus.shutdown()
        return self.got


@pytest.fixture
def fast_gil_switch():
    """The replayer spins (holding the GIL) for the last 0.3 ms before a deadline; hand the GIL to the
    receiver thread sooner than the default 5 ms so that the receiver's clock measures the bus, not the GIL."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0002)
    yield
    sys.setswitchinterval(old)


def vchan() -> str:
    return f"virtual:replay-{uuid.uuid4().hex[:8]}"


def frozen_controller(name: str = "smc-smdo", gains_file: Path = GAINS):
    cfg = load_plant_config(PLANT)
    _, gains = gain_set(None, gains_file)
    return make_controller(name, gains, nominal_model(cfg))


# ================================================================================================ timed replay
def _replay_and_receive(frames, speed):
    """Replay ``frames`` on a fresh virtual bus; returns (stats, deadlines, receive times on the receiver's clock)."""
    chan = vchan()
    rx = Receiver(chan, expect=len(frames))
    dues: list[float] = []
    bus = open_bus(chan)
    st = Replayer(frames, bus, speed=speed, on_sent=lambda i, m, due, t: dues.append(due)).run()
    bus.shutdown()
    got = rx.join(linger_s=0.05)
    # every frame, in file order, unchanged
    assert [(m.arbitration_id, bytes(m.data)) for _, m in got] == \
           [(m.arbitration_id, bytes(m.data)) for m in frames]
    assert st.frames_sent == len(frames) and st.passes == 1
    return st, dues, [t for t, _ in got]


@pytest.mark.parametrize("speed", [1.0, 2.0])
def test_replay_timing_on_virtual_bus(tmp_path, fast_gil_switch, speed):
    """Receive times against the log's timeline divided by the speed.

    A shared CI host stalls the replayer now and then; such a frame is sent late, counted, and the schedule
    slips by its lateness (no burst). So: the spacing between consecutive arrivals must match the log's
    (median), each frame must arrive close to its deadline (median; the receiver's clock is
    time.monotonic, the replayer's too), and the deadlines themselves must be the log's timeline / speed
    shifted only by the slips the replayer counted.
    """
    frames = load_frames(timing_log(tmp_path / "t.log"))
    st, dues, t_rx = _replay_and_receive(frames, speed)
    rel = [(m.timestamp - frames[0].timestamp) / speed for m in frames]
    step_err = [abs((t_rx[i] - t_rx[i - 1]) - (rel[i] - rel[i - 1])) for i in range(1, len(frames))]
    assert statistics.median(step_err) < MEDIAN_TOL_S, f"median spacing error {statistics.median(step_err) * 1e3:.2f} ms"
    arrival = [t - d for t, d in zip(t_rx, dues)]
    assert statistics.median(arrival) < MEDIAN_TOL_S, f"median arrival after deadline {statistics.median(arrival) * 1e3:.2f} ms"
    assert min(arrival) > 0  # never before its deadline
    slip_before = [(dues[i] - dues[0]) - rel[i] for i in range(len(frames))]
    assert all(b >= a - 1e-9 for a, b in zip(slip_before, slip_before[1:]))  # only ever slips later
    assert slip_before[-1] <= st.slip_s + 1e-9  # by the lateness it counted, nothing else
    assert slip_before[-1] >= st.slip_s - (st.error_us.max / 1e6) * 2 - 1e-9


def test_speed_two_halves_the_span(tmp_path, fast_gil_switch):
    """--speed 2 against --speed 1 on the same log, measured by the receiver: the arrival times against the
    log's timestamps have slope 1/speed (Theil-Sen, robust to the odd late frame) once the counted slips
    are taken out."""
    from scipy.stats import theilslopes

    frames = load_frames(timing_log(tmp_path / "t.log", n=100, spacing=0.003))
    ts = [m.timestamp - frames[0].timestamp for m in frames]
    slopes = {}
    for speed in (1.0, 2.0):
        st, dues, t_rx = _replay_and_receive(frames, speed)
        slip_before = [(dues[i] - dues[0]) - ts[i] / speed for i in range(len(frames))]
        y = [t - s for t, s in zip(t_rx, slip_before)]
        slopes[speed] = theilslopes(y, ts)[0]
    assert slopes[1.0] == pytest.approx(1.0, rel=0.01)
    assert slopes[2.0] == pytest.approx(0.5, rel=0.01)


def test_cli_replay_prints_timing(tmp_path, capsys, fast_gil_switch):
    log = timing_log(tmp_path / "t.log", n=50)
    frames = load_frames(log)
    chan = vchan()
    rx = Receiver(chan, expect=len(frames))
    assert main(["replay", str(log), "--bus", chan]) == 0
    assert len(rx.join()) == len(frames)
    out = capsys.readouterr().out
    assert f"{len(frames)} frames sent in 1 pass" in out
    assert "timing error p50/p99/max" in out and "late by more than a cycle" in out


def test_only_ids_filter(tmp_path, fast_gil_switch, capsys):
    log = timing_log(tmp_path / "t.log", n=60)
    frames = load_frames(log)
    want = [m for m in frames if m.arbitration_id in (0x060, 0x100)]
    chan = vchan()
    rx = Receiver(chan, expect=len(want))
    assert main(["replay", str(log), "--bus", chan, "--only", "0x60,0x100"]) == 0
    got = rx.join()
    assert [(m.arbitration_id, bytes(m.data)) for _, m in got] == [(m.arbitration_id, bytes(m.data)) for m in want]
    # message names work too, and decimal IDs
    chan = vchan()
    rx = Receiver(chan, expect=len(want))
    assert main(["replay", str(log), "--bus", chan, "--only", "INV_Feedback,256"]) == 0
    assert [m.arbitration_id for _, m in rx.join()] == [m.arbitration_id for m in want]


def test_sender_filter_plant_side_of_golden(fast_gil_switch, capsys):
    codec = Codec()
    plant_side = codec.tx_ids("PLANT", "VCU")
    frames = load_frames(GOLDEN)
    want = [m for m in frames if m.arbitration_id in plant_side]
    assert 0 < len(want) < len(frames)
    chan = vchan()
    rx = Receiver(chan, expect=len(want))
    assert main(["replay", str(GOLDEN), "--bus", chan, "--sender", "PLANT,VCU", "--speed", "4"]) == 0
    got = rx.join()
    assert [(m.arbitration_id, bytes(m.data)) for _, m in got] == [(m.arbitration_id, bytes(m.data)) for m in want]
    ids = {m.arbitration_id for _, m in got}
    assert ids <= plant_side and {0x060, 0x100} <= ids  # feedback and the VCU's speed request


def test_rt_option_reports_and_releases(capsys):
    """--rt applies the real-time set-up (steps the host refuses are reported, not fatal) and undoes it."""
    before = os.sched_getscheduler(0)
    assert main(["replay", str(GOLDEN), "--bus", vchan(), "--rt", "--speed", "8"]) == 0
    err = capsys.readouterr().err
    assert "rt: " in err and "SCHED_FIFO 40" in err
    assert os.sched_getscheduler(0) == before


def test_sender_plant_alone_notes_the_vcu(capsys):
    assert main(["replay", str(GOLDEN), "--bus", vchan(), "--sender", "PLANT", "--speed", "8"]) == 0
    err = capsys.readouterr().err
    assert "--sender PLANT,VCU" in err


def test_count_repeats_and_loop_stops(tmp_path, fast_gil_switch, capsys):
    log = timing_log(tmp_path / "t.log", n=30, spacing=0.001)
    frames = load_frames(log)
    chan = vchan()
    rx = Receiver(chan, expect=3 * len(frames))
    assert main(["replay", str(log), "--bus", chan, "--count", "3", "--speed", "2"]) == 0
    assert len(rx.join()) == 3 * len(frames)
    assert "in 3 passes" in capsys.readouterr().out
    # forever (passes=None) until told to stop
    bus = open_bus(vchan())
    t_end = time.monotonic() + 0.3
    st = Replayer(frames, bus, speed=4, passes=None, should_stop=lambda: time.monotonic() > t_end).run()
    bus.shutdown()
    assert st.passes >= 2 and st.stopped_by == "request"
    assert st.frames_sent >= 2 * len(frames)


def test_loop_until_sigint_prints_summary(tmp_path):
    """`--loop` runs until SIGINT, then prints what it sent and exits 0 (a separate process: signals)."""
    log = timing_log(tmp_path / "t.log", n=30, spacing=0.002)
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "replay", str(log), "--bus", "virtual:x",
                             "--loop"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        started = False
        while time.monotonic() < deadline and proc.poll() is None:
            line = proc.stderr.readline()
            if "until SIGINT" in line:
                started = True
                break
        assert started, "replay did not start"
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert proc.returncode == 0, err
    assert "stopped by SIGINT" in out and "passes" in out


class _FakeBus:
    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.sent: list[tuple[float, int]] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((self.clock.now(), msg.arbitration_id))

    def recv(self, timeout: float | None = None) -> None:
        return None


def test_no_burst_after_a_stall_frames_counted_late():
    """A 20 ms stall before frame 10: it goes out 20 ms late and is counted; the rest keep their spacing."""
    frames = [can.Message(timestamp=100.0 + i * 0.001, arbitration_id=0x60, data=b"\x00", check=False)
              for i in range(30)]
    clock = SimClock(0.0)
    bus = _FakeBus(clock)

    def on_sent(i, msg, due, t):
        if i == 9:
            clock.oversleep(0.020)

    st = Replayer(frames, bus, clock=clock, lead_s=0.0, on_sent=on_sent).run()
    times = [t for t, _ in bus.sent]
    assert len(times) == 30 and st.frames_sent == 30
    assert st.late == 1 and st.slip_s == pytest.approx(0.020)
    assert times[10] - times[9] == pytest.approx(0.021)
    gaps = [b - a for a, b in zip(times[10:], times[11:])]
    assert gaps == pytest.approx([0.001] * 19)  # no burst: the logged spacing after the stall
    assert st.error_us.max == pytest.approx(20_000.0)
    # a lateness within one cycle is neither counted nor re-anchored
    clock2 = SimClock(0.0)
    bus2 = _FakeBus(clock2)
    st2 = Replayer(frames, bus2, clock=clock2, lead_s=0.0,
                   on_sent=lambda i, *_: clock2.oversleep(0.0005) if i == 5 else None).run()
    assert st2.late == 0 and st2.slip_s == 0.0
    assert [t for t, _ in bus2.sent][7] == pytest.approx(0.007)


def test_out_of_order_timestamps_go_with_their_predecessor():
    ts = [0.0, 0.001, 0.0005, 0.002]
    frames = [can.Message(timestamp=10 + t, arbitration_id=0x60 + i, data=b"", check=False) for i, t in enumerate(ts)]
    clock = SimClock(0.0)
    bus = _FakeBus(clock)
    st = Replayer(frames, bus, clock=clock, lead_s=0.0).run()
    assert [t for t, _ in bus.sent] == pytest.approx([0.0, 0.001, 0.001, 0.002])
    assert st.out_of_order == 1 and st.late == 0


# ------------------------------------------------------------------------------------------------ bad input
def _bad_log(tmp_path: Path) -> Path:
    p = tmp_path / "bad.log"
    p.write_text("(1700000000.000000) vcan0 060#0011 R\n"
                 "(1700000000.001000) vcan0 100#22 R\n"
                 "(1700000000.002000) vcan0 06Z#00 R\n"
                 "(1700000000.003000) vcan0 060#33 R\n")
    return p


@pytest.mark.parametrize("mode", [["--bus", "virtual:bad"], ["--rerun-controller", "smc-smdo"]])
def test_bad_log_line_is_one_line_exit_2(tmp_path, capsys, mode):
    p = _bad_log(tmp_path)
    chan = mode[1] if mode[0] == "--bus" else None
    rx = Receiver(chan, expect=1, timeout_s=0.5) if chan else None
    assert main(["replay", str(p), *mode]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"{p}:3:" in err and "malformed candump line" in err
    if rx is not None:
        assert rx.join(linger_s=0.0) == []  # the log is checked before anything is sent


def test_truncated_and_missing_and_empty_logs(tmp_path, capsys):
    cut = tmp_path / "cut.log"
    cut.write_text("(1700000000.000000) vcan0 060#0011 R\n(1700000000.001000) vcan0 10")
    missing = tmp_path / "nope.log"
    empty = tmp_path / "empty.log"
    empty.write_text("")
    for path, needle in ((cut, f"{cut}:2: truncated"), (missing, "no such CAN log"),
                         (empty, "no CAN frames")):
        assert main(["replay", str(path), "--bus", "virtual:x"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err


def test_usage_errors_exit_2(tmp_path, capsys):
    log = timing_log(tmp_path / "t.log", n=5)
    fb_only = write_candump(tmp_path / "fb.log", [(1.0, 0x060, bytes(8))])
    cases = [
        (["replay", str(log)], "one of the arguments --bus --rerun-controller is required"),
        (["replay", str(log), "--bus", "virtual:x", "--speed", "0"], "argument --speed: '0': must be > 0"),
        (["replay", str(log), "--bus", "virtual:x", "--only", "0x60", "--sender", "PLANT"], "not allowed with"),
        (["replay", str(log), "--bus", "virtual:x", "--only", "bogus"], "neither a CAN ID"),
        (["replay", str(log), "--bus", "virtual:x", "--sender", "ECU"], "no node 'ECU'"),
        (["replay", str(log), "--bus", "virtual:x", "--only", "0x123"], "no frame matches"),
        (["replay", str(log), "--rerun-controller", "smc-smdo", "--speed", "2"], "only for a timed replay"),
        (["replay", str(log), "--bus", "virtual:x", "--gains", "fair"], "only with --rerun-controller"),
        (["replay", str(log), "--rerun-controller", "nope"], "unknown controller 'nope'"),
        (["replay", str(fb_only), "--rerun-controller", "pi"], "no MCU_CurrentCmd frames"),
    ]
    for argv, needle in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        last = err.splitlines()[-1]
        assert needle in last and last.startswith("hil"), (argv, err)
        if not err.startswith("usage:"):  # argparse prints its usage first; our errors are one line
            assert len(err.splitlines()) == 1, err


# ================================================================================================ controller re-run
def test_golden_rerun_smc_smdo_matches(capsys):
    assert main(["replay", str(GOLDEN), "--rerun-controller", "smc-smdo", *FROZEN]) == 0
    out = capsys.readouterr().out
    assert "500 commands match (500 answers to 500 feedback frames)" in out
    assert "divergence" not in out


def test_golden_is_the_whole_file_and_lockstep():
    frames = load_frames(GOLDEN)
    res = rerun_controller(GOLDEN, frozen_controller(), frames=frames)
    cmd = sum(1 for m in frames if m.arbitration_id == 0x050)
    assert res.ok and res.compared == cmd == res.logged_commands == res.feedback_frames == 500
    assert res.fault_commands == res.trailing_unanswered == res.feedback_rejected == 0
    assert not res.feedback_unseen and not res.answers_lost


def test_golden_rerun_pi_diverges_and_names_it(capsys):
    assert main(["replay", str(GOLDEN), "--rerun-controller", "pi", *FROZEN]) == 1
    out = capsys.readouterr().out
    lines = out.strip().splitlines()
    assert "commands differ" in lines[0]
    first = lines[1]
    assert "first divergence at t_sim" in first and "frame index" in first and "command #" in first
    assert "CurrentCmd_IqRef: logged" in first and ", new " in first
    # the named frame is indeed a logged command, and the values shown are its and the re-run's
    idx = int(first.split("frame index ")[1].split(",")[0])
    frames = load_frames(GOLDEN)
    assert frames[idx].arbitration_id == 0x050
    logged = float(first.split("logged ")[1].split(",")[0])
    assert Codec().decode(frames[idx]).values["CurrentCmd_IqRef"] == logged


def test_golden_rerun_with_one_gain_changed_diverges(tmp_path, capsys):
    data = yaml.safe_load(GAINS.read_text())
    default = data["default"]
    data["sets"][default]["smc-smdo"]["k1"] *= 1.02
    changed = tmp_path / "gains.yaml"
    changed.write_text(yaml.safe_dump(data))
    assert main(["replay", str(GOLDEN), "--rerun-controller", "smc-smdo", "--gains-file", str(changed),
                 "--config", str(PLANT)]) == 1
    out = capsys.readouterr().out
    assert "commands differ" in out and "first divergence" in out


def test_rerun_json(capsys):
    assert main(["replay", str(GOLDEN), "--rerun-controller", "smc-smdo", *FROZEN, "--json"]) == 0
    import json

    d = json.loads(capsys.readouterr().out)
    assert d["ok"] is True and d["matched"] == 500 and d["first_divergence"] is None


# ----------------------------------------------------------- logs from the real controller node, faults, losses
def live_log(path: Path, *, fault_before: frozenset[int] = frozenset(), drop_fb: frozenset[int] = frozenset(),
             drop_answer: frozenset[int] = frozenset(), drop_fault_cmds: bool = False,
             not_sent: frozenset[int] = frozenset()) -> Path:
    """A plant-side log made by feeding the golden's plant frames through the controller node hil-ctrl runs
    (CtrlNode.on_frame and a tick after each frame, at the log's times) and its feedback timeout (a tick 1 s
    after the last frame: FAULT, a zero command and the status frames saying so); the log holds what the
    controller sends.

    fault_before: feedback numbers (0-based) before which the controller times out (FAULT command sent);
    drop_fb: feedback frames the plant logs but the controller never receives;
    drop_answer: feedback numbers whose answer never reaches the plant (not logged);
    not_sent: feedback frames that never exist (the plant skipped the slot: its counter jumps).
    """
    from hil.node.ctrl import CtrlNode

    codec = Codec()
    node = CtrlNode(frozen_controller(), codec, answer_slack_s=0.5e-3)  # hil-ctrl's real-time slack
    out: list[can.Message] = []
    offset = 0.0  # each timeout moves the controller's clock on by 1 s

    def collect(frames: list[can.Message], t: float, drop_answer_now: bool = False) -> None:
        for msg in frames:
            msg.timestamp = t
            if msg.arbitration_id == 0x050:
                enable = codec.decode(msg).values["CurrentCmd_Enable"]
                if (enable == 1 and drop_answer_now) or (enable == 0 and drop_fault_cmds):
                    continue
            out.append(msg)

    plant_side = codec.tx_ids("PLANT", "VCU")
    n_fb = 0
    for m in load_frames(GOLDEN):
        if m.arbitration_id not in plant_side:
            continue
        if m.arbitration_id == 0x060 and n_fb in not_sent:
            n_fb += 1
            continue
        out.append(m)
        i = None
        if m.arbitration_id == 0x060:
            i, n_fb = n_fb, n_fb + 1
            if i in fault_before:
                offset += 1.0
                collect(node.tick(m.timestamp + offset - 1e-3), m.timestamp)
            if i in drop_fb:
                continue
        t = m.timestamp + offset
        collect(node.on_frame(m, t), m.timestamp, drop_answer_now=i in drop_answer)
        if node.newest is not None:  # as hil-ctrl does after every frame (its start-up commands not logged)
            collect(node.tick(t), m.timestamp)
    with CanLogWriter(path) as w:
        for m in out:
            w.write(m)
    return path


def _answers(path: Path) -> list[bytes]:
    codec = Codec()
    return [bytes(m.data) for m in read_log(path)
            if m.arbitration_id == 0x050 and codec.decode(m).values["CurrentCmd_Enable"] == 1]


def test_live_handler_log_matches_like_the_golden(tmp_path):
    p = live_log(tmp_path / "live.log")
    assert _answers(p) == _answers(GOLDEN)  # the handler is the same code as in the golden run
    res = rerun_controller(p, frozen_controller())
    assert res.ok and res.matched == 500


def test_fault_and_reset_are_reproduced(tmp_path):
    plain = live_log(tmp_path / "plain.log")
    faulty = live_log(tmp_path / "fault.log", fault_before=frozenset({200, 350}))
    # the FAULT resets the controller: the live commands after it differ from the uninterrupted run ...
    assert _answers(faulty)[:200] == _answers(plain)[:200]
    assert _answers(faulty)[200:] != _answers(plain)[200:]
    # ... and the re-run reproduces them, FAULT commands included
    res = rerun_controller(faulty, frozen_controller())
    assert res.ok, res.first and res.first.text()
    assert res.fault_episodes == 2 and res.fault_commands == 2 and res.answers == 500
    assert "2 FAULT commands in 2 feedback outage(s)" in res.summary()
    # a FAULT command lost on its way to the plant leaves a counter gap: still reproduced, and reported
    gap = live_log(tmp_path / "gap.log", fault_before=frozenset({200}), drop_fault_cmds=True)
    res = rerun_controller(gap, frozen_controller())
    assert res.ok and res.fault_commands_lost == 1 and res.fault_commands == 0
    assert "FAULT command(s) missing from the log" in res.summary()


def test_lost_feedback_is_skipped_and_reported(tmp_path):
    p = live_log(tmp_path / "lostfb.log", drop_fb=frozenset({300}))
    res = rerun_controller(p, frozen_controller())
    assert res.ok, res.first and res.first.text()
    # frame 300 never reached the controller; 301 then moved the counter by 2, within MaxDeltaCounter
    # (3): valid, newest data, answered
    assert len(res.feedback_unseen) == 1 and res.feedback_rejected == 0 and res.answers == 499
    assert "never reached the controller" in res.summary()
    # fed to the re-run anyway, frame 300 would have changed every later command: the skip matters
    frames = load_frames(p)
    assert frames[res.feedback_unseen[0]].arbitration_id == 0x060


def test_lost_answer_is_computed_and_reported(tmp_path):
    p = live_log(tmp_path / "lostans.log", drop_answer=frozenset({400}))
    res = rerun_controller(p, frozen_controller())
    assert res.ok, res.first and res.first.text()
    assert len(res.answers_lost) == 1 and res.answers == 499 and res.matched == 499
    assert "answer(s) missing from the log" in res.summary()


def test_rejected_feedback_does_not_take_a_later_answer_with_the_same_counter(tmp_path):
    """Skipped plant slots make the counter jump: hil-ctrl rejects a frame after a jump of more than
    MaxDeltaCounter (3) as WRONG_SEQUENCE. Here frames at offsets 4, 9, 14, 19 are rejected and 20 is
    answered; 20's counter equals 4's (mod 16), and no answer lies between them. The answer belongs to 20,
    not to the rejected 4."""
    base = 100
    kept = [0, 4, 9, 14, 19, 20]
    not_sent = frozenset(base + i for i in range(20) if i not in kept)
    p = live_log(tmp_path / "skips.log", not_sent=not_sent)
    codec = Codec()
    fbs = [m for m in load_frames(p) if m.arbitration_id == 0x060]
    assert codec.decode(fbs[base + kept.index(4)]).counter == codec.decode(fbs[base + kept.index(20)]).counter
    res = rerun_controller(p, frozen_controller())
    assert res.ok, res.first and res.first.text()
    assert res.feedback_rejected == 4 and res.answers == 500 - len(not_sent) - 4
    assert not res.feedback_unseen and not res.answers_lost


def test_changed_logged_command_is_the_first_divergence(tmp_path):
    frames = load_frames(GOLDEN)
    codec = Codec()
    cmds = [i for i, m in enumerate(frames) if m.arbitration_id == 0x050]
    target = cmds[123]
    d = codec.decode(frames[target])
    enc = codec.encoder("MCU_CurrentCmd")
    forged = enc.encode({**d.values, "CurrentCmd_IqRef": d.values["CurrentCmd_IqRef"] + 0.5}, counter=d.counter)
    p = tmp_path / "forged.log"
    with CanLogWriter(p) as w:
        for i, m in enumerate(frames):
            if i == target:
                forged.timestamp = m.timestamp
                w.write(forged)
            else:
                w.write(m)
    res = rerun_controller(p, frozen_controller())
    assert not res.ok and res.mismatches == 1
    assert res.first.index == target and res.first.command == 123 and res.first.signal == "CurrentCmd_IqRef"
    assert res.first.logged == pytest.approx(res.first.new + 0.5)


# ================================================================================================ hil view
def test_view_without_display_prints_how(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "run.rrd").write_bytes(b"RRF2")
    for target in (run_dir, run_dir / "run.rrd"):
        assert main(["view", str(target)]) == 0
        out = capsys.readouterr().out
        assert "no display" in out and f"rerun {run_dir / 'run.rrd'}" in out


def test_view_missing_is_one_line_exit_2(tmp_path, capsys):
    for target in (tmp_path, tmp_path / "nothing.rrd"):
        assert main(["view", str(target)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "no such recording" in err
