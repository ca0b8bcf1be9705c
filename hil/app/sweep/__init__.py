"""`hil sweep`: one scenario over N sampled parameter sets x controllers x gain sets, on the compiled
lock-step path, on this machine's cores or a Dask cluster; a Parquet table, a JSON summary, figures.

:func:`build_job` checks a request (names, distributions, criteria) and gives a :class:`SweepJob`;
:func:`run_sweep` runs it and returns the rows and the summary; :mod:`.outputs` writes them.
Modules: :mod:`.dist` (DIST syntax, per-sample generators), :mod:`.params` (config names and what
setting one means), :mod:`.job` (a chunk's work), :mod:`.engines` (local, dask), :mod:`.outputs`,
:mod:`.figures`, :mod:`.preset` (named sweeps in ``config/sweeps/``).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hil.app.sweep.dist import parse_dist
from hil.app.sweep.engines import run_chunks
from hil.app.sweep.job import Criterion, SweepJob, default_criteria
from hil.app.sweep.outputs import summary
from hil.app.sweep.params import resolve
from hil.compiled import has_bus_faults
from hil.config import GainSet, PlantConfig, Scenario
from hil.control import CONTROLLERS
from hil.errors import ConfigError

__all__ = ["SweepResult", "build_job", "run_sweep"]


def build_job(scenario: Scenario, plant: PlantConfig, controllers: Sequence[str],
              gains: Sequence[tuple[str, GainSet]], vary: Sequence[str], seed: int,
              criteria: Sequence[str] = ()) -> SweepJob:
    """Check a sweep request and turn it into a job; one-line ConfigError on anything wrong."""
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers:
        raise ConfigError(f"--controller: unknown {', '.join(bad) or '(none given)'} "
                          f"(known: {', '.join(CONTROLLERS)})")
    if has_bus_faults(scenario):
        raise ConfigError(f"scenario {scenario.name}: has bus faults, which the compiled lock-step path does "
                          f"not inject; sweep a scenario without them (sensor faults are fine)")
    if not 0 <= seed < 2**63:
        raise ConfigError(f"--seed {seed}: must be a non-negative integer")
    params = []
    for text in vary:
        name, sep, dist = text.partition("=")
        where = f"--vary {text}"
        if not sep or not name.strip() or not dist.strip():
            raise ConfigError(f"{where}: expected PARAM=DIST, e.g. mechanics.inertia_kgm2=±50%")
        p = resolve(name.strip(), plant, scenario)
        if p.name in [q.name for q, _ in params]:
            raise ConfigError(f"{where}: {p.name} is varied twice")
        params.append((p, parse_dist(dist, p.base, where)))
    crit = tuple(Criterion.parse(c) for c in criteria) or default_criteria(scenario)
    return SweepJob(scenario=scenario, plant=plant, controllers=tuple(dict.fromkeys(controllers)),
                    gains=tuple(gains), params=tuple(params), seed=seed, criteria=crit)


@dataclass
class SweepResult:
    job: SweepJob
    samples: int
    rows: list[dict[str, Any]]
    summary: dict[str, Any]


def run_sweep(job: SweepJob, samples: int, *, engine: str = "local", workers: int | None = None,
              scheduler: str | None = None, progress: bool = True) -> SweepResult:
    """Run every sample; the rows are in (sample, controller, gain set) order whatever the engine."""
    if samples < 1:
        raise ConfigError(f"--samples {samples}: must be at least 1")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: must be at least 1")
    bar = _bar(samples * job.runs_per_sample, progress)
    try:
        rows = list(run_chunks(job, samples, engine=engine, workers=workers, scheduler=scheduler,
                               advance=lambda n: bar.update(n * job.runs_per_sample)))
    finally:
        bar.close()
    return SweepResult(job, samples, rows, summary(rows, job, samples))


def _bar(total: int, enabled: bool) -> Any:
    """A progress bar on stderr that shows itself only when the work takes more than a second."""
    from tqdm import tqdm

    return tqdm(total=total, unit="run", file=sys.stderr, disable=not enabled, delay=1.0,
                desc="hil sweep", leave=False)
