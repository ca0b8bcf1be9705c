"""Fault injection decisions (pure) against what a receiver's E2E check must conclude."""

from __future__ import annotations

from hil.canbus.e2e import MAX_DELTA_COUNTER, E2EChecker, E2EState
from hil.config import FaultEvent
from hil.node.faults import SKIP_STEP, TxFaults


def ev(**kw) -> FaultEvent:
    return FaultEvent.model_validate({"t": 1.0, "duration_s": 0.01, **kw})


def test_only_the_nodes_own_events_and_only_inside_the_window() -> None:
    f = TxFaults([ev(kind="drop", node="ctrl"), ev(kind="corrupt-crc", node="plant", message="INV_Feedback")],
                 "plant")
    assert f.action("INV_Feedback", 0.999, 0) is None
    assert f.action("INV_Status", 1.005, 0) is None  # other message
    assert f.action("INV_Feedback", 1.005, 0).corrupt_crc
    assert f.action("INV_Feedback", 1.010, 0) is None  # window is [t, t + duration)


def test_drop_advances_the_counter_and_silence_does_not() -> None:
    drop = TxFaults([ev(kind="drop")], "plant").action("X", 1.0, 3)
    silence = TxFaults([ev(kind="silence")], "plant").action("X", 1.0, 3)
    assert not drop.send and drop.advance_counter
    assert not silence.send and not silence.advance_counter


def test_repeat_counter_holds_one_value_for_the_whole_window() -> None:
    f = TxFaults([ev(kind="repeat-counter")], "plant")
    held = {f.action("X", 1.0 + i * 1e-3, next_counter).counter for i, next_counter in enumerate((5, 5, 7, 8))}
    assert held == {4}
    chk = E2EChecker(1.0, MAX_DELTA_COUNTER)
    assert chk.check(4, True, True, 0.0) is E2EState.OK
    assert all(chk.check(4, True, True, 0.001 * i) is E2EState.REPEATED for i in range(1, 5))


def test_skip_counter_is_out_of_sequence_for_a_receiver_with_max_delta_3() -> None:
    f = TxFaults([ev(kind="skip-counter")], "plant")
    act = f.action("X", 1.0, 0)
    assert act.extra_counter_step + 1 == SKIP_STEP > MAX_DELTA_COUNTER
    chk = E2EChecker(1.0, MAX_DELTA_COUNTER)
    chk.check(0, True, True, 0.0)
    c = 0
    for i in range(1, 5):
        c = (c + SKIP_STEP) % 16
        assert chk.check(c, True, True, i * 1e-3) is E2EState.WRONG_SEQUENCE


def test_drop_probability_is_honoured() -> None:
    f = TxFaults([FaultEvent(t=0.0, duration_s=10.0, kind="drop", value=0.25)], "plant", seed=1)
    actions = [f.action("X", i * 1e-3, 0) for i in range(4000)]
    dropped = sum(1 for a in actions if a is not None and not a.send)
    assert 800 < dropped < 1200


def test_each_fault_is_announced_once_when_it_starts() -> None:
    f = TxFaults([ev(kind="corrupt-crc", message="INV_Feedback"), ev(kind="silence", t=2.0)], "plant")
    assert f.newly_active(0.5) == []
    assert f.newly_active(1.0) == ["fault corrupt-crc on INV_Feedback for 10 ms"]
    assert f.newly_active(1.5) == []
    assert f.newly_active(2.5) == ["fault silence on all frames for 10 ms"]
