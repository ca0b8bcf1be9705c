"""Every frame captured from the bus (a run's ``bus.log``, candump format) is a valid frame of the DBC.

Checked independently of hil's codec: cantools decodes each frame against the DBC (loaded strictly), every
signal lies in its DBC range, and the E2E protection is recomputed here from its definition (CRC-8 SAE J1850:
poly 0x1D, init 0xFF, xor-out 0xFF, not reflected, over the data ID low byte, high byte, then every payload
byte except the CRC byte). In lock-step every message's alive counter advances by exactly 1 mod 16 from
frame to frame. In real time the frames of every cyclic message arrive at the DBC's ``GenMsgCycleTime``.
"""

from __future__ import annotations

import statistics
from collections import defaultdict

import pytest

from hil.record.canlog import read_log
from tests.reference import crc8_sae_j1850, e2e_crc

pytestmark = [pytest.mark.bus, pytest.mark.timeout(90)]

PERIOD_TOL = 0.02  # median inter-arrival within 2 % of GenMsgCycleTime




def test_own_crc_matches_the_standard_check_values():
    # catalogue check value, and the AUTOSAR CRC library's SAE J1850 test vectors
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert crc8_sae_j1850(bytes.fromhex("00000000")) == 0x59
    assert crc8_sae_j1850(bytes.fromhex("F20183")) == 0x37
    assert crc8_sae_j1850(bytes.fromhex("0FAA0055")) == 0x79
    assert crc8_sae_j1850(bytes.fromhex("00FF5511")) == 0xB8
    assert crc8_sae_j1850(bytes.fromhex("332255AABBCCDDEEFF")) == 0xCB
    assert crc8_sae_j1850(bytes.fromhex("926B55")) == 0x8C
    assert crc8_sae_j1850(bytes.fromhex("FFFFFFFF")) == 0x74


def _e2e_layout(msg):
    """(counter signal, CRC byte index) of a DBC message, from its <P>_Counter and <P>_CRC signals."""
    counter = [s for s in msg.signals if s.name.endswith("_Counter")]
    crc = [s for s in msg.signals if s.name.endswith("_CRC")]
    assert len(counter) == 1 and len(crc) == 1, f"{msg.name}: no single counter/CRC signal"
    assert crc[0].length == 8 and crc[0].start % 8 == 0 and crc[0].byte_order == "little_endian"
    return counter[0].name, crc[0].start // 8


def check_frames(log_path, dbc):
    """Decode and check every frame of ``log_path``; returns {message name: [(timestamp, values)]}."""
    frames: dict[str, list[tuple[float, dict]]] = defaultdict(list)
    problems: list[str] = []
    n = 0
    for frame in read_log(log_path):
        n += 1
        where = f"frame {n} ({frame.timestamp:.6f} {frame.arbitration_id:03X}#{bytes(frame.data).hex()})"
        assert not (frame.is_extended_id or frame.is_remote_frame or frame.is_error_frame
                    or frame.is_fd), where
        try:
            msg = dbc.get_message_by_frame_id(frame.arbitration_id)
        except KeyError:
            problems.append(f"{where}: ID not in the DBC")
            continue
        data = bytes(frame.data)
        if len(data) != msg.length:
            problems.append(f"{where}: {len(data)} bytes, {msg.name} has {msg.length}")
            continue
        try:
            values = dbc.decode_message(frame.arbitration_id, data, decode_choices=False,
                                        allow_truncated=False)
        except Exception as exc:  # noqa: BLE001 - any decode failure is a finding
            problems.append(f"{where}: cantools cannot decode it as {msg.name}: {exc}")
            continue
        for sig in msg.signals:
            v = values[sig.name]
            tol = abs(sig.scale) * 1e-6
            if (sig.minimum is not None and v < sig.minimum - tol) or \
                    (sig.maximum is not None and v > sig.maximum + tol):
                problems.append(f"{where}: {sig.name} = {v} outside [{sig.minimum}, {sig.maximum}]")
        counter_name, crc_byte = _e2e_layout(msg)
        fid = msg.frame_id
        expect = e2e_crc(fid, data, crc_byte)
        if data[crc_byte] != expect:
            problems.append(f"{where}: {msg.name} CRC {data[crc_byte]:#04x}, expected {expect:#04x}")
        frames[msg.name].append((frame.timestamp, values))
    assert n > 0, f"{log_path}: no frames"
    assert not problems, f"{len(problems)} bad frame(s) of {n} in {log_path}:\n" + "\n".join(problems[:20])
    return frames


