"""In-process lock-step simulation (`hil sim`): the plant and controller nodes of the daemons, the
frames' DBC quantisation, the one-cycle command timing, and no sockets.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
    """The DBC's quantisation of the three frames that close the loop."""

    feedback: Quantise = _identity
    command: Quantise = _identity
    speed_request: Quantise = _identity

    @classmethod
    def from_dbc(cls, dbc: str | Path | None = None) -> Quantisers:
        """From ``dbc`` (default: the run's DBC, :func:`hil.canbus.codec.dbc_path`)."""
        from hil.canbus.codec import Codec, dbc_path

        codec = Codec(dbc_path(dbc))
        return cls(feedback=codec.quantiser("INV_Feedback").q,
                   command=codec.quantiser("MCU_CurrentCmd").q,
                   speed_request=codec.quantiser("VCU_SpeedRequest").q)


def simulate(scenario: Scenario, controller: str, gains: GainSet, plant_cfg: PlantConfig,
             quantisers: Quantisers | None = None) -> dict[str, np.ndarray]:
    """Run ``scenario`` with the named controller in lock-step; return the merged signals."""
    q = quantisers if quantisers is not None else Quantisers.from_dbc()
    pn = PlantNode(plant_cfg, scenario)
    cn = CtrlNode(make_controller(controller, gains, nominal_model(plant_cfg)),
                  capacity=pn.n_cycles)
    q_fb, q_cmd, q_req = q.feedback, q.command, q.speed_request
    for k in range(pn.n_cycles):
        req = pn.speed_request(k)
        if req is not None:
            cn.on_speed_request(q_req(req))
        cmd = q_cmd(cn.on_feedback(q_fb(pn.feedback()), k))
        pn.advance(k)
        pn.latch(cmd["CurrentCmd_IqRef"], cmd["CurrentCmd_IdRef"], bool(cmd["CurrentCmd_Enable"]))
    return merge(pn.trimmed_record(), cn.trimmed_record())
