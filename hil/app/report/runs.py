"""Running the report's simulations: every (gain set, scenario, controller) job, on one or more processes, and
the linearised loops of each controller in each set."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hil.app.report.common import SETS, num
from hil.config import PlantConfig
from hil.control import get, has_observer

#: signals kept from each run for the figures (the rest is summarised by the metrics)
FIGURE_SIGNALS = ("t", "speed", "speed_ref", "iq", "iq_ref", "d_hat", "d_true", "sliding", "load_torque")


def default_quantisers() -> tuple[object, str]:
    """The DBC quantisation the daemons use, as ``simulate``'s default; identity if the codec is absent.

    Returns (quantisers, label). The label says which was used so the report can state it.
    """
    from hil.errors import HilError
    from hil.app.sim import Quantisers

    try:
        return Quantisers.from_dbc(), "DBC (hil.canbus.codec)"
    except ImportError:
        return Quantisers(), "identity (hil.canbus.codec not importable)"
    except HilError as exc:
        return Quantisers(), f"identity (DBC codec failed: {exc})"


@functools.lru_cache(maxsize=None)
def quantisers() -> tuple[object, str]:
    """The frame quantisers, built once per process (the DBC is parsed once)."""
    return default_quantisers()


def context(gains_file: Path | None = None) -> tuple[PlantConfig, dict, object, str]:
    """Plant config and gain sets (read from config/ on every call), quantisers (once per process)."""
    from hil.config import gain_set, load_plant_config

    cfg = load_plant_config()
    gains = {name: gain_set(name, gains_file)[1] for name in SETS}
    q, label = quantisers()
    return cfg, gains, q, label


def _run_job(job: tuple[str, str, str], gains_file: Path | None = None
             ) -> tuple[tuple[str, str, str], dict, dict, float]:
    from hil.config import load_scenario
    from hil.analysis.metrics import compute_metrics
    from hil.app.sim import simulate

    set_name, scen_name, ctrl = job
    cfg, gains, q, _label = context(gains_file)
    scenario = load_scenario(scen_name)
    t0 = time.perf_counter()
    sig = simulate(scenario, ctrl, gains[set_name], cfg, q)
    elapsed = time.perf_counter() - t0
    metrics = compute_metrics(sig, scenario, has_observer=has_observer(ctrl))
    keep = {k: np.asarray(sig[k], dtype=np.float64) for k in FIGURE_SIGNALS if k in sig}
    return job, metrics, keep, elapsed


def run_jobs(jobs: list[tuple[str, str, str]], workers: int, progress: bool,
             gains_file: Path | None = None, job_fn: Callable | None = None) -> dict:
    """Run every job (``job_fn(job, gains_file=...)``, default the paper runs) on ``workers`` processes:
    ``{job: (metrics, signals, seconds)}``."""
    job_fn = job_fn if job_fn is not None else _run_job
    results: dict = {}
    t0 = time.perf_counter()

    def note(i: int, job: tuple[str, str, str], elapsed: float) -> None:
        if progress:
            print(f"[{time.perf_counter() - t0:6.1f} s] {i:3d}/{len(jobs)}  {job[0]:5s} {job[1]:22s} "
                  f"{job[2]:8s} ({elapsed:.2f} s)", flush=True)

    if workers <= 1:
        for i, job in enumerate(jobs, 1):
            key, metrics, sig, el = job_fn(job, gains_file=gains_file)
            results[key] = (metrics, sig, el)
            note(i, key, el)
        return results
    import multiprocessing as mp

    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    with ctx.Pool(workers) as pool:
        run_job = functools.partial(job_fn, gains_file=gains_file)
        for i, (key, metrics, sig, el) in enumerate(pool.imap_unordered(run_job, jobs), 1):
            results[key] = (metrics, sig, el)
            note(i, key, el)
    return results


# ---------------------------------------------------------------------------------------- analysis
def loop_margins(cfg: PlantConfig, gains: dict, controllers: tuple[str, ...]) -> dict:
    """Ms (broken at the plant input and at the measured speed), gain and phase margins per set."""
    from hil.analysis.linear import loop

    out: dict = {}
    for set_name, g in gains.items():
        out[set_name] = {}
        for ctrl in controllers:
            lp = loop(ctrl, g, cfg)
            ms, w_ms = lp.ms()
            ms_speed = loop(ctrl, g, cfg, break_at="speed").ms()[0]
            mg = lp.margins() if lp.stable else {}
            out[set_name][ctrl] = {"ms": num(ms), "ms_freq_rad_s": num(w_ms),
                                   "ms_speed_break": num(ms_speed),
                                   "gain_margin": num(mg.get("gain_margin")),
                                   "phase_margin_deg": num(mg.get("phase_margin_deg")),
                                   "crossover_rad_s": num(mg.get("crossover_w")),
                                   "stable": bool(lp.stable),
                                   "linear_part_only": get(ctrl).linear_part_only}
    return out
