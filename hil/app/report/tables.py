"""The report's tables (markdown): the paper's Table 2 next to ours and the ratios, every controller and metric,
the linearised loops, the torque-envelope limit, the gain sets, and the appendix of every run."""

from __future__ import annotations

from hil.app.report.common import SET_LABEL, SETS, ReportData, fmt, load_step_text
from hil.app.report.paper import BASELINE, PROPOSED, ratio_rows
from hil.control import controller_names, get, has_observer


def show(d: ReportData, set_name: str, scen: str, ctrl: str, metric: str, unit: str) -> str:
    """A metric cell; a recovery or a settling that never happened inside the window says so."""
    run = d.runs.get((set_name, scen, ctrl))
    if run is None:
        return "(not run)"
    m = run[0]
    v = m.get(metric)
    if v is None and metric.startswith("recovery_time") and m.get("speed_drop_rpm") is not None:
        return "not within window"
    if v is None and metric in ("steady_state_error_rpm", "settling_time_s") and m.get("rise_time_s") is not None:
        return "not settled within window"
    if metric.startswith("recovery_time") and v == 0.0:
        return "0 (inside band)"
    if v is None and metric.startswith("estimation") and not has_observer(ctrl):
        return "n/a"
    return fmt(v, unit)


def extra_rows() -> list[tuple[str, str, str, str]]:
    """Rows beyond Table 2 (metric, scenario, label, unit): tight-band and settling metrics, the observer, the
    no-load ripple and the parameter-variation run (paper Fig. 4), its load step named from its scenario."""
    from hil.config import load_scenario

    pv = load_scenario("paper-param-variation")
    step = load_step_text(pv, pv.metrics.load_step_t) if pv.metrics.load_step_t is not None else "load"
    return [
        ("settling_time_s", "paper-speed-step", "Settling time to ±1 rpm of the final speed", "s"),
        ("recovery_time_1rpm_s", "paper-load-step", "Recovery to ±1 rpm after the load step", "s"),
        ("estimation_delay_s", "paper-observer", "Disturbance estimation delay (90 %)", "s"),
        ("estimation_error_nm", "paper-observer", "Disturbance estimation error (steady)", "N*m"),
        ("iq_ripple_a", "paper-speed-step", "iq ripple (peak-to-peak, no-load steady state at 3000 rpm)", "A"),
        ("speed_drop_rpm", "paper-param-variation", f"Speed drop, {step} step on the drifted machine", "rpm"),
        ("recovery_time_s", "paper-param-variation", "Recovery, drifted machine", "s"),
        ("recovery_time_1rpm_s", "paper-param-variation", "Recovery to ±1 rpm, drifted machine", "s"),
        ("estimation_error_nm", "paper-param-variation", "Disturbance estimation error, drifted machine", "N*m"),
    ]


def paper_table(d: ReportData) -> list[str]:
    """Section 1: all of the paper's Table 2 next to ours, then the ratios PI / SMC-SMDO."""
    L = ["## 1. The paper's Table 2, reproduced (PI and SMC–SMDO)\n",
         "“paper” = the value in the paper's Table 2 (`config/paper_table2.yaml`); our columns: the *paper-style* "
         "and the *fair* gain sets.\n",
         "| metric | scenario | PI: paper | PI: paper-style | PI: fair | SMC–SMDO: paper | "
         "SMC–SMDO: paper-style | SMC–SMDO: fair |",
         "|---|---|---:|---:|---:|---:|---:|---:|"]
    for row in d.table2:
        m, sc, unit = row["metric"], row["scenario"], row["unit"]
        cells = []
        for ctrl in (BASELINE, PROPOSED):
            cells.append(fmt(row["paper"].get(ctrl), unit))
            for s in SETS:
                ran = ctrl in d.controllers and sc in d.scenarios
                cells.append(show(d, s, sc, ctrl, m, unit) if ran else "(not run)")
        L.append(f"| {row['label']} [{unit}] | `{sc}` | " + " | ".join(cells) + " |")
    L += ["", "### The paper's claims as ratios: PI / SMC–SMDO, theirs and ours\n",
          "Every index is smaller-is-better, so each row's claim is how many times smaller SMC–SMDO makes it. "
          "“overstates” = our paper-style ratio is more than 1.25× the paper's own, i.e. our paper-style set "
          "makes SMC–SMDO look better against PI than the paper itself did; the last column: the paper's "
          "SMC–SMDO value over our paper-style SMC–SMDO's (> 1: ours is better than the paper's own).\n",
          "| metric | paper | ours: paper-style | ours: fair | paper-style vs the paper | "
          "paper's SMC–SMDO / ours (paper-style) |",
          "|---|---:|---:|---:|---|---:|"]
    for r in ratio_rows(d):
        cells = [_ratio(r["paper"]), _ratio(r["ours"]["paper"]), _ratio(r["ours"]["fair"]), r["verdict"],
                 _ratio(r["proposed_vs_paper"])]
        L.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    L.append("\n“—” = not defined here (a value missing, not settled, or zero).\n")
    return L


