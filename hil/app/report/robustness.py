"""The report's robustness section: the ``paper-robustness`` sweep preset (true machine drifted from the
nominal one: J ±50 %, Rs ±50 %, flux ±10 %; load step 0-60 N·m; speed-sensor noise) for every controller
in both gain sets, as distributions side by side, so the paper's robustness claim is answered as a
distribution rather than by one run per scenario.

The report runs :data:`REPORT_SAMPLES` samples (a small default, to keep ``hil report`` within a few
seconds on two cores); ``hil sweep --preset paper-robustness`` runs the preset's full count.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

REPORT_SAMPLES = 48
PRESET = "paper-robustness"
SHOWN = (("speed_drop_rpm", "speed drop [rpm]"), ("recovery_time_s", "recovery [s]"))


def report_section(out_dir: Path, scenarios: Sequence[str], controllers: Sequence[str],
                   workers: int | None = None) -> tuple[str, dict[str, Any] | None]:
    """What ``hil report`` adds: the section and its summary, or nothing when the report does not run
    the preset's scenario (a reduced report)."""
    from hil.app.sweep.preset import load_preset

    if load_preset(PRESET).scenario not in scenarios:
        return "", None
    return robustness_section(out_dir, controllers, workers=workers)


def robustness_section(out_dir: Path, controllers: Sequence[str], samples: int = REPORT_SAMPLES,
                       workers: int | None = None) -> tuple[str, dict[str, Any]]:
    """(markdown, summary) of the preset's sweep; writes ``out_dir/robustness.png``."""
    from hil.app.sweep import build_job, run_sweep
    from hil.app.sweep.preset import load_preset, preset_scenario
    from hil.config import gain_set, load_plant_config

    preset = load_preset(PRESET)
    job = build_job(preset_scenario(preset), load_plant_config(), [c for c in preset.controllers
                                                                     if c in controllers],
                    [gain_set(g) for g in preset.gains], preset.vary, preset.seed, preset.criteria)
    result = run_sweep(job, samples, workers=workers, progress=False)
    figure = _figure(out_dir / "robustness.png", result.rows, job)
    return _markdown(result.summary, figure.name, samples, preset.samples), result.summary


def _figure(path: Path, rows: list[dict[str, Any]], job: Any) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SHOWN), figsize=(5.2 * len(SHOWN), 3.4), squeeze=False)
    for ax, (key, label) in zip(axes[0], SHOWN):
        data, names, colours = [], [], []
        for c in job.controllers:
            for i, (g, _) in enumerate(job.gains):
                vals = [r[key] for r in rows
                        if r["controller"] == c and r["gains"] == g and r[key] is not None]
                data.append(np.array(vals, dtype=float) if vals else np.array([np.nan]))
                names.append(f"{c}\n{g}")
                colours.append(("tab:blue", "tab:orange", "tab:green")[i % 3])
        box = ax.boxplot(data, patch_artist=True, whis=(5, 95), showfliers=True, flierprops={"ms": 2})
        for patch, colour in zip(box["boxes"], colours):
            patch.set_facecolor(colour)
            patch.set_alpha(0.6)
        ax.set_xticks(range(1, len(names) + 1), names, fontsize=7)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{job.scenario.name} over the paper-robustness drift (boxes p25-p75, whiskers p5-p95)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _markdown(s: dict[str, Any], figure: str, samples: int, full: int) -> str:
    params = ", ".join(f"`{k}={v}`" for k, v in s["parameters"].items())
    lines = [
        "## Robustness as a distribution (`hil sweep --preset paper-robustness`)", "",
        f"{samples} samples (seed {s['seed']}; the preset's full run: {full}) of `{s['scenario']}` over "
        f"{params}. Plant parameters drift the true machine only: every controller and the current loop keep "
        f"the nominal model. Criterion: {', '.join(s['criteria'])} (outside = not met or never reached).", "",
        "| controller | gains | speed drop p50 / p95 / max [rpm] | recovery p50 / p95 [s] | outside | "
        "worst case (by the criterion's metric) |",
        "|---|---|---|---|---|---|"]
    for g in s["groups"]:
        d = g["metrics"].get("speed_drop_rpm", {})
        r = g["metrics"].get("recovery_time_s", {})
        w = g.get("worst", {})
        at = ", ".join(f"{k.split('.')[-1]}={v:.3g}" for k, v in w.get("parameters", {}).items())
        value = "never" if w.get("value") is None else f"{w['value']:.3g} s"
        lines.append(f"| {g['controller']} | {g['gains']} | {_f(d.get('p50'))} / {_f(d.get('p95'))} / "
                     f"{_f(d.get('p100'))} | {_f(r.get('p50'), 3)} / {_f(r.get('p95'), 3)} | "
                     f"{g['outside_criteria']}/{g['runs']} | {value} at {at} |")
    lines += ["", f"![robustness]({figure})", ""]
    return "\n".join(lines)


def _f(v: float | None, digits: int = 1) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"
