"""``--vary PARAM=DIST``: the distributions a sweep draws from, and their syntax.

==================  ==============================================================================
DIST                meaning
==================  ==============================================================================
``A..B``            uniform on [A, B]                                   ``load_torque[0].nm=0..60``
``±P%``             uniform on base x [1 - P/100, 1 + P/100] (``+-P%``   ``mechanics.inertia_kgm2=±50%``
                    also accepted); base = the configured value
``N(MU,SIGMA)``     normal with mean MU and standard deviation SIGMA    ``motor.rs_ohm=N(0.48,0.05)``
``N(±P%)``          normal around the base, SIGMA = P % of the base      ``motor.flux_wb=N(±3%)``
``[V1,V2,...]``     one of the values, each equally likely              ``inverter.vdc_v=[400,600,750]``
``V``               the constant V                                      ``mechanics.inertia_kgm2=0.2``
==================  ==============================================================================

Sample ``i`` of a sweep with seed ``S`` draws its values from ``numpy.random.default_rng([S, i])``, one
draw per distribution in the order the ``--vary`` options were given: a sample's parameters depend on
the seed and its index only, never on which worker ran it or when.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from hil.errors import ConfigError

SYNTAX = "A..B, ±P%, N(MU,SIGMA), N(±P%), [V1,V2,...] or a number"
_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_RANGE = re.compile(rf"^({_NUM})\.\.({_NUM})$")
_SPREAD = re.compile(rf"^(?:±|\+-|\+/-)({_NUM})%$")
_NORMAL = re.compile(rf"^N\(({_NUM}),({_NUM})\)$", re.IGNORECASE)
_NORMAL_SPREAD = re.compile(rf"^N\((?:±|\+-|\+/-)({_NUM})%\)$", re.IGNORECASE)
_LIST = re.compile(r"^\[(.*)\]$")
_CONST = re.compile(rf"^{_NUM}$")


@dataclass(frozen=True)
class Dist:
    """One distribution: ``kind`` uniform | normal | choice | constant, with absolute values."""

    kind: str
    a: float = 0.0  # uniform: low; normal: mean; constant: the value
    b: float = 0.0  # uniform: high; normal: standard deviation
    values: tuple[float, ...] = ()
    text: str = ""

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        if self.kind == "normal":
            return float(rng.normal(self.a, self.b))
        if self.kind == "choice":
            return self.values[int(rng.integers(len(self.values)))]
        return self.a


def parse_dist(text: str, base: float | None, where: str) -> Dist:
    """Parse DIST (see the module docstring); ``base`` is the parameter's configured value (None if it has
    none: relative spreads are then an error). ``where`` names the option in error messages."""
    t = "".join(text.split())
    if m := _RANGE.match(t):
        lo, hi = float(m[1]), float(m[2])
        if not lo <= hi:
            raise ConfigError(f"{where}: range {text!r} needs A <= B")
        return Dist("uniform", lo, hi, text=text)
    if m := _SPREAD.match(t):
        p = _percent(m[1], text, where)
        b = _base(base, text, where)
        lo, hi = b * (1.0 - p / 100.0), b * (1.0 + p / 100.0)
        return Dist("uniform", min(lo, hi), max(lo, hi), text=text)
    if m := _NORMAL.match(t):
        mu, sigma = float(m[1]), float(m[2])
        if not sigma >= 0.0:
            raise ConfigError(f"{where}: {text!r}: SIGMA must be >= 0")
        return Dist("normal", mu, sigma, text=text)
    if m := _NORMAL_SPREAD.match(t):
        p = _percent(m[1], text, where)
        b = _base(base, text, where)
        return Dist("normal", b, abs(b) * p / 100.0, text=text)
    if m := _LIST.match(t):
        items = [s for s in m[1].split(",") if s]
        if not items or not all(_CONST.match(s) for s in items):
            raise ConfigError(f"{where}: list {text!r} must hold numbers: [V1,V2,...]")
        return Dist("choice", values=tuple(float(s) for s in items), text=text)
    if _CONST.match(t):
        return Dist("constant", float(t), text=text)
    raise ConfigError(f"{where}: distribution {text!r} is not one of {SYNTAX}")


def _percent(s: str, text: str, where: str) -> float:
    p = float(s)
    if not 0.0 <= p < 1000.0 or not math.isfinite(p):
        raise ConfigError(f"{where}: spread {text!r} must be between 0 and 1000 %")
    return p


def _base(base: float | None, text: str, where: str) -> float:
    if base is None:
        raise ConfigError(f"{where}: {text!r} is relative, but the parameter has no configured value")
    return base


def sample_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of sample ``index``: a function of the seed and the index only."""
    return np.random.default_rng([seed, index])
