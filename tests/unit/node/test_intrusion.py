"""hil.node.intrusion: a second transmitter on one ID, from E2E verdicts (the real E2EChecker) and payloads."""

from __future__ import annotations

import pytest

from hil.canbus.e2e import COUNTER_MODULO, MAX_DELTA_COUNTER, E2EChecker
import random

from hil.node.intrusion import DETECTION_WINDOW_CYCLES, HOLD_S, IntrusionMonitor

CYCLE = 1e-3


def feed(frames):
    """(t, counter, data) frames through a real E2EChecker and the monitor; returns (monitor, findings)."""
    checker, mon, found = E2EChecker(0.005, MAX_DELTA_COUNTER), IntrusionMonitor(), []
    for t, counter, data in frames:
        state = checker.check(counter, True, True, t)
        text = mon.on_checked("MCU_CurrentCmd", state, counter, data, t)
        if text:
            found.append((t, text))
    return mon, found


def genuine(n, start=0.0):
    return [(start + k * CYCLE, k % COUNTER_MODULO, bytes([k % 256, 1])) for k in range(n)]


def with_rogue(n, start, lag, step=1, data=b"\xd8\xff"):
    """genuine(n) with a rogue frame ``lag`` s after each genuine one from ``start`` on, counter c+step."""
    frames = []
    for t, c, d in genuine(n):
        frames.append((t, c, d))
        if t >= start:
            frames.append((t + lag, (c + step) % COUNTER_MODULO, data))
    return frames


def test_one_sender_in_sequence_is_never_an_intrusion():
    mon, found = feed(genuine(200))
    assert found == [] and mon.frames == {}


def test_a_spoofer_with_counter_plus_one_after_each_genuine_frame_is_found_at_the_first_conflict():
    # from cycle 50 on, a rogue frame 50 µs after each genuine one, counter c+1, -40 A
    mon, found = feed(with_rogue(100, 0.050, 50e-6))
    assert len(found) == 1, found
    t_found, text = found[0]
    assert t_found == pytest.approx(0.051)  # the next genuine frame repeats the rogue's counter
    assert "MCU_CurrentCmd" in text and "second transmitter" in text and "half a period" in text
    assert mon.active(0.0995) and not mon.active(0.0995 + HOLD_S + CYCLE)
    assert mon.frames["MCU_CurrentCmd"] > 50  # every contested frame after the finding is counted


def test_a_spoofer_running_two_counts_ahead_is_found_too():
    _, found = feed(with_rogue(60, 0.020, 50e-6, step=2, data=b"\x00\x09"))
    assert found and 0.020 < found[0][0] <= 0.020 + 3 * CYCLE


def test_single_sender_faults_are_not_intrusions():
    # frozen counter for 50 ms (payload changing), then the counter goes on from where the sender is
    frozen = [(t, 19 % COUNTER_MODULO if 0.020 <= t < 0.070 else c, d) for t, c, d in genuine(120)]
    # a 10 ms delay window: frames 20..69 arrive 10 ms late, interleaved with the on-time ones after it
    delayed = sorted((t + (0.010 if 0.020 <= t < 0.070 else 0.0), c, d) for t, c, d in genuine(120))
    # skip-counter: +5 per frame for 50 ms; drops of up to three frames
    skipped = [(t, (c + 4 * max(0, k - 20)) % COUNTER_MODULO if 20 <= k < 70 else c, d)
               for k, (t, c, d) in enumerate(genuine(120))]
    dropped = [f for k, f in enumerate(genuine(120)) if k % 5 not in (1, 2)]
    for frames in (frozen, delayed, skipped, dropped):
        _, found = feed(frames)
        assert found == [], found


def test_a_spoofer_answering_late_is_found_at_the_first_conflict_too():
    # the rogue's c+1 comes 0.6 periods after the genuine c: the genuine c+1 comes 0.4 periods after it
    _, found = feed(with_rogue(60, 0.020, 600e-6))
    assert found and found[0][0] == pytest.approx(0.021) and "half a period" in found[0][1]


def test_a_spoofer_at_half_a_period_is_found_within_three_cycles():
    # both gaps half a period: at the edge of the first-conflict rule (float rounding decides); the
    # alternations find it within three cycles anyway
    _, found = feed(with_rogue(60, 0.020, 500e-6))
    assert found and 0.020 < found[0][0] <= 0.020 + 3 * CYCLE


def test_one_sender_catching_up_then_freezing_its_counter_is_not_an_intrusion():
    # two frames back to back (a late controller answering two feedbacks), in sequence, then a frozen counter
    # a period later: the repeated frame's twin was on time
    frames = genuine(40)
    frames[20] = (frames[21][0] - 20e-6, *frames[20][1:])
    frozen = [(t, frames[25][1] if k >= 26 else c, d) for k, (t, c, d) in enumerate(frames)]
    for case in (frames, frozen):
        _, found = feed(case)
        assert found == [], found


def test_an_own_id_from_the_bus_is_an_intrusion_at_once_and_one_event_per_hold_window():
    mon = IntrusionMonitor()
    assert "own ID" in mon.on_own_id("VCU_SpeedRequest", 1.0)
    assert mon.on_own_id("VCU_SpeedRequest", 1.0 + HOLD_S / 2) is None  # same episode: counted, no new event
    assert mon.frames == {"VCU_SpeedRequest": 2}
    assert mon.on_own_id("VCU_SpeedRequest", 1.0 + 3 * HOLD_S) is not None
    assert [f.t for f in mon.findings] == [1.0, 1.0 + 3 * HOLD_S]
    assert mon.stats()["intrusion_frames"] == {"VCU_SpeedRequest": 3}


@pytest.mark.parametrize("seed", range(40))
def test_the_detection_window_is_counted_in_cycles_of_the_victim_message_whatever_the_arrival_times(seed):
    # a receiver that runs late or stalls sees the same frames in the same order at other times: here every
    # arrival gap between half a period (so the first-conflict rule, which looks at times, never fires) and
    # 8 periods (a stall); the rogue's c+1 after each genuine c. (A drained backlog, gaps near 0, is found at
    # the first conflict: test_a_spoofer_with_counter_plus_one_after_each_genuine_frame_is_found_at_the_first...)
    rng = random.Random(seed)
    order = with_rogue(200, 0.080, 50e-6)
    t, frames = 0.0, []
    for _t, c, d in order:
        t += rng.uniform(0.5, 8.0) * CYCLE
        frames.append((t, c, d))
    mon, found = feed(frames)
    assert found, "the rogue was not found"
    hit = mon.findings[0]
    at = next(i for i, (ft, c, d) in enumerate(frames) if ft == found[0][0] and (c, d) == (hit.counter, hit.data))
    first_rogue = next(i for i, (_t, _c, d) in enumerate(frames) if d == b"\xd8\xff")
    genuine_between = sum(1 for _t, _c, d in frames[first_rogue + 1:at + 1] if d != b"\xd8\xff")
    assert genuine_between <= DETECTION_WINDOW_CYCLES, (seed, genuine_between, hit)


@pytest.mark.parametrize("lost", [12, 13, 14, 15])
def test_lost_frames_whose_counter_jump_looks_behind_are_no_alternation(lost):
    # a flood makes the kernel drop frames: a jump of 13..15 counts is, mod 16, 1..3 "behind" the last
    # accepted frame (a conflict), but the next frame goes on from the jump, not from the frame before it
    keep = [k for k in range(200) if not any(s < k <= s + lost for s in range(20, 200, lost + 4))]
    _, found = feed([(k * CYCLE, k % COUNTER_MODULO, bytes([k % 256, 1])) for k in keep])
    assert found == [], found
