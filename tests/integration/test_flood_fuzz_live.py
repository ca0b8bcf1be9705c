"""A flood at the maximum rate and a 100 000-frame fuzz at 20 kHz against a live pair (issue 11): while the
rogue sends, the controller falls silent for 300 ms (a scenario fault); the plant must be SAFE within the
command timeout + 1 cycle after the last valid command in its simulated time (cycles: what its time-true
supervision promises, slots the host skipped included; the wall-clock figure is printed beside it, since a
loaded host delays the wake itself), and every rogue frame must be counted: handled by
the daemon, or dropped by the kernel from its full receive queue (SO_MEMINFO's drop count). What the rogue
sent is its own report; what arrived is read back from the daemons' CAN logs."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.integration.conftest import wait_for

pytestmark = [pytest.mark.bus, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
CYCLE_S = 1e-3
TIMEOUT_S = 0.005  # hil-plant's default --cmd-timeout-ms
RUN, SAFE = 1, 2  # inv_state in the plant's record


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


def _run(daemons, bus: str, tmp: Path, duration_s: float, silence_at: float, *rogue: str,
         rogue_at: float | None = None):
    """The pair on a scenario with the controller silent at ``silence_at``, and ``hil fault *rogue`` started
    once the plant runs (with ``rogue_at``: its --delay aims at that scenario time, the rogue's own start-up,
    0.3-3 s under load, coming on top)."""
    scenario = _scenario(tmp, duration_s, silence_at)
    common = ["--bus", bus, "--scenario", str(scenario)]
    ctrl = daemons.start("ctrl", *common, "--controller", "smc-smdo", "--stats", str(tmp / "ctrl.json"),
                         "--can-log", str(tmp / "ctrl.log"))
    plant = daemons.start("plant", *common, "--stats", str(tmp / "plant.json"), "--can-log",
                          str(tmp / "plant.log"), "--signals", str(tmp / "plant.npz"), "--started-file",
                          str(tmp / "started"))
    wait_for(lambda: (tmp / "started").exists(), 60, "the plant's start")
    if rogue_at is not None:
        started = float((tmp / "started").read_text())
        rogue = (*rogue, "--delay", f"{max(0.0, rogue_at - (time.time() - started)):.3f}")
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
    """Every SAFE entry within the command timeout + 1 cycle of the last valid command in the plant's
    simulated time (the entry's cycle against the command's receive stamp on the scenario clock: what the
    time-true supervision promises, slots the host skipped included, since they are supervised in their own
    simulated time), strictly; the wall-clock figure reported beside it. The entries are the record's own
    RUN -> SAFE transitions, and the plant is SAFE through the controller's silence."""
    assert plant["result"] == "completed", plant["result"]
    entries = plant["safe_state_entries_s"]
    sim, wall = plant["safe_after_last_valid_command_sim_s"], plant["safe_after_last_valid_command_s"]
    assert len(entries) == len(sim) == len(wall) and entries
    for t, dt in zip(entries, sim):
        assert dt <= TIMEOUT_S + CYCLE_S + 1e-9, (t, dt, list(zip(entries, sim)))
    # the record's RUN -> SAFE transitions are the entries: a timeout (checked at a tick or a skipped slot,
    # before the cycle's physics) makes row k SAFE; an intrusion (found between ticks, after it) row k + 1
    went_safe = [r for r in range(1, len(state)) if state[r - 1] == RUN and state[r] == SAFE]
    ks = [round(t / CYCLE_S) for t in entries]
    assert len(went_safe) == len([k for k in ks if k + 1 < len(state)]), (went_safe, ks)
    assert all(r - 1 <= k <= r for r, k in zip(went_safe, ks)), (went_safe, ks)
    during = [dt for t, dt in zip(entries, sim) if silence_at <= t <= silence_at + 0.3]
    safe_at = [t for t in entries if silence_at <= t <= silence_at + 0.3]
    first = round(safe_at[0] / CYCLE_S) + 1 if safe_at else round(silence_at / CYCLE_S)
    last = round((silence_at + 0.3) / CYCLE_S) - 1
    assert np.all(state[first:last] == SAFE), f"not SAFE through the silence: {list(zip(entries, sim))}"
    print(f"time to SAFE after the last valid command: simulated {max(during or sim) * 1e3:.3f} ms "
          f"(bound {(TIMEOUT_S + CYCLE_S) * 1e3:g}), wall {max(wall) * 1e3:.3f} ms (max over {len(wall)} "
          f"entries), slots skipped {sum(s['n'] for s in plant['skipped_slots'])}")


