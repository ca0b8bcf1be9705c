"""The compiled lock-step path: :func:`hil.app.sim.simulate` without Python in the cycle.

:func:`simulate_compiled` runs one scenario the way the Python nodes do (same plant kernel, same control
laws, same DBC quantisation, same one-cycle timing) in one numba kernel, and returns the same merged
signals bit for bit (tests/unit/test_compiled.py). :func:`simulate_batch` runs N parameter sets of one
scenario in one call, in parallel over the runs (numba ``prange``); each member equals its single run.

Where the kernel does not apply (bus faults, which the Python nodes inject; a controller kind it does not
know; a non-linear loop signal in the DBC; a value outside a signal's DBC range, which the nodes' transmit
path clamps) these return None, and the caller runs the Python nodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.canbus.codec import dbc_path
from hil.compiled.inputs import QUANTISED, LockstepInputs, build_inputs, dbc_facts, has_bus_faults
from hil.compiled.loop import (N_CTRL_FIELDS, N_PLANT_FIELDS, NL, OK, OUT_OF_RANGE, P_ENERGY, run_batch,
                               run_lockstep)
from hil.config import GainSet, PlantConfig, Scenario
from hil.errors import DbcError
from hil.node.ctrl import CTRL_RECORD_FIELDS
from hil.node.plant import RECORD_FIELDS
from hil.node.plant_model import PlantModel
from hil.plant.system import NX
from hil.record.signals import HELD_CTRL_SIGNALS, SIGNAL_KEYS, merge

__all__ = ["BatchMember", "build_inputs", "has_bus_faults", "run_checked", "simulate_batch",
           "simulate_compiled", "simulate_or_reason", "compiled_run", "run_model"]

if len(RECORD_FIELDS) != N_PLANT_FIELDS or len(CTRL_RECORD_FIELDS) != N_CTRL_FIELDS:
    raise ImportError("hil.compiled.loop writes a record layout that hil.node no longer has; update it")


def _signals(plant_rows: np.ndarray, ctrl_rows: np.ndarray, inp: LockstepInputs) -> dict[str, np.ndarray]:
    """The merged signals of the records (field, cycle): each signal a view of its row. The loop's controller
    answers every cycle, so :func:`~hil.record.signals.merge`'s hold of the last answer has nothing to hold
    unless a value is NaN; then it runs."""
    plant = {name: plant_rows[i] for i, name in enumerate(RECORD_FIELDS)}
    plant["vehicle_speed"] = inp.vehicle_speed(plant["vehicle_speed"])  # the row holds the shaft speed
    ctrl = {name: ctrl_rows[i] for i, name in enumerate(CTRL_RECORD_FIELDS)}
    held = {name: ctrl[name] for name in HELD_CTRL_SIGNALS}
    if any(np.isnan(col).any() for col in held.values()):
        return merge(plant, ctrl)
    out = {**plant, **held}
    return {key: out[key] for key in SIGNAL_KEYS if key in out}


def run_checked(inp: LockstepInputs) -> dict[str, np.ndarray]:
    """Run prepared inputs; DbcError naming the signal and the time if a frame value left its DBC range
    (the nodes clamp it to the range; the kernel does not model that and stops)."""
    return run_model(inp)[0]


def run_model(inp: LockstepInputs) -> tuple[dict[str, np.ndarray], PlantModel]:
    """:func:`run_checked`, and the inputs' plant model at the end of the run, as the nodes leave theirs
    (state, parameters after the scenario's events, energy series): what the energy ledger reads."""
    n = len(inp.t)
    plant_rows = np.zeros((N_PLANT_FIELDS, n))
    ctrl_rows = np.zeros((N_CTRL_FIELDS, n))
    every = int(inp.periods[P_ENERGY])
    energy_x = np.zeros((n // every + (1 if n % every else 0), NX))
    machine, drive, x = inp.machine.copy(), inp.drive.copy(), np.zeros(NX)
    done, status = run_lockstep(machine, drive, inp.load_rec, x, inp.t, inp.ref, inp.load, inp.grade, inp.ev_k,
                                inp.ev_v, inp.sf, inp.noise, inp.law.copy(), inp.q, inp.cycle_s, inp.periods,
                                plant_rows, ctrl_rows, energy_x)
    if status != OK:
        raise DbcError(out_of_range_text(status, done * inp.cycle_s))
    return _signals(plant_rows, ctrl_rows, inp), _finished(inp, machine, drive, x, energy_x)


def _finished(inp: LockstepInputs, machine: np.ndarray, drive: np.ndarray, x: np.ndarray,
              energy_x: np.ndarray) -> PlantModel:
    """The inputs' plant model holding what PlantModel.advance would have left after every cycle."""
    model = inp.model
    p = model.plant
    p.x[:], p.machine[:] = x, machine
    p.drive["vmax"] = drive["vmax"]  # the scenario's Vdc events (the firmware fields stay the model's)
    rows = model._energy_rows  # noqa: SLF001  (PlantModel._sample_energy's layout, held by the equality test)
    m = len(energy_x)
    rows[:m, 0] = np.minimum(np.arange(1, m + 1) * inp.periods[P_ENERGY], len(inp.t)) * inp.cycle_s
    rows[:m, 1:] = energy_x[:, model._energy_slots]  # noqa: SLF001
    model._n_energy, model.k = m, len(inp.t)  # noqa: SLF001
    return model
def out_of_range_text(status: int, t_s: float) -> str:
    msg, sig = QUANTISED[status - OUT_OF_RANGE]
    return f"{msg}: signal {sig} left its DBC range at t = {t_s:.3f} s"


def run_inputs(inp: LockstepInputs) -> dict[str, np.ndarray] | None:
    """Run prepared inputs; None if a frame value left its DBC range (see :func:`run_checked`)."""
    try:
        return run_checked(inp)
    except DbcError:
        return None


def simulate_compiled(scenario: Scenario, controller: str, gains: GainSet, plant_cfg: PlantConfig,
                      nominal_cfg: PlantConfig | None = None,
                      dbc: Path | None = None) -> dict[str, np.ndarray] | None:
    """The merged signals of one lock-step run, or None where the compiled loop does not apply."""
    return simulate_or_reason(scenario, controller, gains, plant_cfg, nominal_cfg, dbc)[0]


def simulate_or_reason(scenario: Scenario, controller: str, gains: GainSet, plant_cfg: PlantConfig,
                       nominal_cfg: PlantConfig | None = None,
                       dbc: Path | None = None) -> tuple[dict[str, np.ndarray] | None, str | None]:
    """(signals, None) of the compiled run, or (None, why the compiled loop does not apply): the caller
    runs the Python nodes then and says why."""
    run, why = compiled_run(scenario, controller, gains, plant_cfg, nominal_cfg, dbc)
    return (None if run is None else run[0]), why


def compiled_run(scenario: Scenario, controller: str, gains: GainSet, plant_cfg: PlantConfig,
                 nominal_cfg: PlantConfig | None = None, dbc: Path | None = None
                 ) -> tuple[tuple[dict[str, np.ndarray], PlantModel] | None, str | None]:
    """((signals, the plant model at the end: :func:`run_model`), None), or (None, why the compiled loop
    does not apply)."""
    if has_bus_faults(scenario):
        return None, "the scenario injects bus faults, which only the Python nodes model"
    if dbc_facts(dbc) is None:
        return None, (f"{dbc_path(dbc).name}: a loop signal is not linear or the plant's frame schedule is "
                      "not the one the compiled loop follows")
    inp = build_inputs(scenario, controller, gains, plant_cfg, nominal_cfg, dbc)
    if inp is None:
        return None, f"controller {controller!r} has no compiled law (a plugin or a subclass)"
    try:
        return run_model(inp), None
    except DbcError as exc:
        return None, f"{exc} (the nodes' transmit path clamps it)"


@dataclass(frozen=True)
class BatchMember:
    """One run of a batch: the true plant, the scenario variant, the gains, and the nominal plant the
    controller and the current loop were tuned to (None: the true plant)."""

    scenario: Scenario
    controller: str
    gains: GainSet
    plant_cfg: PlantConfig
    nominal_cfg: PlantConfig | None = None


def _stack(rows: Sequence[np.ndarray], width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rows of unequal length as one zero-padded array, and their lengths."""
    lengths = np.array([len(r) for r in rows], dtype=np.int64)
    shape = (len(rows), max(int(lengths.max(initial=0)), 1)) + (() if width is None else (width,))
    dtype = rows[0].dtype if rows else float
    out = np.zeros(shape, dtype=dtype)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out, lengths


def simulate_batch(members: Sequence[BatchMember]) -> list[dict[str, np.ndarray] | None]:
    """Run every member in parallel; each result equals ``simulate_compiled`` of that member (None where
    the compiled loop does not apply). Members must share the cycle grid (duration and cycle rate)."""
    built = [build_inputs(m.scenario, m.controller, m.gains, m.plant_cfg, m.nominal_cfg) for m in members]
    idx = [i for i, b in enumerate(built) if b is not None]
    results: list[dict[str, np.ndarray] | None] = [None] * len(members)
    if not idx:
        return results
    inp = [built[i] for i in idx]
    first = inp[0]
    if any(len(b.t) != len(first.t) or b.cycle_s != first.cycle_s or not np.array_equal(b.periods, first.periods)
           or not np.array_equal(b.q, first.q) for b in inp):
        raise ValueError("simulate_batch: members must share duration, cycle rate and DBC")
    m, n = len(inp), len(first.t)
    ev_k, n_ev = _stack([b.ev_k for b in inp])
    ev_v, _ = _stack([b.ev_v for b in inp], width=4)
    sf, n_sf = _stack([b.sf for b in inp], width=4)
    noise, _ = _stack([b.noise for b in inp])
    plant_rows = np.zeros((m, N_PLANT_FIELDS, n))
    ctrl_rows = np.zeros((m, N_CTRL_FIELDS, n))
    status = np.zeros((m, 2), dtype=np.int64)
    if len({b.load_rec.dtype for b in inp}) != 1:
        raise ValueError("simulate_batch: members must share the load model")
    run_batch(np.stack([b.machine for b in inp]), np.stack([b.drive for b in inp]),
              np.stack([b.load_rec for b in inp]), np.zeros((m, NX)), first.t, np.stack([b.ref for b in inp]),
              np.stack([b.load for b in inp]), np.stack([b.grade for b in inp]), ev_k, ev_v, n_ev, sf, n_sf,
              noise, np.stack([b.law for b in inp]).reshape(m, NL), first.q, first.cycle_s, first.periods,
              plant_rows, ctrl_rows, np.zeros((m, n // int(first.periods[P_ENERGY]) + 1, NX)), status)
    for j, i in enumerate(idx):
        if status[j, 1] == OK:
            results[i] = _signals(plant_rows[j], ctrl_rows[j], inp[j])
    return results
