#!/usr/bin/env python3
"""Worst-case CAN bus load of a DBC's cyclic messages, classical CAN or CAN FD, bit stuffing included.

Frame lengths and the two bit-rate phases of CAN FD: :mod:`hil.canbus.busload`. The bit rates are the DBC's
(``Baudrate``; with ``BusType "CAN FD"`` also ``BaudrateCANFD``) unless overridden here (what-if figures).
load = sum(frame time_i / period_i). Prints one row per message and the total; exits 1 above --limit
(default 70 % for classical CAN, 30 % for CAN FD), 2 for a DBC that cannot be used.

    .venv/bin/python tools/bus_load.py [--dbc FILE | --fd] [--bitrate BPS] [--data-bitrate BPS] [--limit PCT]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.canbus.busload import classical_frame_bits, fd_frame_bits  # noqa: E402
from hil.canbus.codec import Codec, dbc_path  # noqa: E402
from hil.errors import HilError  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--dbc", type=Path, default=None, help="DBC file (default: dbc/hil_ev.dbc)")
    ap.add_argument("--fd", action=argparse.BooleanOptionalAction, default=None,
                    help="the CAN FD profile, dbc/hil_ev_fd.dbc")
    ap.add_argument("--bitrate", type=int, default=None, help="nominal bit/s (default: the DBC's Baudrate)")
    ap.add_argument("--data-bitrate", type=int, default=None,
                    help="CAN FD data-phase bit/s (default: the DBC's BaudrateCANFD)")
    ap.add_argument("--limit", type=float, default=None,
                    help="maximum worst-case load in %% (default: 70, CAN FD 30)")
    args = ap.parse_args(argv)
    try:
        codec = Codec(dbc_path(args.dbc, args.fd))
        profile = codec.profile
        if args.data_bitrate is not None and not profile.is_fd:
            raise HilError(f"{codec.display}: --data-bitrate needs a CAN FD DBC (BusType \"CAN FD\")")
        profile = dataclasses.replace(profile, nominal_bps=args.bitrate or profile.nominal_bps,
                                      data_bps=args.data_bitrate or profile.data_bps)
    except (HilError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    limit = args.limit if args.limit is not None else (30.0 if profile.is_fd else 70.0)
    print(f"{codec.display}: {profile.name}")
    print(f"{'message':18} {'id':>6} {'bytes':>5} {'cycle':>7} {'bits':>9} {'us':>7} {'load %':>7}")
    total = 0.0
    for name in codec.message_names:
        m = codec.db.get_message_by_name(name)
        if not m.cycle_time:
            print(f"{m.name:18} {m.frame_id:#6x} {m.length:5d} {'-':>7}  (not cyclic, not counted)")
            continue
        brs = codec.encoder(name).info.brs
        if m.is_fd:
            nominal, data = fd_frame_bits(m.length, m.is_extended_frame, brs)
            bits = f"{nominal}+{data}"
        else:
            bits = str(classical_frame_bits(m.length, m.is_extended_frame))
        t = profile.frame_time_s(m.length, is_fd=m.is_fd, brs=brs, extended=m.is_extended_frame)
        load = 100.0 * t / (m.cycle_time / 1000.0)
        total += load
        print(f"{m.name:18} {m.frame_id:#6x} {m.length:5d} {m.cycle_time:5d}ms {bits:>9} {t * 1e6:7.1f} "
              f"{load:7.2f}")
    verdict = "OK" if total < limit else "OVER LIMIT"
    print(f"total worst-case load {total:.2f} % ({profile.name}, worst-case stuffing), limit {limit:g} %: "
          f"{verdict}")
    return 0 if total < limit else 1


if __name__ == "__main__":
    sys.exit(main())
