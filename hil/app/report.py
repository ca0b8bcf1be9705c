"""`hil report`: every paper scenario x every controller x both gain sets -> report.md, report.json, figures.

This module has two halves: small physics helpers that the report (and ``tools/tune_fair.py``) state
numbers from — the torque envelope of the drive and the rise-time limit it implies — and
:func:`write_report`, which runs the simulations and writes the files.
"""

from __future__ import annotations

import functools
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hil.config import PlantConfig
from hil.control import has_observer

RAD_S_PER_RPM = math.pi / 30.0


# --------------------------------------------------------------------------------- torque envelope
def max_iq_a(w_mech: float, cfg: PlantConfig) -> float:
    """Largest steady iq [A] at shaft speed ``w_mech`` [rad/s] with id = 0.

    Limits: the peak current I_max and the voltage circle |v| <= Vdc/sqrt(3) with the steady dq voltage
    equations at id = 0: vd = -we*Lq*iq, vq = Rs*iq + we*flux. 0 above the no-load speed.
    """
    m, inv = cfg.motor, cfg.inverter
    we = m.pole_pairs * abs(w_mech)
    v = inv.v_max
    a = (we * m.lq_h) ** 2 + m.rs_ohm**2
    b = 2.0 * m.rs_ohm * we * m.flux_wb
    c = (we * m.flux_wb) ** 2 - v * v
    if c >= 0.0:
        return 0.0
    iq_v = (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    return min(inv.i_max_a, iq_v)


def max_torque_nm(w_mech: float, cfg: PlantConfig) -> float:
    """T_max(w) = Kt * max_iq(w) (id = 0, so no reluctance torque)."""
    return cfg.motor.torque_constant * max_iq_a(w_mech, cfg)


def corner_speed_rpm(cfg: PlantConfig) -> float:
    """Speed above which the voltage limit, not I_max, caps the torque (id = 0)."""
    m, inv = cfg.motor, cfg.inverter
    i = inv.i_max_a
    # (we*Lq*I)^2 + (Rs*I + we*flux)^2 = V^2  -> quadratic in we
    a = (m.lq_h * i) ** 2 + m.flux_wb**2
    b = 2.0 * m.rs_ohm * i * m.flux_wb
    c = (m.rs_ohm * i) ** 2 - inv.v_max**2
    if c >= 0.0:
        return 0.0
    we = (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    return we / m.pole_pairs / RAD_S_PER_RPM


def vdc_needed_v(torque_nm: float, speed_rpm: float, cfg: PlantConfig) -> float:
    """DC-link voltage for ``torque_nm`` at ``speed_rpm`` with id = 0 in the linear SVPWM range."""
    m = cfg.motor
    iq = torque_nm / m.torque_constant
    we = m.pole_pairs * speed_rpm * RAD_S_PER_RPM
    return math.sqrt(3.0) * math.hypot(we * m.lq_h * iq, m.rs_ohm * iq + we * m.flux_wb)


def envelope_time_s(inertia: float, friction: float, t_max: Callable[[float], float], w0: float,
                    w1: float, breakpoints: tuple[float, ...] = ()) -> float:
    """Time to go from w0 to w1 [rad/s] on J dw/dt = T_max(w) - B w (w rising monotonically).

    Integrated exactly as t = integral of J dw / (T_max(w) - B w) (adaptive quadrature, with the
    envelope's corners as breakpoints); ``inf`` if the net torque reaches zero before w1.
    """
    from scipy.integrate import quad

    if w1 <= w0:
        return 0.0
    net_end = t_max(w1) - friction * w1
    if net_end <= 0.0:
        return math.inf
    pts = [p for p in breakpoints if w0 < p < w1]
    val, _err = quad(lambda w: inertia / (t_max(w) - friction * w), w0, w1, points=pts or None,
                     limit=400, epsabs=1e-12, epsrel=1e-10)
    return float(val)


def envelope_rise_time_s(cfg: PlantConfig, target_rpm: float, lo: float = 0.1, hi: float = 0.9,
                         start_rpm: float = 0.0) -> float:
    """The torque-envelope limit of the 10-90 % rise time of a speed step start_rpm -> target_rpm."""
    w_s, w_t = start_rpm * RAD_S_PER_RPM, target_rpm * RAD_S_PER_RPM
    w0, w1 = w_s + lo * (w_t - w_s), w_s + hi * (w_t - w_s)
    corner = corner_speed_rpm(cfg) * RAD_S_PER_RPM
    return envelope_time_s(cfg.mechanics.inertia_kgm2, cfg.mechanics.friction_nms_per_rad,
                           lambda w: max_torque_nm(w, cfg), w0, w1, (corner,))


# ------------------------------------------------------------------------------------- quantisation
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



# ------------------------------------------------------------------------------------------- report
SETS = ("paper", "fair")
SET_LABEL = {"paper": "paper-style", "fair": "fair (Ms <= 1.6)"}
CTRL_LABEL = {"pi": "PI", "smc-sign": "SMC (sign)", "smc-sat": "SMC (sat)", "smc-smdo": "SMC-SMDO"}
CTRL_COLOR = {"pi": "tab:blue", "smc-sign": "tab:orange", "smc-sat": "tab:green", "smc-smdo": "tab:red"}
PAPER_TABLE2_FILE = "paper_table2.yaml"
#: signals kept from each run for the figures (the rest is summarised by the metrics)
FIGURE_SIGNALS = ("t", "speed", "speed_ref", "iq", "iq_ref", "d_hat", "d_true", "sliding", "load_torque")
#: extra rows beyond Table 2: the parameter-variation run (paper Fig. 4)
ROBUSTNESS_ROWS = (
    ("iq_ripple_a", "paper-speed-step", "iq ripple (peak-to-peak, no-load steady state at 3000 rpm)", "A"),
    ("speed_drop_rpm", "paper-param-variation", "Speed drop, 40 N*m step on the drifted machine", "rpm"),
    ("recovery_time_s", "paper-param-variation", "Recovery, drifted machine", "s"),
    ("estimation_error_nm", "paper-param-variation", "Disturbance estimation error, drifted machine",
     "N*m"),
)
IQ_ZOOM_S = (0.60, 0.65)  # no-load steady state at 3000 rpm in paper-current: where sign() chatters
FIGURES = (  # file, scenario, title, kind
    ("fig2_speed_step.png", "paper-speed-step", "Fig. 2 - speed step 0 -> 3000 rpm", "speed"),
    ("fig3_load_step.png", "paper-load-step", "Fig. 3 - 40 N*m load step at 3000 rpm", "speed_zoom"),
    ("fig4_param_variation.png", "paper-param-variation",
     "Fig. 4 - parameter variation (J x2, Rs x1.5, flux -10 % at 1 s; 40 N*m at 1.5 s)", "speed_param"),
    ("fig5_iq.png", "paper-current", "Fig. 5 - q-axis current", "iq"),
    ("fig6_disturbance.png", "paper-observer", "Fig. 6 - disturbance torque: estimate vs true",
     "disturbance"),
)


def load_paper_table2(path: Path | None = None) -> list[dict]:
    """The rows of ``config/paper_table2.yaml`` (None = paper value not known here)."""
    from hil.config import CONFIG_DIR, read_yaml
    from hil.control import CONTROLLERS
    from hil.errors import ConfigError
    from hil.analysis.metrics import METRIC_KEYS

    path = path or CONFIG_DIR / PAPER_TABLE2_FILE
    data = read_yaml(path)
    rows = data.get("rows") if isinstance(data, dict) else None
    if not isinstance(rows, list):
        raise ConfigError(f"{path.name}: rows: expected a list")
    out = []
    for i, row in enumerate(rows):
        where = f"{path.name}: rows.{i}"
        if not isinstance(row, dict) or row.get("metric") not in METRIC_KEYS:
            raise ConfigError(f"{where}.metric: expected one of {', '.join(METRIC_KEYS)}")
        paper = row.get("paper") or {}
        for name, val in paper.items():
            if name not in CONTROLLERS:
                raise ConfigError(f"{where}.paper.{name}: unknown controller")
            if val is not None and not isinstance(val, (int, float)):
                raise ConfigError(f"{where}.paper.{name}: expected a number or null, got {val!r}")
        out.append({"metric": row["metric"], "scenario": str(row.get("scenario", "")),
                    "label": str(row.get("label", row["metric"])), "unit": str(row.get("unit", "")),
                    "paper": {c: paper.get(c) for c in CONTROLLERS}})
    return out


# ----------------------------------------------------------------------------------------- running
@functools.lru_cache(maxsize=None)
def _quantisers() -> tuple[object, str]:
    """The frame quantisers, built once per process (the DBC is parsed once)."""
    return default_quantisers()


def _context() -> tuple[PlantConfig, dict, object, str]:
    """Plant config and gain sets (read from config/ on every call), quantisers (once per process)."""
    from hil.config import gain_set, load_plant_config

    cfg = load_plant_config()
    gains = {name: gain_set(name)[1] for name in SETS}
    q, label = _quantisers()
    return cfg, gains, q, label


def _run_job(job: tuple[str, str, str]) -> tuple[tuple[str, str, str], dict, dict, float]:
    from hil.config import load_scenario
    from hil.analysis.metrics import compute_metrics
    from hil.app.sim import simulate

    set_name, scen_name, ctrl = job
    cfg, gains, q, _label = _context()
    scenario = load_scenario(scen_name)
    t0 = time.perf_counter()
    sig = simulate(scenario, ctrl, gains[set_name], cfg, q)
    elapsed = time.perf_counter() - t0
    metrics = compute_metrics(sig, scenario, has_observer=has_observer(ctrl))
    keep = {k: np.asarray(sig[k], dtype=np.float64) for k in FIGURE_SIGNALS if k in sig}
    return job, metrics, keep, elapsed


def _run_all(jobs: list[tuple[str, str, str]], workers: int, progress: bool) -> dict:
    results: dict = {}
    t0 = time.perf_counter()

    def note(i: int, job: tuple[str, str, str], elapsed: float) -> None:
        if progress:
            print(f"[{time.perf_counter() - t0:6.1f} s] {i:3d}/{len(jobs)}  {job[0]:5s} {job[1]:22s} "
                  f"{job[2]:8s} ({elapsed:.2f} s)", flush=True)

    if workers <= 1:
        for i, job in enumerate(jobs, 1):
            key, metrics, sig, el = _run_job(job)
            results[key] = (metrics, sig, el)
            note(i, key, el)
        return results
    import multiprocessing as mp

    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    with ctx.Pool(workers) as pool:
        for i, (key, metrics, sig, el) in enumerate(pool.imap_unordered(_run_job, jobs), 1):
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
            out[set_name][ctrl] = {"ms": _num(ms), "ms_freq_rad_s": _num(w_ms),
                                   "ms_speed_break": _num(ms_speed),
                                   "gain_margin": _num(mg.get("gain_margin")),
                                   "phase_margin_deg": _num(mg.get("phase_margin_deg")),
                                   "crossover_rad_s": _num(mg.get("crossover_w")),
                                   "stable": bool(lp.stable),
                                   "linear_part_only": ctrl == "smc-sign"}
    return out


def _num(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def physics_facts(cfg: PlantConfig, target_rpm: float) -> dict:
    """The numbers the 'where we differ' section states, all computed from the plant config."""
    from scipy.optimize import brentq

    m, mech, inv = cfg.motor, cfg.mechanics, cfg.inverter
    rated_w = m.rated_speed_rpm * RAD_S_PER_RPM
    t_rated = max_torque_nm(rated_w, cfg)
    env = envelope_rise_time_s(cfg, target_rpm)

    def rise_with_j(j: float) -> float:
        mech_j = mech.model_copy(update={"inertia_kgm2": j})
        return envelope_rise_time_s(cfg.model_copy(update={"mechanics": mech_j}), target_rpm)

    try:
        j_for_paper = brentq(lambda j: rise_with_j(j) - 0.21, 1e-3, 10.0)
    except ValueError:
        j_for_paper = None
    return {
        "inertia_kgm2": mech.inertia_kgm2, "friction_nms_per_rad": mech.friction_nms_per_rad,
        "vdc_v": inv.vdc_v, "v_max_v": inv.v_max, "i_max_a": inv.i_max_a, "kt_nm_per_a": m.torque_constant,
        "torque_at_i_max_nm": m.torque_constant * inv.i_max_a,
        "corner_speed_rpm": corner_speed_rpm(cfg),
        "max_torque_at_rated_speed_nm": t_rated,
        "rated_torque_nm": m.rated_torque_nm, "rated_speed_rpm": m.rated_speed_rpm,
        "rated_power_w": m.rated_power_w,
        "power_rated_torque_at_rated_speed_w": m.rated_torque_nm * rated_w,
        "vdc_for_rated_torque_at_rated_speed_v": vdc_needed_v(m.rated_torque_nm, m.rated_speed_rpm, cfg),
        "envelope_rise_time_s": env,
        "inertia_for_paper_rise_time_kgm2": j_for_paper,
        "friction_current_at_rated_speed_a": mech.friction_nms_per_rad * rated_w / m.torque_constant,
    }


# ---------------------------------------------------------------------------------------- figures
def _figures(out_dir: Path, runs: dict, sets: tuple[str, ...], controllers: tuple[str, ...],
             scenarios: set[str]) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    made = []
    for fname, scen, title, kind in FIGURES:
        if scen not in scenarios:
            continue
        ctrls = [c for c in controllers if kind != "disturbance" or has_observer(c)]
        if not ctrls:
            continue
        rows = 2 if kind in ("iq", "disturbance") else 1
        fig, axes = plt.subplots(rows, len(sets), figsize=(6.2 * len(sets), 3.6 * rows), squeeze=False,
                                 sharey="row" if kind in ("iq", "disturbance") else False)
        for col, set_name in enumerate(sets):
            ax = axes[0][col]
            for ctrl in ctrls:
                run = runs.get((set_name, scen, ctrl))
                if run is None:
                    continue
                s = run[1]
                t = s["t"]
                lab = CTRL_LABEL[ctrl]
                if kind in ("speed", "speed_zoom", "speed_param"):
                    ax.plot(t, s["speed"], color=CTRL_COLOR[ctrl], lw=1.1, label=lab)
                elif kind == "iq":
                    ax.plot(t, s["iq"], color=CTRL_COLOR[ctrl], lw=0.9, label=lab)
                    zoom = axes[1][col]
                    sel = (t >= IQ_ZOOM_S[0]) & (t < IQ_ZOOM_S[1])
                    zoom.plot(t[sel], s["iq"][sel], color=CTRL_COLOR[ctrl], lw=0.9, label=lab)
                elif kind == "disturbance":
                    for a_, sel in ((ax, slice(None)), (axes[1][col], (t >= 0.98) & (t < 1.08))):
                        a_.plot(t[sel], s["d_true"][sel], color="k", lw=1.2, label="true (load + friction)")
                        a_.plot(t[sel], s["d_hat"][sel], color=CTRL_COLOR[ctrl], lw=1.1, ls="--",
                                label=f"{lab} estimate J0*d_hat")
            first = next((runs[(set_name, scen, c)][1] for c in ctrls if (set_name, scen, c) in runs), None)
            if first is not None and kind.startswith("speed"):
                ax.plot(first["t"], first["speed_ref"], color="k", lw=0.8, ls=":", label="reference")
            if kind == "speed_zoom":
                ax.set_xlim(0.95, 1.35)
            elif kind == "speed_param":
                ax.set_xlim(0.4, 2.0)
            if kind.startswith("speed"):
                ax.set_ylabel("speed [rpm]")
                if kind != "speed":
                    ref = first["speed_ref"][-1] if first is not None else 3000.0
                    lo = min(np.min(runs[(set_name, scen, c)][1]["speed"][len(first["t"]) // 4:])
                             for c in ctrls if (set_name, scen, c) in runs) if first is not None else ref - 50
                    ax.set_ylim(lo - 0.1 * (ref - lo) - 2, ref + 0.4 * (ref - lo) + 2)
            elif kind == "iq":
                ax.set_ylabel("iq [A]")
                axes[1][col].set_ylabel(f"iq [A], {IQ_ZOOM_S[0]:g}-{IQ_ZOOM_S[1]:g} s (no load)")
                axes[1][col].set_xlabel("time [s]")
                axes[1][col].grid(alpha=0.3)
            else:
                ax.set_ylabel("torque [N*m]")
                axes[1][col].set_ylabel("torque [N*m], around the step")
                axes[1][col].set_xlabel("time [s]")
                axes[1][col].grid(alpha=0.3)
            ax.set_title(f"{SET_LABEL[set_name]} gains")
            ax.grid(alpha=0.3)
            if rows == 1:
                ax.set_xlabel("time [s]")
            ax.legend(fontsize=8, loc="best")
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(out_dir / fname, dpi=110)
        plt.close(fig)
        made.append((fname, title))
    return made


# ----------------------------------------------------------------------------------------- writing
def _fmt(v: float | None, unit: str = "") -> str:
    if v is None:
        return "—"
    if unit in ("s",):
        return f"{v:.3f}"
    if unit in ("rpm", "%"):
        return f"{v:.1f}" if abs(v) >= 10 else f"{v:.2f}"
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def _metric(runs: dict, set_name: str, scen: str, ctrl: str, metric: str) -> float | None:
    run = runs.get((set_name, scen, ctrl))
    return None if run is None else run[0].get(metric)


def _show(runs: dict, set_name: str, scen: str, ctrl: str, metric: str, unit: str) -> str:
    """A metric cell; a recovery that never happened inside the window says so."""
    run = runs.get((set_name, scen, ctrl))
    if run is None:
        return "(not run)"
    v = run[0].get(metric)
    if v is None and metric == "recovery_time_s" and run[0].get("speed_drop_rpm") is not None:
        return "not within window"
    if metric == "recovery_time_s" and v == 0.0:
        return "0 (inside band)"
    if v is None and metric.startswith("estimation") and ctrl != "smc-smdo":
        return "n/a"
    return _fmt(v, unit)


def _gain_text(g) -> dict[str, str]:
    d = g.model_dump(by_alias=True)
    def grp(x: dict) -> str:
        return ", ".join(f"{k} = {v:.4g}" for k, v in x.items())
    return {"pi": grp(d["pi"]), "smc-sign": grp(d["smc-sign"]), "smc-sat": grp(d["smc-sat"]),
            "smc-smdo": grp(d["smc-smdo"]) + "; observer " + grp(d["observer"])}


def write_report(out_dir: Path, progress: bool = True, *, scenarios: list[str] | None = None,
                 controllers: list[str] | None = None, workers: int | None = None) -> Path:
    """Run every ``paper-*`` scenario x every controller x both gain sets; write report.md/.json + PNGs.

    ``scenarios`` / ``controllers`` restrict the run (tests); ``workers`` processes (default: 2 when
    the machine has two cores or more, else 1). Returns the path of ``report.md``.
    """
    from hil.config import scenario_names
    from hil.control import CONTROLLERS
    from hil.errors import ConfigError

    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if scenarios is None:
        scens = [s for s in scenario_names() if s.startswith("paper-")]
    else:
        scens = list(scenarios)
    ctrls = tuple(controllers) if controllers is not None else CONTROLLERS
    for c in ctrls:
        if c not in CONTROLLERS:
            raise ConfigError(f"unknown controller {c!r} (known: {', '.join(CONTROLLERS)})")
    cfg, gains, _q, q_label = _context()
    jobs = [(s, sc, c) for s in SETS for sc in scens for c in ctrls]
    if workers is None:
        workers = min(2, os.cpu_count() or 1) if len(jobs) >= 8 else 1
    if progress:
        print(f"report: {len(jobs)} runs ({len(scens)} scenarios x {len(ctrls)} controllers x {len(SETS)} "
              f"gain sets) on {workers} process(es); quantisation: {q_label}", flush=True)
    runs = _run_all(jobs, workers, progress)
    t_sims = time.perf_counter() - t_start

    if progress:
        print(f"[{time.perf_counter() - t_start:6.1f} s] linear loops, envelope, figures", flush=True)
    table2 = load_paper_table2()
    speed_step = next((r["scenario"] for r in table2 if r["metric"] == "rise_time_s"), "paper-speed-step")
    from hil.config import load_scenario

    target_rpm = load_scenario(speed_step).speed_ref[-1].rpm
    facts = physics_facts(cfg, target_rpm)
    margins = loop_margins(cfg, gains, ctrls)
    figs = _figures(out_dir, runs, SETS, ctrls, set(scens))
    t_total = time.perf_counter() - t_start

    from hil.app.report_robustness import report_section

    robust_md, robust = report_section(out_dir, scens, ctrls, workers)
    md = _markdown(runs, scens, ctrls, gains, table2, facts, margins, figs, q_label, speed_step,
                   t_sims, t_total, workers) + robust_md
    path = out_dir / "report.md"
    path.write_text(md, encoding="utf-8")
    data = {
        "quantisation": q_label,
        "gain_sets": {s: gains[s].model_dump(by_alias=True) for s in SETS},
        "metrics": {s: {sc: {c: runs[(s, sc, c)][0] for c in ctrls if (s, sc, c) in runs} for sc in scens}
                    for s in SETS},
        "paper_table2": table2,
        "loops": margins,
        "physics": facts,
        "figures": [f for f, _ in figs],
        "robustness": robust,
        "timing": {"simulations_s": t_sims, "total_s": time.perf_counter() - t_start, "workers": workers,
                   "runs": len(jobs), "per_run_s": {f"{k[0]}/{k[1]}/{k[2]}": v[2] for k, v in runs.items()}},
    }
    (out_dir / "report.json").write_text(json.dumps(data, indent=1, allow_nan=False), encoding="utf-8")
    if progress:
        print(f"[{time.perf_counter() - t_start:6.1f} s] wrote {path}", flush=True)
    return path


def _markdown(runs: dict, scens: list[str], ctrls: tuple[str, ...], gains: dict, table2: list[dict],
              facts: dict, margins: dict, figs: list[tuple[str, str]], q_label: str, speed_step: str,
              t_sims: float, t_total: float, workers: int) -> str:
    from hil.config import load_scenario
    from hil.analysis.metrics import METRIC_KEYS, RECOVERY_BAND_RPM

    L: list[str] = []
    add = L.append
    f = facts
    add("# hil-ev report: the paper's scenarios, paper-style vs fair gains\n")
    add("Generated by `hil report` (`hil.app.report.write_report`): every `paper-*` scenario, every speed "
        "controller, both gain sets of `config/controllers.yaml`, in-process lock-step (`hil.app.sim.simulate`: "
        "the daemons' plant and controller code, one cycle of command delay, frame quantisation: "
        f"**{q_label}**). All metrics are also in `report.json`.\n")
    add("Two configurations, always labelled:\n")
    add(f"- **paper-style** (set `paper`): {gains['paper'].description.strip()}")
    add(f"- **fair** (set `fair`): {gains['fair'].description.strip()}\n")
    add(f"Plant (not in the paper, our defaults): J = {f['inertia_kgm2']:g} kg·m², B = "
        f"{f['friction_nms_per_rad']:g} N·m·s/rad, Vdc = {f['vdc_v']:g} V (|v| <= Vdc/√3 = "
        f"{f['v_max_v']:.0f} V), I_max = {f['i_max_a']:g} A, Kt = {f['kt_nm_per_a']:.3f} N·m/A.\n")

    # ---------------------------------------------------------------- (a) Table 2
    add("## 1. The paper's Table 2, reproduced (PI and SMC–SMDO)\n")
    add("“paper” = the value in the paper's Table 2; **—** = not known here (`config/paper_table2.yaml` "
        "holds `null`). Our columns: *paper-style* and *fair* gain sets.\n")
    add("| metric | scenario | PI: paper | PI: paper-style | PI: fair | SMC–SMDO: paper | "
        "SMC–SMDO: paper-style | SMC–SMDO: fair |")
    add("|---|---|---:|---:|---:|---:|---:|---:|")
    for row in table2:
        m, sc, unit = row["metric"], row["scenario"], row["unit"]
        cells = []
        for ctrl in ("pi", "smc-smdo"):
            cells.append(_fmt(row["paper"].get(ctrl), unit))
            for s in SETS:
                ran = ctrl in ctrls and sc in scens
                cells.append(_show(runs, s, sc, ctrl, m, unit) if ran else "(not run)")
        add(f"| {row['label']} [{unit}] | `{sc}` | " + " | ".join(cells) + " |")
    add("")

    # ---------------------------------------------------------------- (b) all controllers
    add("## 2. All four controllers, all metrics — paper-style and fair side by side\n")
    head = " | ".join(f"{CTRL_LABEL[c]}: {SET_LABEL[s].split(' ')[0]}" for c in ctrls for s in SETS)
    add(f"| metric | scenario | {head} |")
    add("|---|---|" + "---:|" * (len(ctrls) * len(SETS)))
    rows = [(r["metric"], r["scenario"], r["label"], r["unit"]) for r in table2] + list(ROBUSTNESS_ROWS)
    for m, sc, label, unit in rows:
        if sc not in scens:
            continue
        cells = [_show(runs, s, sc, c, m, unit) for c in ctrls for s in SETS]
        add(f"| {label} [{unit}] | `{sc}` | " + " | ".join(cells) + " |")
    add(f"\nRecovery = back within ±{RECOVERY_BAND_RPM:g} rpm of the reference and staying there; "
        "“not within window” = it never settled before the next event or the end of the run; "
        "“0 (inside band)” = the speed never left the band. "
        "Definitions: `hil/analysis/metrics.py`.\n")

    # ---------------------------------------------------------------- (c) figures
    add("## 3. Figures (as the paper's Figs. 2–6)\n")
    add("Each figure: paper-style gains on the left, fair gains on the right, every controller overlaid.\n")
    for fname, title in figs:
        add(f"- [{title}]({fname})")
    add("")
    for fname, title in figs:
        add(f"![{title}]({fname})\n")

    # ---------------------------------------------------------------- (e) Ms
    add("## 4. Linearised loops: sensitivity peak Ms\n")
    add("`hil/analysis/linear.py`: 1 ms sampling, the command applied one cycle later (ZOH + one cycle of delay), "
        "the 10 kHz current loop discretised exactly, J and B of the plant; boundary layers as gains "
        "(k3/φ), the SMDO linear (l1, l2 per unit error). Ms = max |1/(1 + L(e^{jωT}))|, loop broken at "
        "the plant input (iq command: the one point every feedback path passes; the SMDO also feeds "
        "back the measured iq). For SMC-SMDO the Ms broken at the measured speed (iq path closed) is "
        "given too. SMC (sign): sign() has no linearisation — the numbers are its linear part "
        "(k3 dropped).\n")
    add("| controller | " + " | ".join(f"{SET_LABEL[s]}: Ms input | Ms speed | GM | PM [°] | ωc [rad/s]"
                                      for s in SETS) + " |")
    add("|---|" + "---:|---:|---:|---:|---:|" * len(SETS))
    for c in ctrls:
        cells = []
        for s in SETS:
            mg = margins[s][c]
            if not mg["stable"]:
                cells += ["unstable", "unstable", "—", "—", "—"]
                continue
            cells += [f"{mg['ms']:.3f}", f"{mg['ms_speed_break']:.3f}", _fmt(mg["gain_margin"]),
                      _fmt(mg["phase_margin_deg"]), _fmt(mg["crossover_rad_s"])]
        add(f"| {CTRL_LABEL[c]}{' (linear part)' if c == 'smc-sign' else ''} | " + " | ".join(cells) + " |")
    add("\nThe fair set bounds the larger of the two (Ms input, Ms speed) by 1.6 (`hil.analysis.linear.worst_ms`); "
        "the paper-style set is not bounded. GM, PM and the crossover ωc are of the input-broken loop.\n")
    # ---------------------------------------------------------------- (f) envelope
    env = f["envelope_rise_time_s"]
    sc_speed = load_scenario(speed_step) if speed_step in scens else None
    add("## 5. Torque envelope and the rise-time limit\n")
    add("Computed independently of the simulation: J dω/dt = T_max(ω) − Bω with T_max = Kt·min(I_max, "
        "iq_v(ω)), iq_v from the steady dq voltage equations at id = 0 (vd = −ωe·Lq·iq, vq = Rs·iq + "
        "ωe·λf) on the circle |v| = Vdc/√3, integrated exactly (t = ∫ J dω / (T_max − Bω)).\n")
    add(f"- T_max = {f['torque_at_i_max_nm']:.0f} N·m (I_max) up to the corner speed "
        f"**{f['corner_speed_rpm']:.0f} rpm**; above it the voltage limit caps it: "
        f"{f['max_torque_at_rated_speed_nm']:.1f} N·m at {f['rated_speed_rpm']:.0f} rpm.")
    if sc_speed is not None:
        add(f"- 10–90 % rise-time limit for 0 → {sc_speed.speed_ref[-1].rpm:.0f} rpm: **{env:.4f} s**. "
            "No controller sharing the current limit can be faster.\n")
        add("| controller | " + " | ".join(f"{SET_LABEL[s]}: rise [s] | / limit" for s in SETS) + " |")
        add("|---|" + "---:|---:|" * len(SETS))
        for c in ctrls:
            cells = []
            for s in SETS:
                r = _metric(runs, s, speed_step, c, "rise_time_s")
                cells += [_fmt(r, "s"), "—" if r is None else f"{r / env:.3f}"]
            add(f"| {CTRL_LABEL[c]} | " + " | ".join(cells) + " |")
        add("")

    # ---------------------------------------------------------------- (d) differences
    add("## 6. Where our numbers differ from the paper, and why\n")
    add(_differences(runs, scens, ctrls, gains, table2, facts, margins, speed_step))

    # ---------------------------------------------------------------- gains
    add("## 7. The gain sets\n")
    add("Units: PI kp [A/(rad/s)], ki [A/rad]; SMC c, k1 [1/s], k3 [A], φ [rad/s]; observer ωo [rad/s], "
        "φ0 [rad/s]. Fair set: `tools/tune_fair.py`.\n")
    add("| controller | " + " | ".join(SET_LABEL[s] for s in SETS) + " |")
    add("|---|" + "---|" * len(SETS))
    texts = {s: _gain_text(gains[s]) for s in SETS}
    for c in ctrls:
        add(f"| {CTRL_LABEL[c]} | " + " | ".join(texts[s][c] for s in SETS) + " |")
    add("")

    # ---------------------------------------------------------------- appendix
    add("## Appendix: every scenario × controller × metric\n")
    for sc in scens:
        scenario = load_scenario(sc)
        keys = [k for k in METRIC_KEYS
                if any(_metric(runs, s, sc, c, k) is not None for s in SETS for c in ctrls)]
        add(f"### `{sc}` — {scenario.description.strip()}\n")
        add("| controller | set | " + " | ".join(keys) + " |")
        add("|---|---|" + "---:|" * len(keys))
        for c in ctrls:
            for s in SETS:
                add(f"| {CTRL_LABEL[c]} | {SET_LABEL[s]} | "
                    + " | ".join(_fmt(_metric(runs, s, sc, c, k), k.rsplit('_', 1)[-1]) for k in keys) + " |")
        add("")
    add(f"---\nWall time: {t_total:.1f} s ({len(runs)} simulations in {t_sims:.1f} s on {workers} "
        "process(es)).\n")
    return "\n".join(L)


def _differences(runs: dict, scens: list[str], ctrls: tuple[str, ...], gains: dict, table2: list[dict],
                 f: dict, margins: dict, speed_step: str) -> str:
    L: list[str] = []
    add = L.append
    paper_val = {(r["metric"], c): r["paper"].get(c) for r in table2 for c in r["paper"]}
    add(f"- **The paper gives no J, B, DC-link voltage or current limit.** Ours: J = {f['inertia_kgm2']:g} "
        f"kg·m², B = {f['friction_nms_per_rad']:g} N·m·s/rad, Vdc = {f['vdc_v']:g} V, I_max = "
        f"{f['i_max_a']:g} A. Every time constant scales with J; the speed drop of a given controller "
        "scales with the load step over J times its bandwidth, so absolute numbers cannot match the "
        "paper's without its J.")
    p_rise = paper_val.get(("rise_time_s", "smc-smdo"))
    if p_rise is not None and f["inertia_for_paper_rise_time_kgm2"] is not None:
        add(f"- **Rise time.** With J = {f['inertia_kgm2']:g} kg·m² the torque envelope allows "
            f"{f['envelope_rise_time_s']:.3f} s (10–90 %); the paper's SMC–SMDO takes {p_rise:g} s, which "
            f"the envelope would only force with J ≈ {f['inertia_for_paper_rise_time_kgm2']:.3f} kg·m². "
            "Every controller here saturates the current on the 3000 rpm step, so the rise time is a "
            "property of the drive (I_max, Vdc, J), not of the controller.")
    add(f"- **The voltage limit.** With Vdc = {f['vdc_v']:g} V and id = 0 the full "
        f"{f['torque_at_i_max_nm']:.0f} N·m is only available up to {f['corner_speed_rpm']:.0f} rpm; at "
        f"{f['rated_speed_rpm']:.0f} rpm at most {f['max_torque_at_rated_speed_nm']:.1f} N·m. The paper "
        "does not model a voltage limit; we do (Vdc/√3, d axis first) and keep it.")
    add(f"- **Table 1 is inconsistent.** {f['rated_torque_nm']:g} N·m at {f['rated_speed_rpm']:g} rpm is "
        f"{f['power_rated_torque_at_rated_speed_w'] / 1e3:.1f} kW, not the rated "
        f"{f['rated_power_w'] / 1e3:g} kW; and with id = 0 it needs Vdc ≳ "
        f"{f['vdc_for_rated_torque_at_rated_speed_v']:.0f} V. Our scenarios load the machine with 40 N·m, "
        "which the drive can deliver at 3000 rpm.")
    # PI detuning
    if "pi" in ctrls:
        pp, pf = gains["paper"].pi, gains["fair"].pi
        ls = "paper-load-step"
        d_p, r_p = _metric(runs, "paper", ls, "pi", "speed_drop_rpm"), _metric(runs, "paper", ls, "pi",
                                                                               "recovery_time_s")
        d_f = _metric(runs, "fair", ls, "pi", "speed_drop_rpm")
        wc_p, wc_f = margins["paper"]["pi"]["crossover_rad_s"], margins["fair"]["pi"]["crossover_rad_s"]
        pd, pr = paper_val.get(("speed_drop_rpm", "pi")), paper_val.get(("recovery_time_s", "pi"))
        txt = (f"- **The paper's PI numbers need a strongly detuned PI.** Our paper-style PI "
               f"(kp = {pp.kp:g}, ki = {pp.ki:g}) is calibrated to the paper's PI figures")
        if pd is not None and pr is not None:
            txt += f" ({pd:g} rpm, {pr:g} s)"
        if d_p is not None:
            txt += (f" and gives {d_p:.0f} rpm / {_fmt(r_p, 's')} s")
        txt += (f". It is {pf.kp / pp.kp:.0f}× softer in kp and {pf.ki / pp.ki:.0f}× in ki than the fair PI "
                f"(kp = {pf.kp:g}, ki = {pf.ki:g}); crossover {_fmt(wc_p)} vs {_fmt(wc_f)} rad/s, Ms "
                f"{_fmt(margins['paper']['pi']['ms'])} vs {_fmt(margins['fair']['pi']['ms'])}")
        if d_f is not None:
            txt += f"; the fair PI drops {d_f:.1f} rpm."
        if pd is not None and pr is not None and d_p is not None and r_p is not None:
            off_d, off_r = 100 * (d_p - pd) / pd, 100 * (r_p - pr) / pr
            if max(abs(off_d), abs(off_r)) > 5:
                txt += (f" The calibration (a grid search in `tools/tune_fair.py --paper`) found no PI that "
                        f"gives both paper figures at once with our J; this is the closest (drop off by "
                        f"{off_d:+.0f} %, recovery by {off_r:+.0f} %): in our PI gain map a larger drop "
                        "comes with a slower recovery, the paper's pair (large drop, quick recovery) is "
                        "not on it.")
        add(txt)
    # fair comparison
    if "pi" in ctrls and "smc-smdo" in ctrls and "paper-load-step" in scens:
        ls = "paper-load-step"
        out = []
        for s in SETS:
            dp, ds = _metric(runs, s, ls, "pi", "speed_drop_rpm"), _metric(runs, s, ls, "smc-smdo",
                                                                           "speed_drop_rpm")
            rp, rs = _metric(runs, s, ls, "pi", "recovery_time_s"), _metric(runs, s, ls, "smc-smdo",
                                                                            "recovery_time_s")
            out.append((s, dp, ds, rp, rs))
        (_, dpp, dsp, rpp, rsp), (_, dpf, dsf, rpf, rsf) = out
        txt = "- **Fair comparison.** "
        if None not in (dpp, dsp):
            txt += (f"Paper-style, SMC–SMDO drops {dsp:.1f} rpm against the detuned PI's {dpp:.0f} rpm "
                    f"({dpp / dsp:.0f}× less), recovering in {_fmt(rsp, 's')} s vs {_fmt(rpp, 's')} s: the "
                    "paper's claim shows. ")
        if None not in (dpf, dsf):
            best_other = {c: _metric(runs, "fair", ls, c, "speed_drop_rpm") for c in ctrls}
            txt += (f"Under equal robustness (every loop Ms ≤ 1.6) the PI drops {dpf:.1f} rpm and "
                    f"SMC–SMDO {dsf:.1f} rpm ({dpf - dsf:.1f} rpm or {100 * (dpf - dsf) / dpf:.0f} % less); "
                    f"recovery {_fmt(rpf, 's')} s vs {_fmt(rsf, 's')} s. All fair drops: "
                    + ", ".join(f"{CTRL_LABEL[c]} {v:.1f} rpm" for c, v in best_other.items()
                                if v is not None)
                    + ".")
            if None not in (dpp, dsp) and dpf - dsf > 0:
                txt += (f" The fair gap ({dpf - dsf:.1f} rpm) is {(dpp - dsp) / (dpf - dsf):.0f}× smaller "
                        f"than the paper-style one ({dpp - dsp:.0f} rpm).")
            c_smdo = gains["fair"].smc_smdo.c
            c_sat = gains["fair"].smc_sat.c
            txt += (" What is left comes from the observer's extra degree of freedom (with the measured iq "
                    "it makes a higher-order controller; the fair search drives its surface integral down "
                    f"to c = {c_smdo:.3g} 1/s against {c_sat:.3g} 1/s for SMC (sat), so most of the integral "
                    "action is the observer's), not from sliding-mode switching: inside its boundary layer "
                    "SMC (sat) is a PI, and it lands where the PI does.")
        add(txt)
    # the sign trap
    if "smc-sign" in ctrls and "paper-load-step" in scens:
        parts = []
        for s in SETS:
            run = runs.get((s, "paper-load-step", "smc-sign"))
            if run is None:
                continue
            sig = run[1]
            t = sig["t"]
            sel = t >= t[-1] - 0.2
            s_mean = float(np.mean(sig["sliding"][sel]))
            g = gains[s].smc_sign
            load = float(np.max(np.abs(sig["load_torque"])))
            parts.append(f"{SET_LABEL[s]}: k3·Kt = {g.k3 * f['kt_nm_per_a']:.1f} N·m vs {load:.0f} N·m load, "
                         f"mean s over the last 0.2 s = {s_mean:.2f} rad/s")
        add("- **SMC (sign) and the fixed switching gain.** With a load above k3·Kt the switching term stays "
            "at its limit and the integral surface s = e + c∫e does not return to zero: no sliding, no "
            "chattering under load, the linear part carries the load (" + "; ".join(parts) + "). At no load "
            "(speed-step run) the sign term does switch: see the no-load iq-ripple row of section 2 and "
            "Fig. 5.")
    drift = _drift_note(runs, scens, ctrls, f)
    if drift:
        add(drift)
    add("- **The observer.** The paper's observer (27) has no update law for d̂; ours is "
        "d̂' = −l2·sat(eω/φ0), ω̂' = a0·iq − d̂ + l1·sat(eω/φ0), with the compensation +d̂/a0 "
        "(the paper's −kd·d̂ with kd = −1/a0).")
    add(f"- **Frames.** Feedback and commands pass through the DBC's quantisation ({_q_note()}), which sets "
        "a floor on the iq ripple of high-gain loops; the paper's simulation has none.")
    add("")
    return "\n".join(L)


def _drift_note(runs: dict, scens: list[str], ctrls: tuple[str, ...], f: dict) -> str:
    """Why the SMDO's estimate differs from load + friction on the drifted machine (computed)."""
    from hil.config import load_scenario

    sc_name = "paper-param-variation"
    if sc_name not in scens or "smc-smdo" not in ctrls:
        return ""
    sc = load_scenario(sc_name)
    flux = next((e.flux_wb for e in sc.params if e.flux_wb is not None), None)
    if flux is None or not sc.load_torque:
        return ""
    from hil.config import load_plant_config

    flux0 = load_plant_config().motor.flux_wb
    w = sc.speed_ref[-1].rpm * RAD_S_PER_RPM
    d_true = sc.load_torque[-1].nm + f["friction_nms_per_rad"] * w
    expected = (flux0 / flux - 1.0) * d_true
    got = [_metric(runs, s, sc_name, "smc-smdo", "estimation_error_nm") for s in SETS]
    got_txt = ", ".join(f"{SET_LABEL[s]} {_fmt(v)} N·m" for s, v in zip(SETS, got))
    return (f"- **Disturbance estimate on the drifted machine.** The SMDO estimates the *lumped* "
            f"disturbance of its nominal model, J0·(a0·iq − ω̇); with the flux at {flux:g} Wb instead of "
            f"{flux0:g} Wb the machine makes {flux / flux0:.0%} of the torque the model assumes, so in "
            f"steady state the estimate exceeds load + friction ({d_true:.1f} N·m) by "
            f"(λ0/λ − 1)·{d_true:.1f} = {expected:.2f} N·m. Measured: {got_txt}. That is the observer doing its job (the speed "
            "still holds); it is not an estimation fault.")


def _q_note() -> str:
    return _quantisers()[1]