def _counter_steps(frames, dbc, name):
    counter_name, _ = _e2e_layout(dbc.get_message_by_name(name))
    c = [int(v[counter_name]) for _, v in frames[name]]
    return [(b - a) % 16 for a, b in zip(c, c[1:])]


def test_lockstep_frames_decode_with_valid_counters_and_crcs(lockstep_run, dbc, scenario):
    run = lockstep_run("smc-smdo")
    frames = check_frames(run.can_log, dbc)
    assert set(frames) == {m.name for m in dbc.messages}, "every DBC message is on the bus"
    n = round(scenario.duration_s * 1000)
    # n answers, then the controlled end: the VCU disables the drive, the controller's stand-by command
    assert len(frames["INV_Feedback"]) == n and len(frames["MCU_CurrentCmd"]) == n + 1
    assert frames["VCU_SpeedRequest"][-1][1]["SpeedReq_Enable"] == 0
    assert frames["MCU_CurrentCmd"][-1][1]["CurrentCmd_Enable"] == 0
    assert frames["MCU_Status"][-1][1]["CtrlSt_State"] == 3  # STANDBY
    bad = {}
    for name in frames:
        steps = _counter_steps(frames, dbc, name)
        wrong = [(i, s) for i, s in enumerate(steps) if s != 1]
        if wrong:
            bad[name] = wrong[:5]
    assert not bad, f"alive counters that do not advance by 1 mod 16 (index, step): {bad}"

    # each command answers the feedback frame before it (lock-step: one command per feedback)
    seq = sorted([(t, "fb", v) for t, v in frames["INV_Feedback"]]
                 + [(t, "cmd", v) for t, v in frames["MCU_CurrentCmd"]], key=lambda x: x[0])
    last_fb = None
    mismatched = 0
    for _, kind, v in seq:
        if kind == "fb":
            last_fb = int(v["Fb_Counter"])
        elif last_fb is None or int(v["CurrentCmd_FbEcho"]) != last_fb:
            mismatched += 1
    assert mismatched == 0, f"{mismatched} commands whose FbEcho is not the preceding feedback's counter"


def test_realtime_frames_decode_with_valid_crcs(realtime_run, dbc):
    """Real time: same checks of every frame. In the plant's log its own frames' alive counters move on by 1
    on every frame, even where it skipped a slot (Fb_SlotsSkipped says so, not the counter); the controller's
    frames as received never repeat a counter (a jump is a frame the transport lost, counted in frames_lost)."""
    run = realtime_run(0)
    frames = check_frames(run.can_log, dbc)
    assert set(frames) == {m.name for m in dbc.messages}, "every DBC message is on the bus"
    steps = {name: _counter_steps(frames, dbc, name) for name in frames}
    own = {m.name for m in dbc.messages if set(m.senders) & {"PLANT", "VCU"}}
    off = {name: sorted(set(s) - {1}) for name, s in steps.items() if name in own and set(s) - {1}}
    assert not off, f"the plant's alive counters stepped by other than +1 (a repeat is 0, a jump 2..15): {off}"
    repeats = {name: s.count(0) for name, s in steps.items() if s.count(0)}
    assert not repeats, f"repeated alive counters (stale frames sent again): {repeats}"


def test_realtime_periods_match_gen_msg_cycle_time(held_realtime_run, dbc):
    run = held_realtime_run()
    stamps: dict[int, list[float]] = defaultdict(list)
    for frame in read_log(run.can_log):
        stamps[frame.arbitration_id].append(frame.timestamp)
    fb_id = dbc.get_message_by_name("INV_Feedback").frame_id
    t_first, t_last = stamps[fb_id][0], stamps[fb_id][-1]  # the scenario: first to last plant cycle
    window = t_last - t_first
    assert window > 1.5, f"the scenario lasted only {window:.3f} s on the log's clock"
    report, off = [], []
    for msg in dbc.messages:
        assert msg.cycle_time, f"{msg.name}: not cyclic in the DBC"
        period = msg.cycle_time / 1000.0
        ts = [t for t in stamps[msg.frame_id] if t_first <= t <= t_last]
        gaps = [b - a for a, b in zip(ts, ts[1:])]
        assert len(gaps) >= 0.5 * window / period, f"{msg.name}: only {len(ts)} frames in {window:.2f} s"
        med = statistics.median(gaps)
        report.append(f"{msg.name} {med * 1e3:.4f}/{msg.cycle_time} ms")
        if abs(med - period) > PERIOD_TOL * period:
            off.append(msg.name)
    print("median inter-arrival / GenMsgCycleTime: " + ", ".join(report))
    assert not off, (f"median inter-arrival off GenMsgCycleTime by more than {PERIOD_TOL:.0%}: {off}; "
                     f"all: {', '.join(report)}")
