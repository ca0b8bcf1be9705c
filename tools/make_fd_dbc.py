#!/usr/bin/env python3
"""Write dbc/hil_ev_fd.dbc, the CAN FD profile, and dbc/hil_ev_fd_secoc.dbc, its authenticated profile, from
dbc/hil_ev.dbc (the one place the messages are defined).

The FD file is the classical file with: ``BusType "CAN FD"``, ``DBName "hil_ev_fd"``, the data-phase bit rate
``BaudrateCANFD`` (the nominal ``Baudrate`` stays), every message ``VFrameFormat StandardCAN_FD`` with
``CANFD_BRS 1`` (the bit-rate switch), and the bus comment's first sentence. Same IDs, lengths, signals,
cycle times and E2E as the classical file.

The authenticated (SecOC-style) file is the FD file with every message 20 bytes long: the classical payload
(E2E included) zero-padded to 8 bytes (the authentic PDU), then ``<P>_Freshness`` (32-bit freshness value,
bytes 8..11) and ``<P>_MAC`` (the CMAC truncated to 64 bits, bytes 12..19; see hil/canbus/secoc.py).

Edit dbc/hil_ev.dbc, then run this; ``--check`` (used by the tests) exits 1 if a generated file is not what
this would write.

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
SECOC = ROOT / "dbc" / "hil_ev_fd_secoc.dbc"
#: the authenticated profile's frame: authentic PDU (8 bytes), freshness value (4), truncated MAC (8)
SECOC_LENGTH, SECOC_AUTHENTIC, SECOC_FV_BITS, SECOC_MAC_BITS = 20, 8, 32, 64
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


def secoc_text(fd: str) -> str:
    """The authenticated profile's DBC text derived from the FD profile's text."""
    out: list[str] = []
    pending: str | None = None  # the freshness and MAC signals of the message being copied
    for line in fd.splitlines():
        if pending is not None and not line.startswith(" SG_ "):
            out.append(pending)
            pending = None
        if m := re.fullmatch(r"BO_ (\d+) (\w+): (\d+) (\w+)", line):
            if int(m[3]) > SECOC_AUTHENTIC:
                raise ValueError(f"message {m[2]} has {m[3]} bytes: the authentic PDU holds at most "
                                 f"{SECOC_AUTHENTIC}")
            line = f"BO_ {m[1]} {m[2]}: {SECOC_LENGTH} {m[4]}"
        elif m := re.fullmatch(r' SG_ (\w+)_CRC : .* "" (\S+)', line):
            fv_start = 8 * SECOC_AUTHENTIC
            pending = (f' SG_ {m[1]}_Freshness : {fv_start}|{SECOC_FV_BITS}@1+ (1,0) [0|{2 ** SECOC_FV_BITS - 1}] '
                       f'"" {m[2]}\n SG_ {m[1]}_MAC : {fv_start + SECOC_FV_BITS}|{SECOC_MAC_BITS}@1+ (1,0) '
                       f'[0|{2 ** SECOC_MAC_BITS - 1}] "" {m[2]}')
        elif line == 'BA_ "DBName" "hil_ev_fd";':
            line = 'BA_ "DBName" "hil_ev_fd_secoc";'
        out.append(line)
    return "\n".join(out) + "\n"


def _check(path: Path, text: str) -> bool:
    current = path.read_text(encoding="utf-8") if path.exists() else ""
    if current != text:
        print(f"error: {path.relative_to(ROOT)} is out of date: run tools/make_fd_dbc.py", file=sys.stderr)
        return False
    print(f"{path.relative_to(ROOT)} is up to date")
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-bitrate", type=int, default=DATA_BITRATE, help="data-phase bit/s (default 5000000)")
    ap.add_argument("--check", action="store_true", help="exit 1 if dbc/hil_ev_fd.dbc is out of date")
    args = ap.parse_args(argv)
    try:
        text = fd_text(CLASSICAL.read_text(encoding="utf-8"), args.data_bitrate)
        files = {FD: text, SECOC: secoc_text(text)}
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        return 0 if all([_check(path, t) for path, t in files.items()]) else 1
    for path, t in files.items():
        path.write_text(t, encoding="utf-8")
        print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
