"""In-process simulation (`hil sim`): the protocol nodes of the daemons exchanging real frames, no sockets.

:func:`run_nodes` is the in-process transport: in cycle k the plant node's frames go to the controller node
at node time ``k * cycle``, the controller's answers and its tick's frames go back to the plant at the same
time, and the plant advances; exactly the order lock-step keeps over a bus (:mod:`hil.daemon.lockstep`),
so `hil run --lockstep` equals `hil sim` bit for bit. The frames are encoded and decoded with the DBC (its
quantisation, alive counters, CRCs), and the scenario's bus faults act on them as they do on a bus.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from hil.canbus.codec import Codec, dbc_path
from hil.config import GainSet, PlantConfig, Scenario
from hil.control import make_controller, nominal_model
from hil.node.ctrl import CtrlNode
from hil.node.plant import PlantNode
from hil.record.signals import merge

Quantise = Callable[[dict[str, float]], dict[str, float]]


def _identity(values: dict[str, float]) -> dict[str, float]:
    return values


@dataclass(frozen=True)
class Quantisers:
    """The DBC's quantisation of the three frames that close the loop, value by value (what a bus round trip
    does to them: ``q(v) == decode(encode(v)).values``). For fast paths that skip the frames; the node path
    (:func:`simulate`) encodes real frames and needs none."""

    feedback: Quantise = _identity
    command: Quantise = _identity
    speed_request: Quantise = _identity
    codec: Codec | None = None  # the DBC they come from (the node path uses its frames)

    @classmethod
    def from_dbc(cls, dbc: str | Path | None = None) -> Quantisers:
        """From ``dbc`` (default: the run's DBC, :func:`hil.canbus.codec.dbc_path`)."""
        codec = default_codec(dbc_path(dbc))
        return cls(feedback=codec.quantiser("INV_Feedback").q,
                   command=codec.quantiser("MCU_CurrentCmd").q,
                   speed_request=codec.quantiser("VCU_SpeedRequest").q, codec=codec)


@lru_cache(maxsize=4)
def default_codec(path: Path | None = None) -> Codec:
    """The DBC at ``path`` (default: the run's, :func:`hil.canbus.codec.dbc_path`), parsed once per process."""
    return Codec(path if path is not None else dbc_path())


def run_nodes(plant: PlantNode, ctrl: CtrlNode) -> None:
    """Drive the two nodes through every cycle of the plant's scenario (the in-process transport)."""
    cycle = plant.cycle_s
    for k in range(plant.n_cycles):
        t = k * cycle
        back = []
        for msg in plant.tick(k, t):
            back += ctrl.on_frame(msg, t)
        back += ctrl.tick(t)
        plant.advance(k)
        for msg in back:
            plant.on_frame(msg, t)
    # the controlled end: the controller goes to stand-by (the frame reaches it after the last cycle, as in
    # lock-step, where frames after step k arrive at (k + 1) cycles; the next tick is the request's slot)
    t_end = plant.end_slot() * cycle
    for msg in plant.end_frames():
        ctrl.on_frame(msg, plant.n_cycles * cycle)
    for msg in ctrl.tick(t_end):
        plant.on_frame(msg, t_end)


def make_nodes(scenario: Scenario, controller: str, gains: GainSet, plant_cfg: PlantConfig,
               codec: Codec | None = None) -> tuple[PlantNode, CtrlNode]:
    """The plant and controller nodes of a run with the daemons' defaults (timeouts, resync)."""
    codec = codec if codec is not None else default_codec()
    plant = PlantNode(plant_cfg, scenario, codec)
    ctrl = CtrlNode(make_controller(controller, gains, nominal_model(plant_cfg, scenario.load)), codec,
                    cycle_s=plant.cycle_s, faults=scenario.faults, capacity=plant.n_cycles)
    return plant, ctrl


def simulate_nodes(scenario: Scenario, controller: str, gains: GainSet, plant_cfg: PlantConfig, *,
                   codec: Codec | None = None) -> tuple[dict[str, np.ndarray], PlantNode, CtrlNode]:
    """The node path explicitly: (merged signals, plant node, controller node) after the run."""
    plant, ctrl = make_nodes(scenario, controller, gains, plant_cfg, codec)
    run_nodes(plant, ctrl)
    return merge(plant.trimmed_record(), ctrl.trimmed_record()), plant, ctrl


def reactions(plant: PlantNode, ctrl: CtrlNode) -> dict[str, list[int]]:
    """The protocol's reactions of a run, as cycles: plant SAFE entries and resumes, controller FAULT entries
    and recoveries (empty when there were none)."""
    cycle = plant.cycle_s
    lists = {"plant_safe": plant.safe_entries, "plant_resumed": plant.resumes,
             "ctrl_fault": ctrl.fault_times, "ctrl_recovered": ctrl.recoveries}
    if not any(lists.values()):
        return {}
    return {f"{key}_cycles": [round(t / cycle) for t in times] for key, times in lists.items()}


def simulate(scenario: Scenario, controller: str, gains: GainSet, plant_cfg: PlantConfig,
             quantisers: Quantisers | None = None, *, codec: Codec | None = None,
             nodes: bool = False) -> dict[str, np.ndarray]:
    """Run ``scenario`` with the named controller in lock-step in-process; return the merged signals.

    The nodes exchange real frames of ``codec``'s DBC (default: ``quantisers``' DBC, else the run's), which
    quantise exactly as the :class:`Quantisers` do (tested in tests/unit/test_codec.py). Without bus faults
    the compiled lock-step path (:mod:`hil.compiled`) gives the same signals bit for bit, without Python in
    the cycle, and runs instead (``nodes=True``: the nodes regardless)."""
    if codec is None and quantisers is not None:
        codec = quantisers.codec
    if not nodes:
        from hil.compiled import simulate_compiled

        signals = simulate_compiled(scenario, controller, gains, plant_cfg,
                                    dbc=codec.path if codec is not None else None)
        if signals is not None:
            return signals
    return simulate_nodes(scenario, controller, gains, plant_cfg, codec=codec)[0]
