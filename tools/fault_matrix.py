#!/usr/bin/env python3
"""Run every fault drill of hil/app/drills.py in real time over the bus and print the README's fault table.

    python tools/fault_matrix.py [--out DIR] [--json]

Each drill is one `hil run` with a scenario fault at t = 1 s for 50 ms (the kill drill SIGKILLs hil-ctrl
2 s into drill-restart and starts a new one 0.5 s later). Times are measured in scenario time.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.app.drills import markdown_table, run_matrix  # noqa: E402
from hil.app.runner import choose_bus  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/fault-matrix", help="output directory")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON too")
    args = ap.parse_args()
    choose_bus("auto")  # enter the private netns once, before any thread starts
    rows = run_matrix(Path(args.out), progress=lambda s: print(s, file=sys.stderr, flush=True))
    print(markdown_table(rows))
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
