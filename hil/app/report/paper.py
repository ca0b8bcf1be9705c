"""The paper's Table 2 (config/paper_table2.yaml) and how our ratios compare with the paper's own.

Every Table 2 index is smaller-is-better, so the paper's claim for a row is the ratio PI / SMC-SMDO (its speed
drop: 185 / 52 = 3.6x). Ours is the same ratio from our runs, for each gain set; a paper-style ratio well above
the paper's own says our paper-style set *overstates* the paper (its PI is softer, or its SMC-SMDO stronger,
than the paper's were).
"""

from __future__ import annotations

from pathlib import Path

from hil.app.report.common import SETS, ReportData

PAPER_TABLE2_FILE = "paper_table2.yaml"
#: ratios within this factor of the paper's count as agreeing
RATIO_TOLERANCE = 1.25
BASELINE, PROPOSED = "pi", "smc-smdo"
SHORT_NAME = {"rise_time_s": "rise time", "overshoot_pct": "overshoot", "steady_state_error_rpm": "steady-state error",
              "speed_drop_rpm": "speed drop", "recovery_time_s": "recovery time", "iq_ripple_a": "current ripple"}


def load_paper_table2(path: Path | None = None) -> list[dict]:
    """The rows of ``config/paper_table2.yaml``; ``paper`` maps every registered controller to its value
    (None where the paper gives none)."""
    from hil.analysis.metrics import METRIC_KEYS
    from hil.config import CONFIG_DIR, read_yaml
    from hil.control import controller_names
    from hil.errors import ConfigError

    known = controller_names()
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
            if name not in known:
                raise ConfigError(f"{where}.paper.{name}: unknown controller")
            if val is not None and not isinstance(val, (int, float)):
                raise ConfigError(f"{where}.paper.{name}: expected a number or null, got {val!r}")
        out.append({"metric": row["metric"], "scenario": str(row.get("scenario", "")),
                    "label": str(row.get("label", row["metric"])), "unit": str(row.get("unit", "")),
                    "paper": {c: paper.get(c) for c in known}})
    return out


def ratio(baseline: float | None, proposed: float | None) -> float | None:
    """baseline / proposed, or None when either is missing or the proposed value is (about) zero."""
    if baseline is None or proposed is None or abs(proposed) < 1e-9:
        return None
    return baseline / proposed


def verdict(ours: float | None, paper: float | None) -> str:
    """How our ratio stands to the paper's: 'overstates' / 'understates' / 'agrees' (within tolerance)."""
    if ours is None or paper is None:
        return "—"
    if ours > paper * RATIO_TOLERANCE:
        return f"overstates ({ours / paper:.1f}× the paper's)"
    if ours < paper / RATIO_TOLERANCE:
        return f"understates ({ours / paper:.2f}× the paper's)"
    return "agrees"


def ratio_rows(d: ReportData) -> list[dict]:
    """Per Table 2 row: the paper's ratio PI / SMC-SMDO, ours per gain set, and the paper-style verdict."""
    out = []
    for row in d.table2:
        key, sc = row["metric"], row["scenario"]
        paper = ratio(row["paper"].get(BASELINE), row["paper"].get(PROPOSED))
        ours = {s: ratio(d.metric(s, sc, BASELINE, key), d.metric(s, sc, PROPOSED, key)) for s in SETS}
        proposed_vs_paper = ratio(row["paper"].get(PROPOSED), d.metric("paper", sc, PROPOSED, key))
        out.append({"metric": key, "scenario": sc, "label": row["label"], "paper": paper, "ours": ours,
                    "verdict": verdict(ours["paper"], paper), "proposed_vs_paper": proposed_vs_paper})
    return out
