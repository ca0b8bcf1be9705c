"""`hil sweep`: the command line of :mod:`hil.app.sweep`."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.cli.common import EXIT_OK, print_json

SWEEP_EPILOG = """\
DIST (one per --vary PARAM=DIST; PARAM is a config name: mechanics.inertia_kgm2, motor.rs_ohm,
inverter.vdc_v, ... of config/plant.yaml, or load_torque[0].nm, speed_ref[0].rpm, faults[0].value, ...
of the scenario):
  A..B            uniform on [A, B]                       load_torque[0].nm=0..60
  ±P% (or +-P%)   uniform within ±P % of the configured   mechanics.inertia_kgm2=±50%
  N(MU,SIGMA)     normal                                  motor.rs_ohm=N(0.48,0.05)
  N(±P%)          normal, SIGMA = P % of the configured   motor.flux_wb=N(±3%)
  [V1,V2,...]     one of the values                       inverter.vdc_v=[400,600,750]
  V               a constant                              mechanics.inertia_kgm2=0.2
A plant parameter changes the true machine only: the controllers and the current loop keep the
configured (nominal) values. Sample i draws from numpy.random.default_rng([SEED, i]): the table depends
on the seed only, not on the engine or the number of workers.

Cluster: start `dask scheduler` on one host and `dask worker tcp://HOST:8786 --nthreads 1` on each
(with this project installed), then `hil sweep ... --engine dask --scheduler tcp://HOST:8786`.
"""


def add_sweep_parser(sub: Any) -> argparse.ArgumentParser:
    from hil.cli.common import add_plant_args

    p = sub.add_parser(
        "sweep", help="one scenario over N sampled parameter sets x controllers x gain sets -> distributions",
        description="Run a scenario over N parameter sets drawn from --vary distributions, with each "
                    "controller and gain set, on the compiled lock-step path (local cores or Dask); print a "
                    "summary (per controller: percentiles, worst case, runs outside the criteria) and with "
                    "--out write DIR/sweep.parquet, DIR/summary.json and DIR/figures/.",
        epilog=SWEEP_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="?", help="scenario name or YAML path (or --preset)")
    p.add_argument("--preset", metavar="NAME",
                   help="a named sweep from config/sweeps/ (e.g. paper-robustness)")
    p.add_argument("--controller", "-c", metavar="NAME[,NAME...]", help="controllers (default: smc-smdo)")
    p.add_argument("--gains", metavar="SET[,SET...]", help="gain sets (default: the file's default)")
    p.add_argument("--gains-file", metavar="FILE", help="gain sets YAML (default: config/controllers.yaml)")
    add_plant_args(p)
    p.add_argument("--vary", action="append", default=None, metavar="PARAM=DIST",
                   help="see below; repeatable")
    p.add_argument("--samples", type=int, metavar="N", help="parameter sets (default 100)")
    p.add_argument("--seed", type=int, metavar="S", help="seed (default 0)")
    p.add_argument("--criterion", action="append", default=None, metavar="METRIC<=X",
                   help="what a run must meet (repeatable; default: recovery_time_s<=0.5 after a load step, "
                        "overshoot_pct<=10 after a speed step)")
    p.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="local (default): this machine's cores; dask: a Dask cluster")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local: processes (default: every core); dask without --scheduler: LocalCluster "
                        "workers (default 2)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="dask: tcp://HOST:8786 of a running scheduler")
    p.add_argument("--out", metavar="DIR", help="write DIR/sweep.parquet, DIR/summary.json, DIR/figures/")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=cmd_sweep)
    return p


def _names(text: str | None) -> list[str]:
    return [s.strip() for s in (text or "").split(",") if s.strip()]


def request(args: argparse.Namespace) -> tuple[Any, int]:
    """The job and the sample count from the options (and the preset's values for those not given)."""
    from hil.app.sweep import build_job
    from hil.app.sweep.preset import load_preset, preset_scenario
    from hil.config import gain_set, load_plant_config, load_scenario
    from hil.errors import ConfigError

    preset = load_preset(args.preset) if args.preset else None
    if preset is None and not args.scenario:
        raise ConfigError("hil sweep needs a SCENARIO or --preset NAME")
    if preset is not None and args.scenario:
        raise ConfigError("give a SCENARIO or --preset, not both")
    scenario = preset_scenario(preset) if preset else load_scenario(args.scenario)
    plant = load_plant_config(Path(args.config) if args.config else None)
    gains_file = Path(args.gains_file) if args.gains_file else None
    gain_names = _names(args.gains) or (list(preset.gains) if preset else [None])
    gains = [gain_set(g, gains_file) for g in gain_names]
    controllers = _names(args.controller) or (list(preset.controllers) if preset else ["smc-smdo"])
    vary = args.vary if args.vary is not None else (list(preset.vary) if preset else [])
    criteria = args.criterion if args.criterion is not None else (list(preset.criteria) if preset else [])
    seed = args.seed if args.seed is not None else (preset.seed if preset else 0)
    samples = args.samples if args.samples is not None else (preset.samples if preset else 100)
    return build_job(scenario, plant, controllers, gains, vary, seed, criteria), samples


def cmd_sweep(args: argparse.Namespace) -> int:
    from hil.app.sweep import run_sweep
    from hil.app.sweep.outputs import write

    job, samples = request(args)
    result = run_sweep(job, samples, engine=args.engine, workers=args.workers, scheduler=args.scheduler,
                       progress=not args.no_progress)
    written = write(Path(args.out), result.rows, job, result.summary) if args.out else {}
    if args.json:
        print_json({**result.summary, "outputs": written})
    else:
        print(format_summary(result.summary))
        for key, path in written.items():
            print(f"  {key}: {path}")
    return EXIT_OK


def format_summary(s: dict[str, Any]) -> str:
    """The summary as text: one block per controller and gain set."""
    params = ", ".join(f"{k}={v}" for k, v in s["parameters"].items()) or "(nothing varied)"
    lines = [f"{s['scenario']}: {s['samples']} samples (seed {s['seed']}) over {params}",
             f"criteria: {', '.join(s['criteria']) or '(none)'}"]
    for g in s["groups"]:
        lines.append(f"{g['controller']} ({g['gains']}): {g['runs']} runs, "
                     f"{g['outside_criteria']} outside the criteria, {g['errors']} errors")
        for key, m in g["metrics"].items():
            lines.append(f"  {key:<24} p5 {m['p5']:<10.4g} p50 {m['p50']:<10.4g} p95 {m['p95']:<10.4g} "
                         f"max {m['p100']:.4g}"
                         + (f"  ({m['not_reached']} not reached)" if m["not_reached"] else ""))
        if "worst" in g:
            w = g["worst"]
            at = ", ".join(f"{k}={v:.4g}" for k, v in w["parameters"].items())
            val = "not reached" if w["value"] is None else f"{w['value']:.4g}"
            lines.append(f"  worst {w['by']}: {val} at sample {w['sample']} ({at})")
    return "\n".join(lines)