@pytest.mark.timeout(300)
def test_a_flood_at_the_maximum_rate_cannot_delay_the_safe_state_and_every_frame_is_counted(daemons, bus_spec,
                                                                                            tmp_path):
    # ID 0x000, 8 bytes, as fast as the rogue can send (--rate 1e7), for 4 s from about 2 s into the scenario
    # (plus the rogue's start-up, up to 3 s under load), so it covers the silence at 5.0-5.3 s and ends
    # before the scenario does (frames sent after the plant ended would be neither handled nor dropped)
    stats, logs, sent, t0 = _run(daemons, bus_spec, tmp_path, 9.5, 5.0, "flood", "--rate", "10000000",
                                 "--count", "10000000", "--duration", "4.0", rogue_at=2.0)
    # (on the bus: either receiver's log; a starved plant may have read none of it for seconds)
    flood = sorted(s for node in ("plant", "ctrl") for s, fid, _d, rx in logs[node] if fid == 0x000 and rx)
    assert flood and flood[0] - t0 < 5.0 and flood[-1] - t0 > 5.0 + 0.3, \
        (f"the flood did not cover the silence window: {flood[0] - t0:.2f}-{flood[-1] - t0:.2f} s" if flood else
         "no flood")
    assert sent > 10_000
    _assert_safe_in_time(stats["plant"], stats["plant_state"], 5.0)
    # every rogue frame counted: the flood's ID is the only unknown one on the bus
    for node in ("plant", "ctrl"):
        st = stats[node]  # (frames queued when hil-ctrl is stopped are neither handled nor dropped: none, the
        # flood ended seconds before)
        seen = sum(1 for _s, fid, _d, rx in logs[node] if fid == 0x000 and rx)
        assert st["unknown_frames"] == seen, (node, st["unknown_frames"], seen)
        assert st["kernel_dropped_frames"] is not None
        assert seen <= sent <= seen + st["kernel_dropped_frames"], (node, seen, st["kernel_dropped_frames"], sent)
        print(f"flood: sent {sent}; {node} handled {seen}, kernel-dropped {st['kernel_dropped_frames']}")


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
    # every rogue frame counted by each receiver: handled (at most the peer's frames were genuine) or dropped
    # by the kernel from the full receive queue; the controller's received frames are the R lines of its log
    assert plant["rx_frames"] - ctrl["tx_frames"] <= sent <= plant["rx_frames"] + plant["kernel_dropped_frames"], \
        (plant["rx_frames"], ctrl["tx_frames"], plant["kernel_dropped_frames"], sent)
    ctrl_rx = sum(1 for *_x, rx in logs["ctrl"] if rx)
    assert ctrl_rx - plant["tx_frames"] <= sent <= ctrl_rx + ctrl["kernel_dropped_frames"], \
        (ctrl_rx, plant["tx_frames"], ctrl["kernel_dropped_frames"], sent)
    print(f"fuzz: sent {sent}; plant handled {plant['rx_frames']}, kernel-dropped {plant['kernel_dropped_frames']}; "
          f"controller handled {ctrl_rx}, kernel-dropped {ctrl['kernel_dropped_frames']}")
    # and sorted: unknown IDs, the plant's own IDs from the bus (intrusion), the rest by their E2E verdicts
    assert plant["unknown_frames"] > 0 and plant["own_id_frames_from_bus"] > 0
