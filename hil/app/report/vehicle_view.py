"""The vehicle section's table and figures (:mod:`.vehicle` runs and judges): one row per scenario x controller,
one figure per scenario with every controller overlaid, the envelope-limited time shaded."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hil.app.report.vehicle import CYCLE_CATCH_UP_S, VEHICLE_BOUND_RPM, VEHICLE_CATCH_UP_S, scenario_for
from hil.control import get


def _error_cell(row: dict) -> str:
    if "max_error_rpm" in row:
        return (f"max {row['max_error_rpm']:.1f} rpm where the envelope allows, "
                f"{row['off_ideal_pct']:.2f} % off the ideal where it limits")
    return f"rms {row['speed_rms_error_kmh']:.2f}, max {row['speed_max_error_kmh']:.2f} km/h"


def _stretch(row: dict, duration_s: float) -> str:
    if row["window_s"] is None:
        return f"0-{duration_s:g} s"
    a, b = row["window_s"]
    return f"{a:g}-{b:g} s of the cycle"


def section(rows: dict, controllers: tuple[str, ...], figures: list[tuple[str, str]], full_cycles: bool,
            set_name: str) -> list[str]:
    """Markdown of the section; ``rows``: {(scenario, controller): judged row}."""
    failed = [(s, c, r) for (s, c), r in rows.items() if not r["pass"]]
    verdict = (f"**All {len(rows)} runs pass.**" if not failed else
               f"**{len(failed)} of {len(rows)} runs FAIL:** "
               + "; ".join(f"{s} / {get(c).label}: {r['why']}" for s, c, r in failed) + ".")
    out = ["## 8. The car attached: every controller on every vehicle scenario and drive cycle\n",
           f"{set_name} gains; drive cycles "
           + ("whole (`hil report --cycle-excerpts`: one demanding excerpt of each)." if full_cycles else
              "as one excerpt each, from a standstill through the cycle's most demanding part "
              "(`--cycle-excerpts`; without it the whole cycles).")
           + " A sample is *envelope-limited* when the ideal drive of the same reference is (it follows the "
           "reference exactly unless that needs more torque than the envelope every controller clamps to; "
           "`hil/analysis/ideal.py`). Verdict: `vehicle-*` within "
           f"{VEHICLE_BOUND_RPM:g} rpm after the first second wherever the envelope allows (and "
           f"{VEHICLE_CATCH_UP_S:g} s after a limited stretch), within 2 % of the ideal where it limits; `cycle-*` "
           f"outside the ±2 km/h, ±1 s band only while the envelope limits (and {CYCLE_CATCH_UP_S:g} s after).\n",
           verdict + "\n",
           "| scenario | stretch | controller | tracking error | time outside band [s] | envelope-limited [s] "
           "| verdict |", "|---|---|---|---|---|---|---|"]
    for (scen, ctrl), row in rows.items():
        outside = row.get("time_outside_tolerance_s")
        out.append(f"| {scen} | {_stretch(row, scenario_for(scen, full_cycles).duration_s)} | {get(ctrl).label} | "
                   f"{_error_cell(row)} | {'—' if outside is None else f'{outside:.2f}'} | "
                   f"{row['envelope_limited_s']:.2f} | {'pass' if row['pass'] else '**FAIL**: ' + row['why']} |")
    out.append("")
    out += [f"![{title}]({fname})\n" for fname, title in figures]
    return out


def make_figures(out_dir: Path, runs: dict, scenarios: list[str], controllers: tuple[str, ...],
                 full_cycles: bool) -> list[tuple[str, str]]:
    """One PNG per scenario: speed against its reference (cycles: the tolerance band), the error below."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    made = []
    for scen in scenarios:
        sigs = {c: runs[(scen, c)][1] for c in controllers if (scen, c) in runs}
        if not sigs:
            continue
        sc = scenario_for(scen, full_cycles)
        step = max(1, len(next(iter(sigs.values()))["t"]) // 200_000)  # a whole cycle: every n-th sample
        sigs = {c: {k: (v[::step] if np.ndim(v) else v) for k, v in s.items()} for c, s in sigs.items()}
        fig, (ax, err) = plt.subplots(2, 1, figsize=(11, 6.4), sharex=True, height_ratios=(2, 1))
        (_cycle_axes if sc.cycle is not None else _vehicle_axes)(ax, err, sc, sigs)
        for a in (ax, err):
            _shade_limited(a, next(iter(sigs.values())))
            a.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        err.set_xlabel("time [s]" if sc.cycle is None else "cycle time [s]")
        title = f"{scen}: every controller" + (f", cycle {sc.cycle_start_s:g}-{sc.cycle_start_s + sc.duration_s:g} s"
                                               if sc.cycle is not None else "")
        fig.suptitle(title + " (shaded: envelope-limited)")
        fig.tight_layout()
        fname = f"fig_vehicle_{scen}.png"
        fig.savefig(out_dir / fname, dpi=100)
        plt.close(fig)
        made.append((fname, title))
    return made


def _vehicle_axes(ax: Any, err: Any, sc: Any, sigs: dict) -> None:
    first = next(iter(sigs.values()))
    ax.plot(first["t"], first["speed_ref"], color="k", lw=0.8, ls=":", label="reference")
    ax.plot(first["t"], first["ideal"], color="0.5", lw=1.4, ls="--", label="envelope-limited ideal")
    for ctrl, s in sigs.items():
        ax.plot(s["t"], s["speed"], color=get(ctrl).color, lw=1.0, label=get(ctrl).label)
        err.plot(s["t"], s["speed"] - s["speed_ref"], color=get(ctrl).color, lw=0.9)
    for y in (-VEHICLE_BOUND_RPM, VEHICLE_BOUND_RPM):
        err.axhline(y, color="r", lw=0.8, ls="--")
    err.set_ylim(-4 * VEHICLE_BOUND_RPM, 4 * VEHICLE_BOUND_RPM)
    ax.set_ylabel("motor speed [rpm]")
    err.set_ylabel("speed - reference [rpm]")


def _cycle_axes(ax: Any, err: Any, sc: Any, sigs: dict) -> None:
    from hil.config import load_plant_config
    from hil.cycles import scenario_cycle, tolerance_band, vehicle_kmh

    cfg = load_plant_config()
    cycle = scenario_cycle(sc, cfg)
    first = next(iter(sigs.values()))
    tc = first["t"] + sc.cycle_start_s
    lo, hi = tolerance_band(cycle, tc)
    ax.fill_between(tc, lo, hi, color="0.85", label="tolerance band (±2 km/h, ±1 s)")
    ax.plot(tc, cycle.speed_at(tc), color="k", lw=0.8, ls=":", label=f"cycle {sc.cycle}")
    for ctrl, s in sigs.items():
        kmh = vehicle_kmh(s["speed"], cfg)
        ax.plot(tc, kmh, color=get(ctrl).color, lw=1.0, label=get(ctrl).label)
        err.plot(tc, kmh - cycle.speed_at(tc), color=get(ctrl).color, lw=0.9)
    err.axhline(0.0, color="k", lw=0.6)
    ax.set_ylabel("vehicle speed [km/h]")
    err.set_ylabel("speed - cycle [km/h]")


def _shade_limited(ax: Any, s: dict) -> None:
    """Shade the envelope-limited stretches of one run (the controllers' differ by a few cycles at most)."""
    lim = s["limited"] > 0.5
    if not lim.any():
        return
    t = s["t"] + float(s["t0"])  # cycle time for a cycle's excerpt
    edges = np.flatnonzero(np.diff(np.r_[0, lim.astype(int), 0]))
    x0 = ax.get_xlim()  # keep the data's limits
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[b - 1], color="orange", alpha=0.25, lw=0)
    ax.set_xlim(x0)