def _ratio(x: float | None) -> str:
    return "—" if x is None else (f"{x:.1f}×" if x >= 1 else f"{x:.2f}×")


def all_controllers(d: ReportData) -> list[str]:
    """Section 2: every controller, both sets, the Table 2 rows and the extra ones."""
    from hil.analysis.metrics import RECOVERY_BAND_RPM, RECOVERY_TIGHT_BAND_RPM, SETTLE_BAND_RPM

    head = " | ".join(f"{get(c).label}: {SET_LABEL[s].split(' ')[0]}" for c in d.controllers for s in SETS)
    L = ["## 2. All controllers, all metrics — paper-style and fair side by side\n",
         f"| metric | scenario | {head} |", "|---|---|" + "---:|" * (len(d.controllers) * len(SETS))]
    rows = [(r["metric"], r["scenario"], r["label"], r["unit"]) for r in d.table2] + extra_rows()
    for m, sc, label, unit in rows:
        if sc not in d.scenarios:
            continue
        cells = [show(d, s, sc, c, m, unit) for c in d.controllers for s in SETS]
        L.append(f"| {label} [{unit}] | `{sc}` | " + " | ".join(cells) + " |")
    L.append(f"\nRecovery = back within ±{RECOVERY_BAND_RPM:g} rpm (and, tight, ±{RECOVERY_TIGHT_BAND_RPM:g} "
             "rpm) of the reference and staying there; “not within window” = it never did before the next "
             "event or the end of the run; “0 (inside band)” = the speed never left the band. Steady-state "
             f"error = mean |error| over the last 0.2 s before the next event, only once the speed has settled "
             f"(stays within ±{SETTLE_BAND_RPM:g} rpm of its final value) before those 0.2 s; “not settled "
             "within window” otherwise. Definitions: `hil/analysis/metrics.py`.\n")
    return L


def loop_table(d: ReportData) -> list[str]:
    """Section 4: Ms (both break points), gain and phase margins of each linearised loop."""
    L = ["## 4. Linearised loops: sensitivity peak Ms\n",
         "`hil/analysis/linear.py`: 1 ms sampling, the command applied one cycle later (ZOH + one cycle of delay), "
         "the 10 kHz current loop discretised exactly, J and B of the plant; each controller's registered "
         "linearisation (boundary layers as gains k3/φ, the SMDO linear: l1, l2 per unit error). Ms = max "
         "|1/(1 + L(e^{jωT}))|, loop broken at the plant input (iq command: the one point every feedback path "
         "passes; an observer also feeds back the measured iq) and at the measured speed (iq path closed). "
         "“(linear part)”: a switching term with no linearisation (sign()) is dropped.\n",
         "| controller | " + " | ".join(f"{SET_LABEL[s]}: Ms input | Ms speed | GM | PM [°] | ωc [rad/s]"
                                       for s in SETS) + " |",
         "|---|" + "---:|---:|---:|---:|---:|" * len(SETS)]
    for c in d.controllers:
        cells = []
        for s in SETS:
            mg = d.margins[s][c]
            if not mg["stable"]:
                cells += ["unstable", "unstable", "—", "—", "—"]
                continue
            cells += [f"{mg['ms']:.3f}", f"{mg['ms_speed_break']:.3f}", fmt(mg["gain_margin"]),
                      fmt(mg["phase_margin_deg"]), fmt(mg["crossover_rad_s"])]
        note = " (linear part)" if get(c).linear_part_only else ""
        L.append(f"| {get(c).label}{note} | " + " | ".join(cells) + " |")
    L.append("\nThe fair set bounds the larger of the two (Ms input, Ms speed) by 1.6 "
             "(`hil.analysis.linear.worst_ms`); the paper-style set is not bounded. GM, PM and the crossover ωc "
             "are of the input-broken loop.\n")
    return L


