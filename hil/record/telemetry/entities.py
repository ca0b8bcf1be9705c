"""What a recording holds: signals mapped to entity paths, the default blueprint, the series names."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from hil.record.layout import GROUPS, SIGNALS

#: Panel titles of the default blueprint (one time-series panel per group).
_PANEL_TITLES: dict[str, str] = {
    "speed": "Speed [rpm]",
    "current": "Currents [A]",
    "torque": "Torque [N·m]",
    "observer": "Disturbance observer",
    "vehicle": "Vehicle",
    "inverter": "Inverter",
    "timing/plant": "Timing plant [µs]",
    "timing/ctrl": "Timing controller [µs]",
    "e2e/plant": "E2E plant",
    "e2e/ctrl": "E2E controller",
}

TIMELINE = "sim_time"
EVENTS_ENTITY = "/events"


def _split(name: str) -> tuple[str, str]:
    group, _, signal = name.rpartition("/")
    return group, signal


def _group_of(entity: str) -> str:
    """The GROUPS key of an entity path ``/group`` or ``/group/signal``."""
    path = entity.lstrip("/")
    for g in GROUPS:
        if path == g or path.startswith(g + "/") and path[len(g) + 1:] in GROUPS[g]:
            return g
    return path


def _plan(signals: Sequence[str]) -> list[tuple[str, np.ndarray, tuple[str, ...]]]:
    """Map a recorder's signals to entities: ``[(entity_path, column indices, flat names)]``.

    Raises ValueError on unknown or repeated names.
    """
    if isinstance(signals, str):
        raise ValueError("signals must be a sequence of names, not one string")
    index: dict[str, int] = {}
    for i, name in enumerate(signals):
        if not isinstance(name, str) or name not in SIGNALS:
            raise ValueError(
                f"unknown telemetry signal {name!r}; known groups: "
                + "; ".join(f"{g}: {', '.join(s)}" for g, s in GROUPS.items())
            )
        if name in index:
            raise ValueError(f"telemetry signal {name!r} listed twice")
        index[name] = i
    plan = []
    for group, sigs in GROUPS.items():
        present = [s for s in sigs if f"{group}/{s}" in index]
        if not present:
            continue
        if len(present) == len(sigs):
            names = tuple(f"{group}/{s}" for s in sigs)
            plan.append((f"/{group}", np.array([index[n] for n in names], dtype=np.intp), names))
        else:
            for s in present:
                n = f"{group}/{s}"
                plan.append((f"/{n}", np.array([index[n]], dtype=np.intp), (n,)))
    return plan


def _entity_signals() -> dict[str, tuple[str, ...]]:
    """Every entity path a Recorder can write → the flat names of its series, in column order."""
    out: dict[str, tuple[str, ...]] = {}
    for group, sigs in GROUPS.items():
        out[f"/{group}"] = tuple(f"{group}/{s}" for s in sigs)
        for s in sigs:
            out[f"/{group}/{s}"] = (f"{group}/{s}",)
    return out


_ENTITY_SIGNALS = _entity_signals()


def build_blueprint() -> rrb.Blueprint:
    """The default layout: one time-series panel per signal group (x axes linked), and the event log."""
    full = rrb.VisibleTimeRange(
        TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
    )
    link = rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)
    views: list[rrb.View] = [
        rrb.TimeSeriesView(
            name=_PANEL_TITLES.get(group, group),
            origin=f"/{group}",
            contents=f"/{group}/**",  # the multi-series entity /group and per-signal /group/<signal>
            time_ranges=full,
            axis_x=link,
            plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightBottom, visible=True),
        )
        for group in GROUPS
    ]
    views.append(rrb.TextLogView(name="Events", origin=EVENTS_ENTITY))
    return rrb.Blueprint(
        rrb.Grid(*views, grid_columns=2),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=True,
    )


def _static_styles(plan: Iterable[tuple[str, np.ndarray, tuple[str, ...]]]) -> list[tuple[str, object]]:
    """Series names per entity, logged once as static data."""
    return [(ent, rr.SeriesLines(names=[_split(n)[1] for n in names])) for ent, _, names in plan]
