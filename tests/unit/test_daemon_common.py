"""The daemons' shared bookkeeping: peak holding for the decimated timing trace, bus accounting, events."""

from __future__ import annotations

import can

from hil.daemon.common import EventLog, PeakHold, Say, TxCounter, worst_case_frame_bits


def test_peak_hold_carries_the_block_maximum_into_every_kept_row() -> None:
    hold = PeakHold(2, every=10)
    logged = [hold.update((float(i % 7), float(-i))) for i in range(30)]
    # rows 0, 10, 20 are the ones a 1-in-10 recorder keeps: each holds the peak since the previous kept row
    assert logged[0] == [0.0, 0.0]
    assert logged[10] == [6.0, 0.0]  # max of i % 7 over rows 1..10
    assert logged[20] == [6.0, 0.0]
    assert logged[3] == [3.0, 0.0]


def test_tx_counter_bus_load() -> None:
    tx = TxCounter()
    for _ in range(1000):
        tx.count(can.Message(arbitration_id=0x60, data=bytes(8), is_extended_id=False))
    stats = tx.stats(1.0)
    assert stats["tx_frames"] == 1000 and stats["tx_bits"] == 1000 * worst_case_frame_bits(8) == 135_000
    assert stats["bus_load_pct"] == 27.0
    assert TxCounter().stats(0.0)["bus_load_pct"] is None


def test_event_log_keeps_says_and_records() -> None:
    said: list[str] = []
    recorded: list[tuple[float, str]] = []

    class Rec:
        def event(self, t: float, text: str) -> None:
            recorded.append((t, text))

    say = Say("x", quiet=True)
    log = EventLog(say, Rec())
    log(1.25, "SAFE")
    said.extend(say.lines)
    assert log.stats() == [{"t": 1.25, "text": "SAFE"}]
    assert recorded == [(1.25, "SAFE")] and said == ["t=1.250 s: SAFE"]
