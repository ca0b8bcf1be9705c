"""Which plant cycle a feedback belongs to (:class:`hil.node.ctrl.CycleTracker`), with injected arrival times.

The plant's cycle k goes out at origin + k ms or later. Fb_Counter counts frames; Fb_Slot is k mod 16. Each
case states the plant's true k and checks the tracker finds it from what a receiver sees (counter, slot,
arrival time) alone.
"""

from __future__ import annotations

import pytest

from hil.node.ctrl import CycleTracker

CYCLE = 1e-3
ORIGIN = 5.0  # node time of the plant's cycle 0
LATENCY = 0.2e-3  # a normal frame's lateness


def feed(tracker, frames, *, in_sequence=True):
    """frames: (true k, frame count, lateness s); returns the tracker's k for each."""
    return [tracker.on_feedback(n % 16, ORIGIN + k * CYCLE + late, slot=k % 16, in_sequence=in_sequence)
            for k, n, late in frames]


def steady(k0, n0, count):
    return [(k0 + i, n0 + i, LATENCY) for i in range(count)]


def test_a_frame_sent_a_whole_pause_late_keeps_its_cycle():
    """SIGSTOP between the plant's wake and its send: slot 100's frame goes out 30 ms late, and then the
    plant, woken, skips the 29 slots it slept through."""
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = steady(0, 0, 100) + [(100, 100, 30e-3), (130, 101, LATENCY)] + steady(131, 102, 20)
    assert feed(tr, frames) == [k for k, *_ in frames]


@pytest.mark.parametrize("skipped", [1, 5, 14, 15, 16, 17, 31, 32, 40, 200])
def test_skipped_slots_are_counted_from_the_slot_and_the_clock(skipped):
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = steady(0, 0, 50) + [(50 + skipped, 50, LATENCY)] + steady(51 + skipped, 51, 10)
    assert feed(tr, frames) == [k for k, *_ in frames]


@pytest.mark.parametrize("late_ms", [0.9, 1.1, 1.9])
def test_a_frame_sent_late_in_its_slot_after_a_long_stall_keeps_its_cycle(late_ms):
    """The race the frozen-plant grid test caught: after 200 skipped slots the plant sends in the middle of
    the slot its clock is in, and the frame can land in the next slot; the clock alone counted one too many,
    the slot number does not."""
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = steady(0, 0, 50) + [(250, 50, late_ms * 1e-3)] + steady(251, 51, 10)
    assert feed(tr, frames) == [k for k, *_ in frames]


def test_a_late_frame_after_few_skips_is_not_counted_by_its_lateness():
    """5 slots skipped and the frame itself 12 ms late: the slot, not the clock, says which cycle."""
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = steady(0, 0, 30) + [(35, 30, 12e-3)] + steady(36, 31, 5)
    assert feed(tr, frames) == [k for k, *_ in frames]


def test_lost_frames_are_counted_by_the_counter_and_the_slot():
    """Frames 40..43 lost on the way (counter jumps by 5), the last after 3 skipped slots."""
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = steady(0, 0, 40) + [(47, 44, LATENCY)] + steady(48, 45, 5)
    assert feed(tr, frames) == [k for k, *_ in frames]


def test_out_of_sequence_frames_are_placed_by_slot_and_clock():
    """The counter cannot be trusted (E2E: wrong sequence): the slot and the clock still place the frame,
    also 20 and 100 slots on."""
    tr = CycleTracker(CYCLE, use_clock=True)
    feed(tr, steady(0, 0, 40))
    assert feed(tr, [(43, 9, LATENCY), (63, 2, LATENCY), (163, 11, 0.5e-3)], in_sequence=False) == [43, 63, 163]


def test_without_a_clock_the_slot_still_counts_fewer_than_16_skips():
    tr = CycleTracker(CYCLE, use_clock=False)
    frames = steady(0, 0, 20) + [(33, 20, 5e-3)] + steady(34, 21, 3)
    assert feed(tr, frames) == [k for k, *_ in frames]


def test_the_origin_is_the_earliest_arrival_less_k_cycles():
    """The first feedback 1.3 ms late (the plant's first cycle ran long): the origin is not its arrival
    but the earliest t - k * cycle seen on a frame whose k was sure, so it never runs backwards."""
    tr = CycleTracker(CYCLE, use_clock=True)
    feed(tr, [(0, 0, 1.3e-3)])
    assert tr.origin == pytest.approx(ORIGIN + 1.3e-3)
    origins = []
    for frame in steady(1, 1, 20):
        feed(tr, [frame])
        origins.append(tr.origin)
    assert origins[-1] == pytest.approx(ORIGIN + LATENCY)
    assert all(b <= a for a, b in zip(origins, origins[1:]))
    # a frame 30 ms late (k from its counter and slot) does not move the origin
    assert feed(tr, [(21, 21, 30e-3)]) == [21]
    assert tr.origin == pytest.approx(ORIGIN + LATENCY)


def test_a_repeated_counter_does_not_move_k_and_the_next_frame_is_placed_by_its_slot():
    tr = CycleTracker(CYCLE, use_clock=True)
    ks = feed(tr, steady(0, 0, 10))
    assert tr.on_feedback(9, ORIGIN + 10 * CYCLE + LATENCY, slot=9) == 9  # counter 9 again: stale
    assert tr.on_feedback(9, ORIGIN + 11 * CYCLE + LATENCY, slot=9) == 9
    assert tr.on_feedback(12, ORIGIN + 12 * CYCLE + LATENCY, slot=12) == 12
    assert ks == list(range(10))


def test_the_first_frame_after_skipped_slots_is_counted_from_the_plant_s_cycle_0():
    """The plant's first frame names slot 2 (it skipped slots 0 and 1): cycle 2."""
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = [(2, 0, LATENCY)] + steady(3, 1, 10)
    assert feed(tr, frames) == [k for k, *_ in frames]
    assert tr.origin == pytest.approx(ORIGIN + LATENCY)


def test_a_long_skip_right_after_a_late_first_frame_is_counted():
    """Under heavy contention the plant's cycle-0 frame went out 3 ms late and the plant then skipped
    slots 1..34: the origin, taken from the late first frame, is 3 slots late; the slot number still
    places the next frame at 35, not 19."""
    tr = CycleTracker(CYCLE, use_clock=True)
    frames = [(0, 0, 3e-3), (35, 1, LATENCY)] + steady(36, 2, 10)
    assert feed(tr, frames) == [k for k, *_ in frames]
