#!/usr/bin/env python3
"""Write dbc/hil_ev_fd.dbc, the CAN FD profile, from dbc/hil_ev.dbc (the one place the messages are defined).

The FD file is the classical file with: ``BusType "CAN FD"``, ``DBName "hil_ev_fd"``, the data-phase bit rate
``BaudrateCANFD`` (the nominal ``Baudrate`` stays), every message ``VFrameFormat StandardCAN_FD`` with
``CANFD_BRS 1`` (the bit-rate switch), and the bus comment's first sentence. Same IDs, lengths, signals,
cycle times and E2E as the classical file. Edit dbc/hil_ev.dbc, then run this; ``--check`` (used by the
tests) exits 1 if the FD file is not what this would write.

    .venv/bin/python tools/make_fd_dbc.py [--data-bitrate 5000000] [--check]
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLASSICAL = ROOT / "dbc" / "hil_ev.dbc"
FD = ROOT / "dbc" / "hil_ev_fd.dbc"
#: 5 Mbit/s: with 500 kbit/s arbitration the rig's frames need >= ~2.6 Mbit/s for a worst-case load under 30 %
#: (2 Mbit/s gives 31.4 %: the arbitration phase alone is 17 % of the bus); 5 Mbit/s is the data rate that
#: ISO 11898-2:2016 specifies transceiver timing for
DATA_BITRATE = 5_000_000

_VFRAME_CHOICES = ",".join(f'"{c}"' for c in (
    "StandardCAN", "ExtendedCAN", *(["reserved", "J1939PG"] + ["reserved"] * 10), "StandardCAN_FD",
    "ExtendedCAN_FD"))
_STANDARD_CAN_FD = 14  # index of StandardCAN_FD in the VFrameFormat enum (Vector's numbering)
_CLASSICAL_CM = 'CM_ "hil-ev CAN: 500 kbit/s classical CAN, 11-bit IDs,'


def fd_text(classical: str, data_bitrate: int = DATA_BITRATE) -> str:
    """The FD profile's DBC text derived from the classical DBC's text."""
    out: list[str] = []
    seen = set()
    for line in classical.splitlines():
        if line.startswith(_CLASSICAL_CM):
            line = line.replace("500 kbit/s classical CAN,", f"CAN FD, 500 kbit/s arbitration, "
                                f"{data_bitrate / 1e6:g} Mbit/s data phase (bit-rate switch),")
            seen.add("cm")
        elif line == 'BA_ "BusType" "CAN";':
            line = 'BA_ "BusType" "CAN FD";'
            seen.add("bustype")
        elif line == 'BA_ "DBName" "hil_ev";':
            line = 'BA_ "DBName" "hil_ev_fd";'
        out.append(line)
        if line.startswith('BA_DEF_ "Baudrate"'):
            out += [f'BA_DEF_ "BaudrateCANFD" INT 0 8000000;',
                    f'BA_DEF_ BO_ "VFrameFormat" ENUM {_VFRAME_CHOICES};',
                    'BA_DEF_ BO_ "CANFD_BRS" ENUM "0","1";']
        elif line.startswith('BA_DEF_DEF_ "Baudrate"'):
            out += [f'BA_DEF_DEF_ "BaudrateCANFD" {data_bitrate};', 'BA_DEF_DEF_ "VFrameFormat" "StandardCAN";',
                    'BA_DEF_DEF_ "CANFD_BRS" "1";']
        elif line.startswith('BA_ "Baudrate"'):
            out.append(f'BA_ "BaudrateCANFD" {data_bitrate};')
            seen.add("baudrate")
        elif m := re.fullmatch(r'BA_ "GenMsgSendType" BO_ (\d+) \d+;', line):
            out += [f'BA_ "VFrameFormat" BO_ {m[1]} {_STANDARD_CAN_FD};', f'BA_ "CANFD_BRS" BO_ {m[1]} 1;']
    missing = {"cm", "bustype", "baudrate"} - seen
    if missing:
        raise ValueError(f"{CLASSICAL.name} lacks the lines this tool rewrites: {sorted(missing)}")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-bitrate", type=int, default=DATA_BITRATE, help="data-phase bit/s (default 5000000)")
    ap.add_argument("--check", action="store_true", help="exit 1 if dbc/hil_ev_fd.dbc is out of date")
    args = ap.parse_args(argv)
    try:
        text = fd_text(CLASSICAL.read_text(encoding="utf-8"), args.data_bitrate)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        current = FD.read_text(encoding="utf-8") if FD.exists() else ""
        if current != text:
            print(f"error: {FD.relative_to(ROOT)} is out of date: run tools/make_fd_dbc.py", file=sys.stderr)
            return 1
        print(f"{FD.relative_to(ROOT)} is up to date")
        return 0
    FD.write_text(text, encoding="utf-8")
    print(f"wrote {FD.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
