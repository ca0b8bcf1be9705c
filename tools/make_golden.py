#!/usr/bin/env python3
"""Regenerate the golden CAN log for the replay regression tests (tests/data/).

Runs ``hil run paper-load-step --lockstep --controller smc-smdo`` (through :func:`hil.app.runner.run`, which
enters a private network namespace for udp_multicast when there is no vcan0) and keeps the plant's
``bus.log`` (candump) as ``tests/data/golden_smc_smdo_lockstep.log``.

To keep the file small (~60 kB instead of ~240 kB) the scenario is paper-load-step *shortened*: 0.5 s
instead of 2 s, the 40 N*m load step at 0.3 s instead of 1 s (the speed has settled by then: rise time
~0.18 s), so the log still holds the start-up in current saturation, the steady state and the load step
with the observer at work. ``--full`` keeps the scenario as it is. The log is never truncated: the
re-run check covers the whole file.

The controller's inputs are frozen next to the log, so retuning config/ does not invalidate it:

- tests/data/golden_gains.yaml      copy of config/controllers.yaml at generation time
- tests/data/golden_plant.yaml      copy of config/plant.yaml (the controller's nominal model)
- tests/data/golden_scenario.yaml   the scenario that was run
- tests/data/golden_smc_smdo_lockstep.json   provenance: command, git commit, counts, metrics (for the
  shortened scenario the steady-state and ripple metrics fall into the start-up, whose windows are meant for
  the 2 s scenario: informative only)

After the run the tool checks ``hil replay LOG --rerun-controller smc-smdo --gains-file ... --config ...``
matches (exit 0) and fails otherwise.

Usage: .venv/bin/python tools/make_golden.py [--full] [--out-dir tests/data]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

NAME = "golden_smc_smdo_lockstep"
SHORT_SCENARIO = """\
# paper-load-step shortened for the golden replay log (tools/make_golden.py): 0.5 s, load step at 0.3 s.
name: paper-load-step-short
description: At 3000 rpm, a 40 N*m load step at t = 0.3 s (paper-load-step shortened to 0.5 s).
duration_s: 0.5
load: bench
speed_ref:
  - {t: 0.0, rpm: 3000}
load_torque:
  - {t: 0.3, nm: 40}
metrics: {speed_step_t: 0.0, load_step_t: 0.3, observer_t: 0.3}
"""


def _commit() -> str:
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=10,
                           check=False)
        return r.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--full", action="store_true", help="the unshortened paper-load-step (2 s, ~240 kB)")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "tests" / "data")
    args = ap.parse_args(argv)

    from hil.record.canlog import read_log
    from hil.config import CONFIG_DIR, gain_set, load_plant_config, load_scenario
    from hil.control import make_controller, nominal_model
    from hil.app.replay import rerun_controller
    from hil.app.runner import RunOptions, run

    out_dir: Path = args.out_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    gains = out_dir / "golden_gains.yaml"
    plant = out_dir / "golden_plant.yaml"
    scen = out_dir / "golden_scenario.yaml"
    shutil.copyfile(CONFIG_DIR / "controllers.yaml", gains)
    shutil.copyfile(CONFIG_DIR / "plant.yaml", plant)
    if args.full:
        shutil.copyfile(CONFIG_DIR / "scenarios" / "paper-load-step.yaml", scen)
    else:
        scen.write_text(SHORT_SCENARIO)
    scenario = load_scenario(scen)

    with tempfile.TemporaryDirectory(prefix="hil-golden-") as tmp:
        run_dir = Path(tmp) / "run"
        opts = RunOptions(scenario=scenario, scenario_arg=str(scen), controller="smc-smdo", lockstep=True,
                          out=run_dir, config=plant, rt=False, rrd=False,
                          extra_ctrl_args=("--gains-file", str(gains)))
        result = run(opts, progress=lambda s: print(f"make_golden: {s}", file=sys.stderr))
        log = out_dir / f"{NAME}.log"
        shutil.copyfile(run_dir / "bus.log", log)

    cfg = load_plant_config(plant)
    gains_name, gs = gain_set(None, gains)
    res = rerun_controller(log, make_controller("smc-smdo", gs, nominal_model(cfg)),
                           cycle_s=1.0 / cfg.simulation.cycle_hz)
    frames = sum(1 for _ in read_log(log))
    meta = {
        "log": log.name,
        "command": "hil run paper-load-step --lockstep --controller smc-smdo"
                   + ("" if args.full else " (shortened: golden_scenario.yaml)")
                   + " --config golden_plant.yaml, hil-ctrl --gains-file golden_gains.yaml",
        "scenario": scenario.name, "duration_s": scenario.duration_s, "gains": gains_name,
        "bus": result["bus"], "mode": result["mode"], "git_commit": _commit(),
        "frames": frames, "bytes": log.stat().st_size,
        "feedback_frames": res.feedback_frames, "commands": res.logged_commands,
        "rerun_smc_smdo": res.summary(), "metrics": result["metrics"],
        "check": f"hil replay tests/data/{log.name} --rerun-controller smc-smdo "
                 f"--gains-file tests/data/{gains.name} --config tests/data/{plant.name}",
    }
    (out_dir / f"{NAME}.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(f"make_golden: {log} ({frames} frames, {log.stat().st_size} bytes): {res.summary()}")
    if not res.ok:
        print(f"make_golden: error: the re-run does not reproduce the log: "
              f"{res.first.text() if res.first else 'nothing compared'}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
