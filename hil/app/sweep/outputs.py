"""A sweep's outputs: the Parquet table (one row per run), the JSON summary, the figures.

Table columns: ``sample``, one column per varied parameter (its config name), ``controller``, ``gains``,
every metric of :data:`hil.analysis.metrics.METRIC_KEYS` (null where the run does not reach it), ``verdict``
(``pass`` | ``fail`` | ``error``) and ``reason`` (the criteria not met, or the error).

Summary, per controller and gain set: the number of runs, per metric its percentiles (p0, p5, p25, p50,
p75, p95, p100 over the runs that reach it) and how many runs do not reach it, the worst case (by the
first criterion's metric) with its sample's parameters, and how many runs are outside the criteria.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.analysis.metrics import METRIC_KEYS
from hil.app.sweep.job import SweepJob

PERCENTILES = (0, 5, 25, 50, 75, 95, 100)


def table(rows: Sequence[dict[str, Any]], job: SweepJob) -> Any:
    """The rows as a pyarrow Table with a fixed schema (the same on every engine)."""
    import pyarrow as pa

    fields = [pa.field("sample", pa.int64())]
    fields += [pa.field(name, pa.float64()) for name in job.param_names]
    fields += [pa.field("controller", pa.string()), pa.field("gains", pa.string())]
    fields += [pa.field(name, pa.float64()) for name in METRIC_KEYS]
    fields += [pa.field("verdict", pa.string()), pa.field("reason", pa.string())]
    schema = pa.schema(fields)
    return pa.Table.from_pylist([{f.name: r.get(f.name) for f in schema} for r in rows], schema=schema)


def groups(job: SweepJob) -> list[tuple[str, str]]:
    return [(c, g) for c in job.controllers for g, _ in job.gains]


def summary(rows: Sequence[dict[str, Any]], job: SweepJob, n_samples: int) -> dict[str, Any]:
    """The JSON summary (see the module docstring)."""
    crit = job.criteria[0] if job.criteria else None
    out: dict[str, Any] = {
        "scenario": job.scenario.name, "samples": n_samples, "seed": job.seed,
        "parameters": {p.name: d.text for p, d in job.params},
        "criteria": [str(c) for c in job.criteria], "groups": []}
    for controller, gains in groups(job):
        sel = [r for r in rows if r["controller"] == controller and r["gains"] == gains]
        g: dict[str, Any] = {"controller": controller, "gains": gains, "runs": len(sel),
                             "outside_criteria": sum(r["verdict"] != "pass" for r in sel),
                             "errors": sum(r["verdict"] == "error" for r in sel), "metrics": {}}
        for key in METRIC_KEYS:
            vals = np.array([r[key] for r in sel if r[key] is not None], dtype=float)
            if len(vals):
                pct = np.percentile(vals, PERCENTILES)
                g["metrics"][key] = {**{f"p{p}": _num(v) for p, v in zip(PERCENTILES, pct)},
                                     "not_reached": len(sel) - len(vals)}
        if crit is not None and sel:
            g["worst"] = _worst(sel, crit.metric, crit.worse_is_larger, job)
        out["groups"].append(g)
    return out


def _num(v: float) -> float | None:
    return None if not math.isfinite(v) else round(float(v), 6)


def _worst(sel: list[dict[str, Any]], metric: str, larger: bool, job: SweepJob) -> dict[str, Any]:
    """The run worst by ``metric`` (a run that does not reach it is worse than any that does)."""
    def badness(r: dict[str, Any]) -> tuple[int, float]:
        v = r[metric]
        return (1, 0.0) if v is None else (0, v if larger else -v)

    r = max(sel, key=badness)
    return {"by": metric, "sample": r["sample"], "value": r[metric], "verdict": r["verdict"],
            "reason": r["reason"], "parameters": {n: r[n] for n in job.param_names}}


def write(out_dir: Path, rows: Sequence[dict[str, Any]], job: SweepJob,
          summ: dict[str, Any]) -> dict[str, str]:
    """DIR/sweep.parquet, DIR/summary.json, DIR/figures/*.png; each written to a temporary name and
    renamed, so a file that exists is complete. Returns what was written."""
    import pyarrow.parquet as pq

    from hil.app.sweep.figures import draw

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"table": out_dir / "sweep.parquet", "summary": out_dir / "summary.json"}
    tmp = paths["table"].with_suffix(".parquet.tmp")
    pq.write_table(table(rows, job), tmp)
    os.replace(tmp, paths["table"])
    tmp = paths["summary"].with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summ, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, paths["summary"])
    figures = draw(out_dir / "figures", rows, job)
    return {**{k: str(v) for k, v in paths.items()}, "figures": str(out_dir / "figures"),
            "figure_count": str(len(figures))}