def envelope_table(d: ReportData) -> list[str]:
    """Section 5: the torque envelope and each controller's rise time against its limit."""
    from hil.config import load_scenario

    f = d.facts
    env = f["envelope_rise_time_s"]
    L = ["## 5. Torque envelope and the rise-time limit\n",
         "Computed independently of the simulation (`hil/analysis/envelope.py`): J dω/dt = T_max(ω) − Bω with "
         "T_max = Kt·min(I_max, iq_v(ω)), iq_v from the steady dq voltage equations at id = 0 (vd = −ωe·Lq·iq, "
         "vq = Rs·iq + ωe·λf) on the circle |v| = Vdc/√3, integrated exactly (t = ∫ J dω / (T_max − Bω)).\n",
         f"- T_max = {f['torque_at_i_max_nm']:.0f} N·m (I_max) up to the corner speed "
         f"**{f['corner_speed_rpm']:.0f} rpm**; above it the voltage limit caps it: "
         f"{f['max_torque_at_rated_speed_nm']:.1f} N·m at {f['rated_speed_rpm']:.0f} rpm."]
    if d.speed_step not in d.scenarios:
        return L + [""]
    target = load_scenario(d.speed_step).speed_ref[-1].rpm
    L += [f"- 10–90 % rise-time limit for 0 → {target:.0f} rpm: **{env:.4f} s**. No controller sharing the "
          "current limit can be faster.\n",
          "| controller | " + " | ".join(f"{SET_LABEL[s]}: rise [s] | / limit" for s in SETS) + " |",
          "|---|" + "---:|---:|" * len(SETS)]
    for c in d.controllers:
        cells = []
        for s in SETS:
            r = d.metric(s, d.speed_step, c, "rise_time_s")
            cells += [fmt(r, "s"), "—" if r is None else f"{r / env:.3f}"]
        L.append(f"| {get(c).label} | " + " | ".join(cells) + " |")
    return L + [""]


def gains_table(d: ReportData) -> list[str]:
    """Section 7: each controller's gains in both sets."""
    L = ["## 7. The gain sets\n",
         "Units: PI kp [A/(rad/s)], ki [A/rad]; SMC c, k1 [1/s], k3 [A], φ [rad/s]; observer ωo [rad/s], "
         "φ0 [rad/s]. Fair set: `tools/tune_fair.py`.\n",
         "| controller | " + " | ".join(SET_LABEL[s] for s in SETS) + " |", "|---|" + "---|" * len(SETS)]
    texts = {s: gain_text(d.gains[s]) for s in SETS}
    for c in d.controllers:
        L.append(f"| {get(c).label} | " + " | ".join(texts[s][c] for s in SETS) + " |")
    return L + [""]


def gain_text(g) -> dict[str, str]:
    """Each controller's gains in set ``g`` as text ("—" where the set names none)."""
    return {c: get(c).gain_text(g.groups[c]) if c in g.groups else "—" for c in controller_names()}


def appendix(d: ReportData) -> list[str]:
    """Every scenario x controller x metric that was exercised."""
    from hil.analysis.metrics import METRIC_KEYS
    from hil.config import load_scenario

    L = ["## Appendix: every scenario × controller × metric\n"]
    for sc in d.scenarios:
        scenario = load_scenario(sc)
        keys = [k for k in METRIC_KEYS
                if any(d.metric(s, sc, c, k) is not None for s in SETS for c in d.controllers)]
        L += [f"### `{sc}` — {scenario.description.strip()}\n",
              "| controller | set | " + " | ".join(keys) + " |", "|---|---|" + "---:|" * len(keys)]
        for c in d.controllers:
            for s in SETS:
                L.append(f"| {get(c).label} | {SET_LABEL[s]} | "
                         + " | ".join(fmt(d.metric(s, sc, c, k), k.rsplit('_', 1)[-1]) for k in keys) + " |")
        L.append("")
    return L
