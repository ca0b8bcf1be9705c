"""One sweep as data (:class:`SweepJob`, picklable for worker processes and Dask) and the work of one
chunk of samples: draw each sample's parameters from the seed and its index, run it with every
controller and gain set on the compiled lock-step path, compute the metrics, judge the criteria.
"""

from __future__ import annotations

import operator
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hil.analysis.metrics import METRIC_KEYS, compute_metrics
from hil.app.sweep.dist import Dist, sample_rng
from hil.app.sweep.params import Param, apply
from hil.compiled import run_checked
from hil.compiled.inputs import LockstepInputs, plant_inputs, with_controller
from hil.config import GainSet, PlantConfig, Scenario
from hil.control import has_observer
from hil.errors import ConfigError, HilError

_OPS = {"<=": operator.le, ">=": operator.ge, "<": operator.lt, ">": operator.gt}
_CRITERION = re.compile(r"^\s*([a-z_]+)\s*(<=|>=|<|>)\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*$")


@dataclass(frozen=True)
class Criterion:
    """``metric op bound``; a metric the run does not reach (null) fails it."""

    metric: str
    op: str
    bound: float

    @classmethod
    def parse(cls, text: str) -> Criterion:
        m = _CRITERION.match(text)
        if not m:
            raise ConfigError(f"--criterion {text!r}: expected METRIC<=VALUE (or >=, <, >), e.g. "
                              f"speed_drop_rpm<=60")
        if m[1] not in METRIC_KEYS:
            raise ConfigError(f"--criterion {text!r}: unknown metric {m[1]!r} "
                              f"(known: {', '.join(METRIC_KEYS)})")
        return cls(m[1], m[2], float(m[3]))

    def __str__(self) -> str:
        return f"{self.metric} {self.op} {self.bound:g}"

    def holds(self, metrics: dict[str, float | None]) -> bool:
        v = metrics.get(self.metric)
        return v is not None and _OPS[self.op](v, self.bound)

    @property
    def worse_is_larger(self) -> bool:
        return self.op in ("<=", "<")


def default_criteria(scenario: Scenario) -> tuple[Criterion, ...]:
    """What "within its band" means when the user states nothing: after a load step the speed is back
    within the recovery band (±10 rpm, hil.analysis.metrics) within 0.5 s; after a speed step the
    overshoot stays within 10 %."""
    out = []
    if scenario.metrics.load_step_t is not None:
        out.append(Criterion("recovery_time_s", "<=", 0.5))
    if scenario.metrics.speed_step_t is not None:
        out.append(Criterion("overshoot_pct", "<=", 10.0))
    return tuple(out)


@dataclass(frozen=True)
class SweepJob:
    """Everything a worker needs; rows come out in (sample, controller, gain set) order."""

    scenario: Scenario
    plant: PlantConfig  # the nominal plant: what the controllers and the current loop are tuned to
    controllers: tuple[str, ...]
    gains: tuple[tuple[str, GainSet], ...]
    params: tuple[tuple[Param, Dist], ...]
    seed: int
    criteria: tuple[Criterion, ...]

    @property
    def runs_per_sample(self) -> int:
        return len(self.controllers) * len(self.gains)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(p.name for p, _ in self.params)


def sample_values(job: SweepJob, index: int) -> list[float]:
    """Sample ``index``'s parameter values: one draw per distribution from the sample's own generator."""
    rng = sample_rng(job.seed, index)
    return [d.draw(rng) for _, d in job.params]


def verdict(job: SweepJob, metrics: dict[str, float | None]) -> tuple[str, str]:
    failed = [str(c) for c in job.criteria if not c.holds(metrics)]
    return ("fail", "; ".join(f"not {f}" for f in failed)) if failed else ("pass", "")


def run_sample(job: SweepJob, index: int) -> list[dict[str, Any]]:
    """The rows of sample ``index``: one per controller x gain set."""
    values = sample_values(job, index)
    base = {"sample": index, **dict(zip(job.param_names, values))}
    try:
        drawn = [(p, v) for (p, _), v in zip(job.params, values)]
        true_plant, scenario = apply(drawn, job.plant, job.scenario)
        plant = plant_inputs(scenario, true_plant, nominal_cfg=job.plant)
        failure = "" if plant is not None else "the compiled lock-step path does not apply to this scenario"
    except ConfigError as exc:
        plant, failure = None, f"invalid parameters: {exc}"
    rows = []
    for controller in job.controllers:
        for gains_name, gains in job.gains:
            row = {**base, "controller": controller, "gains": gains_name, **dict.fromkeys(METRIC_KEYS)}
            if plant is None:
                row["verdict"], row["reason"] = "error", failure
            else:
                row.update(_run(job, scenario, plant, controller, gains))
            rows.append(row)
    return rows


def _run(job: SweepJob, scenario: Scenario, plant: LockstepInputs, controller: str,
         gains: GainSet) -> dict[str, Any]:
    inp = with_controller(plant, controller, gains, job.plant)
    if inp is None:
        return {"verdict": "error", "reason": f"the compiled lock-step path does not know {controller}"}
    try:
        signals = run_checked(inp)
    except HilError as exc:
        return {"verdict": "error", "reason": str(exc)}
    metrics = compute_metrics(signals, scenario, has_observer=has_observer(controller))
    state, reason = verdict(job, metrics)
    return {**metrics, "verdict": state, "reason": reason}


def run_chunk(job: SweepJob, indices: Sequence[int]) -> list[dict[str, Any]]:
    """The rows of the given samples, in order (what a worker process or a Dask task runs)."""
    return [row for i in indices for row in run_sample(job, i)]
