"""A sweep's figures (matplotlib, headless Agg): per metric, its histogram for each controller and gain set
side by side (``hist_METRIC.png``); per parameter, every metric against it, one colour per controller and
gain set (``vs_PARAM.png``). Metrics no run reaches are left out."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.analysis.metrics import METRIC_KEYS
from hil.app.sweep.job import SweepJob


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_")


def _values(rows: Sequence[dict[str, Any]], key: str, controller: str, gains: str,
            x: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    sel = [r for r in rows if r["controller"] == controller and r["gains"] == gains and r[key] is not None]
    y = np.array([r[key] for r in sel], dtype=float)
    xs = np.array([r[x] for r in sel], dtype=float) if x else np.zeros(0)
    return y, xs


def draw(out_dir: Path, rows: Sequence[dict[str, Any]], job: SweepJob) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    groups = [(c, g) for c in job.controllers for g, _ in job.gains]
    metrics = [k for k in METRIC_KEYS if any(r[k] is not None for r in rows)]
    written = []
    for key in metrics:
        fig, axes = plt.subplots(1, len(groups), figsize=(3.2 * len(groups), 2.8), sharex=True, squeeze=False)
        for ax, (c, g) in zip(axes[0], groups):
            y, _ = _values(rows, key, c, g)
            if len(y):
                ax.hist(y, bins=min(40, max(5, len(y) // 5)), color="tab:blue")
            ax.set_title(f"{c} ({g})", fontsize=9)
            ax.set_xlabel(key, fontsize=8)
        axes[0][0].set_ylabel("runs")
        n = len(rows) // max(1, len(groups))
        fig.suptitle(f"{job.scenario.name}: {key} over {n} samples", fontsize=10)
        fig.tight_layout()
        written.append(_save(fig, out_dir / f"hist_{_safe(key)}.png", plt))
    for name in job.param_names:
        fig, axes = plt.subplots(len(metrics) or 1, 1, figsize=(6.4, 2.2 * max(1, len(metrics))), sharex=True,
                                 squeeze=False)
        for ax, key in zip(axes[:, 0], metrics):
            for c, g in groups:
                y, x = _values(rows, key, c, g, name)
                ax.plot(x, y, ".", ms=3, label=f"{c} ({g})")
            ax.set_ylabel(key, fontsize=8)
        axes[-1, 0].set_xlabel(name)
        if metrics:
            axes[0, 0].legend(fontsize=7, ncol=2)
        fig.tight_layout()
        written.append(_save(fig, out_dir / f"vs_{_safe(name)}.png", plt))
    return written


def _save(fig: Any, path: Path, plt: Any) -> Path:
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)
    return path
