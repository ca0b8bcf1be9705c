"""Which plant cycle a feedback belongs to (:class:`hil.node.ctrl.CycleTracker`), with injected arrival times.

The plant's cycle k goes out at origin + k ms or later. Fb_Counter counts frames; Fb_SlotsSkipped says how
many slots the plant passed over before this frame. Each case states the plant's true k and checks the
tracker finds it from what a receiver sees (counter, slots skipped, arrival time) alone.
"""

from __future__ import annotations

import pytest

from hil.node.ctrl import CycleTracker
from hil.node.tx import SLOTS_SKIPPED_MAX

CYCLE = 1e-3
ORIGIN = 5.0  # node time of the plant's cycle 0
LATENCY = 0.2e-3  # a normal frame's lateness


def feed(tracker, frames):
    """frames: (true k, frame count, slots skipped, lateness s); returns the tracker's k for each."""
    return [tracker.on_feedback(n % 16, ORIGIN + k * CYCLE + late, slots_skipped=min(skip, SLOTS_SKIPPED_MAX))
            for k, n, skip, late in frames]


def steady(k0, n0, count):
    return [(k0 + i, n0 + i, 0, LATENCY) for i in range(count)]


def test_a_frame_sent_a_whole_pause_late_keeps_its_cycle():
    """SIGSTOP between the plant's wake and its send: slot 100's frame goes out 30 ms late, and then the
    plant, woken, skips the 29 slots it slept through (15 or more: the clock decides for that one)."""
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = steady(0, 0, 100) + [(100, 100, 0, 30e-3), (130, 101, 29, LATENCY)] + steady(131, 102, 20)
    assert feed(tr, frames) == [k for k, *_ in frames]


@pytest.mark.parametrize("skipped", [1, 5, 14, 15, 16, 40])
def test_skipped_slots_counted_exactly_or_by_the_clock(skipped):
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = steady(0, 0, 50) + [(50 + skipped, 50, skipped, LATENCY)] + steady(51 + skipped, 51, 10)
    assert feed(tr, frames) == [k for k, *_ in frames]


def test_a_late_frame_after_few_skips_is_not_counted_by_its_lateness():
    """5 slots skipped and the frame itself 20 ms late: Fb_SlotsSkipped, not the clock, says which cycle."""
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = steady(0, 0, 30) + [(35, 30, 5, 20e-3)] + steady(36, 31, 5)
    assert feed(tr, frames) == [k for k, *_ in frames]


def test_lost_frames_are_counted_by_the_clock():
    """Frames 40..42 lost on the way (counter jumps by 4), one of them after 3 skipped slots."""
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = steady(0, 0, 40) + [(47, 44, 0, LATENCY)] + steady(48, 45, 5)
    assert feed(tr, frames) == [k for k, *_ in frames]


def test_the_origin_is_the_earliest_arrival_less_k_cycles():
    """The first feedback 1.3 ms late (the plant's first cycle ran long): the origin is not its arrival
    but the earliest t - k * cycle seen on a frame whose k was certain, so it never runs backwards."""
    tr = CycleTracker(CYCLE, use_clock=True)
    feed(tr, [(0, 0, 0, 1.3e-3)])
    assert tr.origin == pytest.approx(ORIGIN + 1.3e-3)
    origins = []
    for k, n, skip, late in steady(1, 1, 20):
        feed(tr, [(k, n, skip, late)])
        origins.append(tr.origin)
    assert origins[-1] == pytest.approx(ORIGIN + LATENCY)
    assert all(b <= a for a, b in zip(origins, origins[1:]))
    # a frame 30 ms late (k certain from its counter) does not move the origin
    feed(tr, [(21, 21, 0, 30e-3)])
    assert tr.origin == pytest.approx(ORIGIN + LATENCY)


def test_a_repeated_counter_does_not_move_k_and_the_clock_counts_after_it():
    tr = CycleTracker(CYCLE, use_clock=True)
    ks = feed(tr, steady(0, 0, 10))
    assert tr.on_feedback(9, ORIGIN + 10 * CYCLE + LATENCY) == 9  # counter 9 again: stale
    assert tr.on_feedback(9, ORIGIN + 11 * CYCLE + LATENCY) == 9
    assert tr.on_feedback(12, ORIGIN + 12 * CYCLE + LATENCY) == 12  # counter moved on: the clock counts
    assert ks == list(range(10))


def test_the_first_frame_after_skipped_slots_is_counted_from_the_plant_s_cycle_0():
    """The plant's start-up ran long and it skipped slots 0 and 1: its first frame is cycle 2."""
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = [(2, 0, 2, LATENCY)] + steady(3, 1, 10)
    assert feed(tr, frames) == [k for k, *_ in frames]
    assert tr.origin == pytest.approx(ORIGIN + LATENCY)
