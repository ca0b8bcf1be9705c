#!/usr/bin/env python3
"""Memory of a long real-time run: RSS of every process of a `hil-plant` + `hil-ctrl` pair over time.

Runs the pair for ``--seconds`` (default 600) of real time on a scenario of that length (speed steps and load
steps all along, so every signal moves), records to Rerun and a CAN log as `hil run` does, and samples VmRSS
of the plant, the controller and their recorder children every ``--every`` seconds. Prints the samples and,
per process, RSS at the end of the first minute, the largest RSS after it, and the growth between them
(acceptance, issue 11 item 7: growth after the first minute <= 20 MB per process). Prints /proc/loadavg
beside the figures. Bus: vcan0 where it exists, else udp_multicast inside a private network namespace.

    .venv/bin/python tools/bench_memory.py --seconds 600
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def scenario(seconds: float) -> dict:
    steps = int(seconds // 10)
    return {
        "description": f"memory benchmark: {seconds:g} s of speed and load steps",
        "duration_s": float(seconds), "load": "bench",
        "speed_ref": [{"t": 10.0 * i, "rpm": 1500.0 + 1000.0 * (i % 3)} for i in range(steps)],
        "load_torque": [{"t": 10.0 * i + 5.0, "nm": 10.0 * (i % 4)} for i in range(steps)],
    }


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def python_children(pid: int) -> list[tuple[int, str]]:
    """A daemon's recorder child (multiprocessing spawn) and multiprocessing's resource tracker."""
    out = []
    for c in children(pid):
        try:
            cmd = Path(f"/proc/{c}/cmdline").read_bytes()
        except OSError:
            continue
        if b"resource_tracker" in cmd:
            out.append((c, "tracker"))
        elif b"multiprocessing" in cmd:
            out.append((c, "recorder"))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="run length (default 600)")
    ap.add_argument("--every", type=float, default=5.0, help="sampling period, s (default 5)")
    ap.add_argument("--out", type=Path, default=None, help="keep the outputs here (default: a temp dir)")
    ap.add_argument("--json", type=Path, default=None, help="also write the samples as JSON here")
    args = ap.parse_args(argv)

    from hil.app.runner import choose_bus

    bus = choose_bus("auto")
    out = args.out or Path(tempfile.mkdtemp(prefix="hil-bench-memory-"))
    out.mkdir(parents=True, exist_ok=True)
    scen = out / "bench-memory.yaml"
    scen.write_text(yaml.safe_dump(scenario(args.seconds)))
    common = ["--bus", bus, "--quiet", "--recording-id", "bench-memory"]
    ctrl = subprocess.Popen([sys.executable, "-m", "hil.cli.ctrl", *common, "--controller", "smc-smdo",
                             "--rrd", str(out / "ctrl.rrd"), "--signals", str(out / "ctrl.npz"),
                             "--stats", str(out / "ctrl.json")], cwd=REPO)
    plant = subprocess.Popen([sys.executable, "-m", "hil.cli.plant", *common, "--scenario", str(scen),
                              "--rrd", str(out / "plant.rrd"), "--signals", str(out / "plant.npz"),
                              "--stats", str(out / "plant.json"), "--can-log", str(out / "bus.log"),
                              "--started-file", str(out / "started")], cwd=REPO)
    samples: list[dict] = []
    try:
        deadline = time.monotonic() + 120
        while not (out / "started").exists():
            if time.monotonic() > deadline or plant.poll() is not None:
                print("bench_memory: the pair did not start", file=sys.stderr)
                return 1
            time.sleep(0.1)
        t0 = time.monotonic()
        end = t0 + args.seconds + 120
        while plant.poll() is None and time.monotonic() < end:
            row = {"t": round(time.monotonic() - t0, 1), "plant": rss_mb(plant.pid), "ctrl": rss_mb(ctrl.pid)}
            for name, proc in (("plant", plant), ("ctrl", ctrl)):
                for c, what in python_children(proc.pid):
                    row[f"{name}-{what}"] = rss_mb(c)
            samples.append(row)
            print(" ".join(f"{k}={v:.1f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
                  flush=True)
            time.sleep(args.every)
    finally:
        for proc in (plant, ctrl):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in (plant, ctrl):
            try:
                proc.wait(120)
            except subprocess.TimeoutExpired:
                proc.kill()
    load = Path("/proc/loadavg").read_text().strip()
    print(f"\nloadavg: {load}")
    print(f"{'process':<18} {'RSS @60 s MB':>13} {'max after MB':>13} {'growth MB':>10}")
    report = {}
    for key in sorted({k for s in samples for k in s if k != "t"}):
        first = [s[key] for s in samples if s["t"] >= 60.0 and s.get(key) is not None]
        if not first:
            continue
        at60, peak = first[0], max(first)
        report[key] = {"rss_at_60s_mb": round(at60, 1), "max_after_mb": round(peak, 1),
                       "growth_mb": round(peak - at60, 1)}
        print(f"{key:<18} {at60:>13.1f} {peak:>13.1f} {peak - at60:>10.1f}")
    if args.json:
        args.json.write_text(json.dumps({"samples": samples, "summary": report, "loadavg": load,
                                         "seconds": args.seconds}, indent=1))
    ok = all(r["growth_mb"] <= 20.0 for r in report.values())
    print(f"acceptance (growth after the first minute <= 20 MB per process): {'met' if ok else 'NOT met'}")
    print(f"outputs: {out}")
    return 0 if ok else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
