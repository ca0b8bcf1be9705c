"""A toy speed controller defined only here, outside ``hil/``: registered by importing this module as a
plugin (``--plugin tests/plugins/toy_controller.py`` or ``HIL_PLUGINS``), to prove that a new controller is
one module plus its gains (issue 8, item 4; its gains: :func:`tests.plugins.gains_file_with_toy`).

``toy-pi`` is a PI that integrates *before* it acts: I[k+1] = I[k] + ki*T*e[k], iq*[k] = kp*e[k] + I[k+1],
with the integral clamped to the drive's current envelope (its anti-windup). Linear, it is a PI with
kp' = kp + ki*T (the integral of the current sample acts at once) -- an independent check of its
declared linearisation. With ki = 0 it is exactly the built-in PI with ki = 0.
"""

from __future__ import annotations

from pydantic import Field

from hil.control.base import RAD_S_PER_RPM, ControlOutput, NominalModel
from hil.control.registry import ControllerSpec, Gains, register

NAME = "toy-pi"
COLOR = "#ff00ff"  # a colour no built-in controller uses: the figure test looks for it


class ToyGains(Gains):
    kp: float = Field(gt=0)  # A per rad/s
    ki: float = Field(ge=0)  # A per rad


def _clamp(x: float, lo: float, hi: float) -> float:
    return max(lo, min(hi, x))


class ToyController:
    name = NAME

    def __init__(self, model: NominalModel, kp: float, ki: float) -> None:
        self.model, self.kp, self.ki = model, kp, ki
        self.integ = 0.0

    def reset(self, speed_rpm: float = 0.0) -> None:
        self.integ = 0.0

    def step(self, speed_ref_rpm: float, speed_rpm: float, iq_meas_a: float) -> ControlOutput:
        e = (speed_ref_rpm - speed_rpm) * RAD_S_PER_RPM
        lo, hi = self.model.iq_limits(speed_rpm)  # the drive's envelope, shared by every controller
        self.integ = _clamp(self.integ + self.ki * self.model.ts_s * e, lo, hi)
        return ControlOutput(_clamp(self.kp * e + self.integ, lo, hi), 0.0, 0.0, 0.0)


def _linearise(g: ToyGains, model: NominalModel, _sign_gain: float):
    import numpy as np

    from hil.analysis.linear import DiscreteSS

    ts = model.ts_s
    # inputs [w, iq], reference 0 (e = -w): I' = I - ki*T*w;  u = -kp*w + I' = I - (kp + ki*T)*w
    return DiscreteSS(np.array([[1.0]]), np.array([[-g.ki * ts, 0.0]]), np.array([[1.0]]),
                      np.array([[-(g.kp + g.ki * ts), 0.0]]), ts)


SPEC = register(ControllerSpec(name=NAME, label="Toy PI (integrate first)", color=COLOR, gains=ToyGains,
                               build=lambda g, model: ToyController(model, g.kp, g.ki), linearise=_linearise))
