"""A flood at the maximum rate and a 100 000-frame fuzz at 20 kHz against a live pair (issue 11): while the
rogue sends, the controller falls silent for 300 ms (a scenario fault); the plant must be SAFE within the
command timeout + 1 cycle after the last valid command, and every rogue frame must be counted: handled by
the daemon, or dropped by the kernel from its full receive queue (SO_MEMINFO's drop count). What the rogue
sent is its own report; what arrived is read back from the daemons' CAN logs."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.integration.conftest import wait_for

pytestmark = [pytest.mark.bus, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
CYCLE_S = 1e-3
TIMEOUT_S = 0.005  # hil-plant's default --cmd-timeout-ms
MARGIN_S = 0.001  # wake lateness of the detecting cycle (as in test_bus_silence)
SAFE = 2  # inv_state in the plant's record


def _scenario(tmp: Path, duration_s: float, silence_at: float) -> Path:
    sc = yaml.safe_load((REPO / "config" / "scenarios" / "paper-load-step.yaml").read_text())
    sc.update(duration_s=duration_s, faults=[{"t": silence_at, "duration_s": 0.3, "kind": "silence",
                                              "node": "ctrl", "message": "MCU_CurrentCmd"}])
    path = tmp / "flooded.yaml"
    path.write_text(yaml.safe_dump(sc))
    return path


def _log(path: Path) -> list[tuple[float, int, str, bool]]:
    """(stamp, ID, data, received) of every line of a candump-format log (`` R``: received)."""
    out = []
    for line in path.read_text().splitlines():
        parts = line.split()
        ident, _, data = parts[2].partition("#")
        out.append((float(parts[0].strip("()")), int(ident, 16), data, parts[-1] == "R"))
    return out


def _run(daemons, bus: str, tmp: Path, duration_s: float, silence_at: float, *rogue: str):
    scenario = _scenario(tmp, duration_s, silence_at)
    common = ["--bus", bus, "--scenario", str(scenario)]
    ctrl = daemons.start("ctrl", *common, "--controller", "smc-smdo", "--stats", str(tmp / "ctrl.json"),
                         "--can-log", str(tmp / "ctrl.log"))
    plant = daemons.start("plant", *common, "--stats", str(tmp / "plant.json"), "--can-log",
                          str(tmp / "plant.log"), "--signals", str(tmp / "plant.npz"), "--started-file",
                          str(tmp / "started"))
    wait_for(lambda: (tmp / "started").exists(), 60, "the plant's start")
    done = subprocess.run([sys.executable, "-m", "hil.cli.main", "fault", *rogue, "--bus", bus], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    sent = int(re.search(r"sent (\d+) frames", done.stdout)[1])
    assert plant.wait(120) == 0, daemons.stderr("plant")
    assert daemons.stop(ctrl) == 0, daemons.stderr("ctrl")
    t0 = float((tmp / "started").read_text())
    stats = {n: json.loads((tmp / f"{n}.json").read_text()) for n in ("plant", "ctrl")}
    logs = {n: _log(tmp / f"{n}.log") for n in ("plant", "ctrl")}
    with np.load(tmp / "plant.npz") as rec:
        stats["plant_state"] = rec["inv_state"]
    return stats, logs, sent, t0


def _assert_safe_in_time(plant: dict, state: np.ndarray, silence_at: float) -> None:
    """Every SAFE entry within the command timeout + 1 cycle (+ the detecting cycle's wake lateness) of the
    last valid command, and SAFE through the controller's silence (entered then, or already)."""
    assert plant["result"] == "completed", plant["result"]
    pairs = list(zip(plant["safe_state_entries_s"], plant["safe_after_last_valid_command_s"]))
    for t, dt in pairs:
        # the plant checks once per cycle it runs: slots it skipped meanwhile (the host did not run it: a
        # missed deadline, counted) delay the check, as in test_bus_silence
        skipped = sum(s["n"] for s in plant["skipped_slots"] if t - dt - CYCLE_S <= s["t"] <= t)
        assert dt <= TIMEOUT_S + CYCLE_S + MARGIN_S + skipped * CYCLE_S, (t, dt, skipped, pairs)
    first = round((silence_at + TIMEOUT_S + CYCLE_S + MARGIN_S) / CYCLE_S) + 1
    last = round((silence_at + 0.3) / CYCLE_S) - 1
    assert np.all(state[first:last] == SAFE), f"not SAFE through the silence: {pairs}"


@pytest.mark.timeout(300)
def test_a_flood_at_the_maximum_rate_cannot_delay_the_safe_state_and_every_frame_is_counted(daemons, bus_spec,
                                                                                            tmp_path):
    # ID 0x000, 8 bytes, as fast as the rogue can send (--rate 1e7), for 3 s from ~1 s after the start
    stats, logs, sent, t0 = _run(daemons, bus_spec, tmp_path, 5.0, 2.5, "flood", "--rate", "10000000",
                                 "--count", "10000000", "--duration", "3.0", "--delay", "0.0")
    flood = [s for s, fid, _d, rx in logs["plant"] if fid == 0x000 and rx]
    assert flood and flood[0] - t0 < 2.5 and flood[-1] - t0 > 2.5 + 0.3, \
        "the flood did not cover the silence window"
    assert sent > 10_000
    _assert_safe_in_time(stats["plant"], stats["plant_state"], 2.5)
    # every rogue frame counted: the flood's ID is the only unknown one on the bus
    for node in ("plant", "ctrl"):
        st = stats[node]  # (frames queued when hil-ctrl is stopped are neither handled nor dropped: none, the
        # flood ended seconds before)
        seen = sum(1 for _s, fid, _d, rx in logs[node] if fid == 0x000 and rx)
        assert st["unknown_frames"] == seen, (node, st["unknown_frames"], seen)
        assert st["kernel_dropped_frames"] is not None
        assert seen <= sent <= seen + st["kernel_dropped_frames"], (node, seen, st["kernel_dropped_frames"], sent)


@pytest.mark.timeout(300)
def test_a_100k_frame_fuzz_at_20khz_cannot_delay_the_safe_state_and_every_frame_is_counted(daemons, bus_spec,
                                                                                          tmp_path):
    stats, logs, sent, _t0 = _run(daemons, bus_spec, tmp_path, 8.0, 4.0, "fuzz", "--rate", "20000",
                                  "--count", "100000", "--duration", "6.5", "--delay", "0.3", "--seed", "11")
    assert sent == 100_000
    _assert_safe_in_time(stats["plant"], stats["plant_state"], 4.0)
    # every frame the plant handled is counted and logged (its log holds what it received and sent)
    plant, ctrl = stats["plant"], stats["ctrl"]
    assert plant["rx_frames"] + plant["tx_frames"] == len(logs["plant"])
    # every rogue frame counted: handled (at most the controller's frames were genuine) or dropped by the
    # kernel from the full receive queue
    assert plant["rx_frames"] - ctrl["tx_frames"] <= sent <= plant["rx_frames"] + plant["kernel_dropped_frames"], \
        (plant["rx_frames"], ctrl["tx_frames"], plant["kernel_dropped_frames"], sent)
    # and sorted: unknown IDs, the plant's own IDs from the bus (intrusion), the rest by their E2E verdicts
    assert plant["unknown_frames"] > 0 and plant["own_id_frames_from_bus"] > 0
