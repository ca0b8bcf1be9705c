#!/usr/bin/env python3
"""Per-frame CPU cost of what every cycle does per frame: encode, clamp, decode + E2E check, CAN-log write,
a latency-statistics sample.

    .venv/bin/python tools/bench_codec.py [--number 20000] [--repeat 5] [--fd | --secoc]

``--secoc``: the authenticated profile (dbc/hil_ev_fd_secoc.dbc, a fixed test key): every encode also seals
the frame (freshness value + AES-128 CMAC), every receive first verifies it (``RxTracker.authentic``); the
difference to ``--fd`` is the profile's CPU cost per frame.

Thread CPU time (``time.thread_time``), the minimum of ``--repeat`` runs of ``--number`` calls each, so that
other load on the machine inflates it little. Prints one line per operation (µs per call) and the load.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import timeit
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.canbus.codec import Codec, RxTracker, dbc_path  # noqa: E402
from hil.canbus.e2e import MAX_DELTA_COUNTER  # noqa: E402
from hil.canbus.secoc import SecOC  # noqa: E402
from hil.realtime.stats import LatencyStats  # noqa: E402
from hil.record.canlog import CanLogWriter  # noqa: E402

FEEDBACK = {"Fb_Speed": 2999.123, "Fb_Iq": 12.34, "Fb_Id": -0.5, "Fb_Slot": 0}
COMMAND = {"CurrentCmd_IqRef": 12.3, "CurrentCmd_IdRef": 0.0, "CurrentCmd_Enable": 1, "CurrentCmd_FbEcho": 3}
STATUS = {"InvSt_Vdc": 750.0, "InvSt_State": 1, "InvSt_Faults": 0, "InvSt_Torque": 10.5}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--number", type=int, default=20_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--fd", action=argparse.BooleanOptionalAction, default=None, help="the CAN FD profile")
    ap.add_argument("--secoc", action="store_true", help="the authenticated profile (implies CAN FD)")
    args = ap.parse_args(argv)
    secoc = SecOC(bytes(range(16))) if args.secoc else None
    codec = Codec(dbc_path(None, args.fd, args.secoc), secoc)
    fb, cmd, status = (codec.encoder(n) for n in ("INV_Feedback", "MCU_CurrentCmd", "INV_Status"))
    frame = cmd.encode(COMMAND)
    tracker = RxTracker(codec, ["MCU_CurrentCmd"], max_delta_counter=MAX_DELTA_COUNTER)
    stats = LatencyStats()
    now = [0.0]

    def receive() -> None:
        now[0] += 1e-3
        msg = cmd.encode(COMMAND)
        if tracker.authentic(msg):
            tracker.on_frame(msg, now[0])

    with tempfile.TemporaryDirectory() as tmp:
        log = CanLogWriter(Path(tmp) / "bench.log")
        cases = {
            "encode INV_Feedback": lambda: fb.encode(FEEDBACK),
            "encode INV_Status": lambda: status.encode(STATUS),
            "clamp INV_Feedback": lambda: codec.clamp("INV_Feedback", FEEDBACK),
            "decode MCU_CurrentCmd": lambda: codec.decode(frame),
            "encode + receive": receive,
            "CanLogWriter.write": lambda: log.write(frame),
            "LatencyStats.add": lambda: stats.add(12.5),
        }
        for name, fn in cases.items():
            best = min(timeit.repeat(fn, number=args.number, repeat=args.repeat, timer=time.thread_time))
            print(f"{name:28s} {best / args.number * 1e6:6.2f} us")
        log.close()
    print(f"({codec.display}; thread CPU, min of {args.repeat} x {args.number}; /proc/loadavg "
          f"{Path('/proc/loadavg').read_text().strip()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
