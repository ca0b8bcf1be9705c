"""The daemons' shared bookkeeping: peak holding for the decimated timing trace, bus accounting, events."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import can

import pytest

from hil.canbus.busload import BusProfile
from hil.daemon.base import DaemonBase, DaemonSettings
from hil.daemon.common import EventLog, PeakHold, Say, TxCounter


def test_peak_hold_carries_the_block_maximum_into_every_kept_row() -> None:
    hold = PeakHold(2, every=10)
    logged = [hold.update((float(i % 7), float(-i))) for i in range(30)]
    # rows 0, 10, 20 are the ones a 1-in-10 recorder keeps: each holds the peak since the previous kept row
    assert logged[0] == [0.0, 0.0]
    assert logged[10] == [6.0, 0.0]  # max of i % 7 over rows 1..10
    assert logged[20] == [6.0, 0.0]
    assert logged[3] == [3.0, 0.0]


def test_tx_counter_bus_load() -> None:
    tx = TxCounter(BusProfile(500_000))
    for _ in range(1000):
        tx.count(can.Message(arbitration_id=0x60, data=bytes(8), is_extended_id=False))
    stats = tx.stats(1.0)
    # 135 bits (8 bytes, worst-case stuffing) at 2 us each
    assert stats["tx_frames"] == 1000 and stats["tx_bus_time_s"] == pytest.approx(1000 * 135 / 500e3)
    assert stats["bus_load_pct"] == pytest.approx(27.0)
    assert TxCounter(BusProfile(500_000)).stats(0.0)["bus_load_pct"] is None


def test_tx_counter_counts_fd_frames_in_both_phases() -> None:
    tx = TxCounter(BusProfile(500_000, 5_000_000))
    for brs in (True, False):
        tx.count(can.Message(arbitration_id=0x60, data=bytes(8), is_extended_id=False, is_fd=True,
                             bitrate_switch=brs))
    # 33 bits at 500 kbit/s + 114 at 5 Mbit/s with the switch; all 147 at 500 kbit/s without it
    assert tx.stats(1.0)["tx_bus_time_s"] == pytest.approx(33 / 500e3 + 114 / 5e6 + 147 / 500e3)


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


class _Daemon(DaemonBase):
    """A daemon with no bus and no outputs: only run()'s handling of the stop signals is exercised."""

    def __init__(self, body) -> None:
        super().__init__(DaemonSettings(bus="virtual"), Say("x", quiet=True))
        self.body = body
        self.during: list[object] = []
        self.finished: list[str] = []

    def _start(self) -> None:
        self.during.append(signal.getsignal(signal.SIGINT))

    def _body(self) -> None:
        self.body()

    def _finish(self, result: str) -> None:
        self.during.append(signal.getsignal(signal.SIGINT))
        self.finished.append(result)


@pytest.mark.parametrize("stop", [None, signal.SIGINT, signal.SIGTERM])
def test_a_daemon_run_in_process_leaves_the_stop_signals_as_it_found_them(stop) -> None:
    mine = lambda _signum, _frame: None  # noqa: E731  (a handler of the hosting process)
    before = {sig: signal.signal(sig, h) for sig, h in ((signal.SIGINT, signal.default_int_handler),
                                                       (signal.SIGTERM, mine))}
    try:
        daemon = _Daemon(lambda: stop is not None and os.kill(os.getpid(), stop))
        assert daemon.run() == 0
        assert daemon.finished == ["completed" if stop is None else f"stopped by {signal.Signals(stop).name}"]
        # the daemon's own handler while it ran, its outputs written with further stops ignored
        assert daemon.during[0] not in (signal.default_int_handler, signal.SIG_IGN)
        assert daemon.during[1] == signal.SIG_IGN
        # and afterwards the host's handlers again: SIGINT interrupts, SIGTERM reaches the host's handler
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        assert signal.getsignal(signal.SIGTERM) is mine
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)  # the handler runs at the next bytecode boundary; bounded in case it never does
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def test_a_child_started_after_an_in_process_daemon_does_not_inherit_an_ignored_sigint() -> None:
    # an ignored disposition survives exec (a handler does not): the leak the Rerun proxy test once met
    assert _Daemon(lambda: None).run() == 0
    child = subprocess.run([sys.executable, "-c", "import signal; print(signal.getsignal(signal.SIGINT))"],
                           capture_output=True, text=True, timeout=60)
    assert "default_int_handler" in child.stdout, child.stdout
