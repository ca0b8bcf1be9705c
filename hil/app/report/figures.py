"""The report's figures, as the paper's Figs. 2-6: paper-style gains on the left, fair on the right, every
controller overlaid in its registered colour (PNG, headless)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hil.app.report.common import SET_LABEL, SETS, ReportData, load_step_text, param_change_text
from hil.control import get, has_observer

IQ_ZOOM_S = (0.60, 0.65)  # no-load steady state at 3000 rpm in paper-current: where sign() chatters
FIGURES = (  # file, scenario, kind
    ("fig2_speed_step.png", "paper-speed-step", "speed"),
    ("fig3_load_step.png", "paper-load-step", "speed_zoom"),
    ("fig4_param_variation.png", "paper-param-variation", "speed_param"),
    ("fig5_iq.png", "paper-current", "iq"),
    ("fig6_disturbance.png", "paper-observer", "disturbance"),
)


def figure_title(scenario_name: str, kind: str) -> str:
    """The title of a figure, its numbers taken from the scenario (and the plant config) it shows."""
    from hil.config import load_plant_config, load_scenario

    sc = load_scenario(scenario_name)
    if kind == "speed":
        return f"Fig. 2 - speed step 0 -> {sc.speed_ref[-1].rpm:g} rpm"
    step_t = sc.metrics.load_step_t
    load = load_step_text(sc, step_t) if step_t is not None else "load step"
    if kind == "speed_zoom":
        return f"Fig. 3 - {load} load step at {sc.speed_ref[-1].rpm:g} rpm"
    if kind == "speed_param":
        return (f"Fig. 4 - parameter variation ({param_change_text(sc, load_plant_config())}; "
                f"{load} at {step_t:g} s)")
    if kind == "iq":
        return "Fig. 5 - q-axis current"
    return "Fig. 6 - disturbance torque: estimate vs true"


def make_figures(out_dir: Path, d: ReportData) -> list[tuple[str, str]]:
    """Write every figure whose scenario was run; return (file name, title) of each."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    made = []
    for fname, scen, kind in FIGURES:
        if scen not in d.scenarios:
            continue
        ctrls = [c for c in d.controllers if kind != "disturbance" or has_observer(c)]
        if not ctrls:
            continue
        title = figure_title(scen, kind)
        rows = 2 if kind in ("iq", "disturbance") else 1
        fig, axes = plt.subplots(rows, len(SETS), figsize=(6.2 * len(SETS), 3.6 * rows), squeeze=False,
                                 sharey="row" if rows == 2 else False)
        for col, set_name in enumerate(SETS):
            runs = {c: d.signals(set_name, scen, c) for c in ctrls}
            runs = {c: s for c, s in runs.items() if s is not None}
            for ctrl, s in runs.items():
                _plot_run(axes, col, kind, ctrl, s)
            _dress(axes, col, kind, set_name, list(runs.values()))
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(out_dir / fname, dpi=110)
        plt.close(fig)
        made.append((fname, title))
    return made


def _plot_run(axes: Any, col: int, kind: str, ctrl: str, s: dict) -> None:
    ax, t = axes[0][col], s["t"]
    lab, color = get(ctrl).label, get(ctrl).color
    if kind.startswith("speed"):
        ax.plot(t, s["speed"], color=color, lw=1.1, label=lab)
    elif kind == "iq":
        ax.plot(t, s["iq"], color=color, lw=0.9, label=lab)
        sel = (t >= IQ_ZOOM_S[0]) & (t < IQ_ZOOM_S[1])
        axes[1][col].plot(t[sel], s["iq"][sel], color=color, lw=0.9, label=lab)
    elif kind == "disturbance":
        for a_, sel in ((ax, slice(None)), (axes[1][col], (t >= 0.98) & (t < 1.08))):
            a_.plot(t[sel], s["d_true"][sel], color="k", lw=1.2, label="true (load + friction)")
            a_.plot(t[sel], s["d_hat"][sel], color=color, lw=1.1, ls="--", label=f"{lab} estimate J0*d_hat")


def _dress(axes: Any, col: int, kind: str, set_name: str, runs: list[dict]) -> None:
    """Reference line, limits, labels, grid and legend of one column."""
    ax = axes[0][col]
    first = runs[0] if runs else None
    if kind.startswith("speed"):
        if first is not None:
            ax.plot(first["t"], first["speed_ref"], color="k", lw=0.8, ls=":", label="reference")
        ax.set_ylabel("speed [rpm]")
        if kind == "speed_zoom":
            ax.set_xlim(0.95, 1.35)
        elif kind == "speed_param":
            ax.set_xlim(0.4, 2.0)
        if kind != "speed" and first is not None:
            ref = first["speed_ref"][-1]
            lo = min(np.min(s["speed"][len(first["t"]) // 4:]) for s in runs)
            ax.set_ylim(lo - 0.1 * (ref - lo) - 2, ref + 0.4 * (ref - lo) + 2)
        ax.set_xlabel("time [s]")
    else:
        zoom = axes[1][col]
        if kind == "iq":
            ax.set_ylabel("iq [A]")
            zoom.set_ylabel(f"iq [A], {IQ_ZOOM_S[0]:g}-{IQ_ZOOM_S[1]:g} s (no load)")
        else:
            ax.set_ylabel("torque [N*m]")
            zoom.set_ylabel("torque [N*m], around the step")
        zoom.set_xlabel("time [s]")
        zoom.grid(alpha=0.3)
    ax.set_title(f"{SET_LABEL[set_name]} gains")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
