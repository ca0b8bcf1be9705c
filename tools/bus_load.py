#!/usr/bin/env python3
"""Worst-case CAN bus load of a DBC's cyclic messages (classical CAN, bit stuffing included).

Per frame with n data bytes (Davis/Tindell worst case):
    11-bit ID: bits = 47 + 8n + floor((34 + 8n - 1) / 4)
    29-bit ID: bits = 67 + 8n + floor((54 + 8n - 1) / 4)
load = sum(bits_i / period_i) / bitrate. Prints one row per message and the total; exits 1 above --limit.

    .venv/bin/python tools/bus_load.py [--dbc dbc/hil_ev.dbc] [--bitrate 500000] [--limit 70]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cantools

DEFAULT_DBC = Path(__file__).resolve().parents[1] / "dbc" / "hil_ev.dbc"


def frame_bits(n_bytes: int, extended: bool = False, stuffing: bool = True) -> int:
    """Bits on the wire of one classical data frame with ``n_bytes`` bytes (worst-case stuffing if asked)."""
    if extended:
        return 67 + 8 * n_bytes + ((54 + 8 * n_bytes - 1) // 4 if stuffing else 0)
    return 47 + 8 * n_bytes + ((34 + 8 * n_bytes - 1) // 4 if stuffing else 0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--dbc", type=Path, default=DEFAULT_DBC)
    ap.add_argument("--bitrate", type=int, default=None, help="bit/s (default: the DBC's Baudrate, else 500000)")
    ap.add_argument("--limit", type=float, default=70.0, help="maximum worst-case load in %% (default 70)")
    args = ap.parse_args(argv)
    try:
        db = cantools.database.load_file(str(args.dbc), strict=True)
    except Exception as exc:  # noqa: BLE001 - one line, no traceback
        print(f"error: {args.dbc}: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    bitrate = args.bitrate or next((b.baudrate for b in db.buses if b.baudrate), None) or 500_000
    print(f"{'message':18} {'id':>6} {'dlc':>3} {'cycle':>7} {'bits':>5} {'worst':>5} {'load %':>7}")
    total = nominal = 0.0
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        if not m.cycle_time:
            print(f"{m.name:18} {m.frame_id:#6x} {m.length:3d} {'-':>7}  (not cyclic, not counted)")
            continue
        period = m.cycle_time / 1000.0
        bits = frame_bits(m.length, m.is_extended_frame, stuffing=False)
        worst = frame_bits(m.length, m.is_extended_frame)
        load = 100.0 * worst / period / bitrate
        total += load
        nominal += 100.0 * bits / period / bitrate
        print(f"{m.name:18} {m.frame_id:#6x} {m.length:3d} {m.cycle_time:5d}ms {bits:5d} {worst:5d} {load:7.2f}")
    verdict = "OK" if total < args.limit else "OVER LIMIT"
    print(f"total worst-case load {total:.2f} % (no stuffing {nominal:.2f} %) at {bitrate} bit/s, "
          f"limit {args.limit:g} %: {verdict}")
    return 0 if total < args.limit else 1


if __name__ == "__main__":
    sys.exit(main())
