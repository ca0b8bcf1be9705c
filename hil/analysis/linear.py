"""The linearised speed loop of each controller at the speed-loop sample time, and its sensitivity peak.

What is modelled (everything discrete, sample time T = 1 / cycle_hz = 1 ms):

- **Timing.** The command computed from the feedback sampled at t_k is applied over [t_{k+1}, t_{k+2})
  (:mod:`hil.node.plant`, :func:`hil.app.sim.simulate`): a zero-order hold plus one whole cycle of delay. The
  plant model carries that delay as one extra state, so its direct feed-through is zero.
- **Current loop** (``current=``):
  ``"exact"`` (default) — the inverter firmware's 10 kHz q-axis PI (pole-zero cancellation gains from
  :func:`hil.plant.current_loop.pi_gains`, back-EMF feed-forward, one PWM period of voltage delay) with the
  R-L winding and the shaft stepped exactly (matrix exponential) over each PWM period, then lifted to the
  1 kHz speed-loop rate with the command held. Linearised at id = 0: with Ld = Lq the d axis does not
  move the torque and the decoupling removes the dq cross terms, so only the q axis and the shaft remain.
  ``"first-order"`` — iq/iq* = wc/(s + wc), wc = 2*pi*bandwidth_hz, with the shaft, ZOH-discretised.
  ``"ideal"`` — iq = iq* (for hand checks: the speed loop then sees a ZOH'd first-order shaft).
- **Shaft**: J dw/dt = Kt*iq - B*w (true J and B of the plant config).
- **Controllers**, with the reference at zero (e = -w), linear inside their boundary layers:
  PI as :class:`hil.control.pi.PiController`; SMC as :class:`hil.control.smc.SmcController` with the
  switching term k3*sat(s/phi) taken as the gain k3/phi (``smc-sat``, ``smc-smdo``). ``smc-sign``'s
  k3*sign(s) has no linearisation (its small-signal gain is unbounded); its linear part is the loop
  with k3 dropped (``sign_gain=0``), or with a describing-function gain the caller supplies.
  The SMDO is linear with l1*sat(e/phi0) = 2*wo*e and l2*sat(e/phi0) = wo^2*e, in the same forward-Euler
  order as :class:`hil.control.smdo.SlidingModeDisturbanceObserver` (the compensation uses the *updated*
  d_hat, which gives the controller a direct feed-through from the measured speed).
- **Where the loop is broken.** The plant has one input (iq*) and two measured outputs (speed, iq); the
  SMC-SMDO feeds back both (the observer uses the measured iq). The default breaks the loop at the
  plant input, ``L = -K(z) G(z)`` with ``u = K y``: the only point every feedback path goes through, so the
  loop is scalar there and the sensitivity ``S = 1/(1 + L)`` is exactly the input sensitivity of the
  multivariable loop. ``break_at="speed"`` breaks at the measured speed instead, with the iq path closed:
  ``L = -K_w G_w / (1 - K_i G_i)``. For PI / SMC (no iq feedback) both are the same; for the SMC-SMDO
  the speed break is usually the larger, and the fair gain set bounds the larger of the two
  (:func:`worst_ms`).

Ms = max over 0 < theta <= pi of |S(e^{j theta})|, on a dense log grid refined around the peak. A loop
whose closed loop is unstable (spectral radius >= 1) has ``Ms = inf``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.optimize import minimize_scalar

from hil.config import GainSet, PlantConfig
from hil.control.base import NominalModel

CURRENT_MODELS = ("exact", "first-order", "ideal")


@dataclass(frozen=True)
class DiscreteSS:
    """x[k+1] = A x[k] + B u[k],  y[k] = C x[k] + D u[k]  (sample time ``ts``)."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    ts: float

    def freqresp(self, z: np.ndarray) -> np.ndarray:
        """H(z) at each point of ``z``; shape (len(z), n_out, n_in)."""
        z = np.atleast_1d(np.asarray(z, dtype=complex))
        n = self.a.shape[0]
        if n == 0:
            return np.broadcast_to(self.d, (len(z),) + self.d.shape).astype(complex)
        m = z[:, None, None] * np.eye(n)[None] - self.a[None]
        x = np.linalg.solve(m, np.broadcast_to(self.b, (len(z),) + self.b.shape))
        return self.c[None] @ x + self.d[None]


def _zoh(a: np.ndarray, b: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of x' = a x + b u over h."""
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a
    big[:n, n:] = b
    e = expm(big * h)
    return e[:n, :n], e[:n, n:]


# --------------------------------------------------------------------------------------------- plant
def plant_model(cfg: PlantConfig, current: str = "exact") -> DiscreteSS:
    """iq command u[k] (computed at t_k) -> [speed w [rad/s], iq [A]] sampled at t_k, one cycle delayed."""
    if current not in CURRENT_MODELS:
        raise ValueError(f"current must be one of {CURRENT_MODELS}, not {current!r}")
    m, mech = cfg.motor, cfg.mechanics
    kt = m.torque_constant
    j, b = mech.inertia_kgm2, mech.friction_nms_per_rad
    ts = 1.0 / cfg.simulation.cycle_hz
    if current == "ideal":
        # state [w, u_prev]; the measured iq at t_k is taken as the command held over [t_k, t_k+1)
        phi, gam = _zoh(np.array([[-b / j]]), np.array([[kt / j]]), ts)
        a_aug = np.block([[phi, gam], [np.zeros((1, 2))]])
        b_aug = np.array([[0.0], [1.0]])
        return DiscreteSS(a_aug, b_aug, np.eye(2), np.zeros((2, 1)), ts)
    if current == "first-order":
        wc = 2.0 * math.pi * cfg.current_loop.bandwidth_hz
        ac = np.array([[-wc, 0.0], [kt / j, -b / j]])
        bc = np.array([[wc], [0.0]])
        phi, gam = _zoh(ac, bc, ts)
        cx = np.array([[0.0, 1.0], [1.0, 0.0]])  # states [iq, w] -> outputs [w, iq]
    else:
        phi, gam, cx = _exact_current_loop(cfg)
    n = phi.shape[0]
    a_aug = np.zeros((n + 1, n + 1))
    a_aug[:n, :n] = phi
    a_aug[:n, n:] = gam
    b_aug = np.zeros((n + 1, 1))
    b_aug[n, 0] = 1.0
    c_aug = np.hstack([cx, np.zeros((2, 1))])
    return DiscreteSS(a_aug, b_aug, c_aug, np.zeros((2, 1)), ts)


def _exact_current_loop(cfg: PlantConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 10 kHz firmware loop + winding + shaft, lifted to one speed-loop cycle with iq* held.

    State z = [iq, w, integ_q, vq_applied]. One current-loop step (as :func:`current_pi_step` and
    :func:`run_cycle`): e = iq* - iq; integ += ki*Tc*e; vq_new = kp*e + integ + p*flux0*w; then the
    winding and shaft run over Tc under the *previous* vq; then vq_applied = vq_new.
    """
    from hil.plant.current_loop import pi_gains

    m, mech, cl = cfg.motor, cfg.mechanics, cfg.current_loop
    kt = m.torque_constant
    j, b = mech.inertia_kgm2, mech.friction_nms_per_rad
    rs, lq, flux, pp = m.rs_ohm, m.lq_h, m.flux_wb, m.pole_pairs
    _, _, kp, ki = pi_gains(m.rs_ohm, m.ld_h, m.lq_h, cl.bandwidth_hz, 1.0 / cl.rate_hz)
    tc = 1.0 / cl.rate_hz
    n_cur = round(cl.rate_hz / cfg.simulation.cycle_hz)
    # continuous winding + shaft, states [iq, w], input vq
    ac = np.array([[-rs / lq, -pp * flux / lq], [kt / j, -b / j]])
    bc = np.array([[1.0 / lq], [0.0]])
    ad, bd = _zoh(ac, bc, tc)
    ff = pp * flux if cl.decoupling else 0.0
    # z[n+1] = F z[n] + g iq*
    f = np.zeros((4, 4))
    g = np.zeros(4)
    f[0:2, 0:2] = ad
    f[0:2, 3] = bd[:, 0]
    f[2, :] = [-ki * tc, 0.0, 1.0, 0.0]
    g[2] = ki * tc
    # vq_new = kp*(r - iq) + integ_new + ff*w  with integ_new = integ + ki*tc*(r - iq)
    f[3, :] = [-kp - ki * tc, ff, 1.0, 0.0]
    g[3] = kp + ki * tc
    phi = np.eye(4)
    gam = np.zeros(4)
    for _ in range(n_cur):
        gam = f @ gam + g
        phi = f @ phi
    cx = np.array([[0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    return phi, gam[:, None], cx


# ---------------------------------------------------------------------------------------- controllers
def pi_ss(kp: float, ki: float, ts: float) -> DiscreteSS:
    """PI (inputs [w, iq], output iq*): u = kp*e + I, I += ki*ts*e, e = -w."""
    if ki == 0.0:  # a P controller: no integrator state (it would be an unreachable pole at z = 1)
        return DiscreteSS(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), np.array([[-kp, 0.0]]), ts)
    return DiscreteSS(np.array([[1.0]]), np.array([[-ki * ts, 0.0]]), np.array([[1.0]]),
                      np.array([[-kp, 0.0]]), ts)


def smc_ss(c: float, k1: float, g_sw: float, a0: float, ts: float,
           omega_o: float | None = None) -> DiscreteSS:
    """SMC on s = e + c*sigma, u = (c*e + k1*s)/a0 + g_sw*s [+ d_hat_new/a0]; inputs [w, iq].

    ``g_sw`` is the switching term's small-signal gain (k3/phi for sat). With ``omega_o`` the linear
    SMDO (l1 -> 2*wo, l2 -> wo^2 per unit observer error) is included; states [sigma, w_hat, d_hat].
    """
    # u = kp_e*e + ks*sigma with e = -w
    kp_e = (c + k1) / a0 + g_sw
    ks = c * (k1 / a0 + g_sw)
    if omega_o is None:
        if ks == 0.0:  # c = 0: a pure P controller, no state
            return DiscreteSS(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                              np.array([[-kp_e, 0.0]]), ts)
        return DiscreteSS(np.array([[1.0]]), np.array([[-ts, 0.0]]), np.array([[ks]]),
                          np.array([[-kp_e, 0.0]]), ts)
    wo = omega_o
    # sigma' = sigma - ts*w
    # w_hat' = w_hat + ts*(a0*iq - d_hat + 2*wo*(w - w_hat))
    # d_hat' = d_hat - ts*wo^2*(w - w_hat)
    a = np.array([[1.0, 0.0, 0.0],
                  [0.0, 1.0 - 2.0 * wo * ts, -ts],
                  [0.0, ts * wo * wo, 1.0]])
    b = np.array([[-ts, 0.0],
                  [2.0 * wo * ts, a0 * ts],
                  [-ts * wo * wo, 0.0]])
    # u = -kp_e*w + ks*sigma + (d_hat - ts*wo^2*(w - w_hat))/a0
    cm = np.array([[ks, ts * wo * wo / a0, 1.0 / a0]])
    d = np.array([[-kp_e - ts * wo * wo / a0, 0.0]])
    if ks == 0.0:
        # c = 0: sigma does not reach the output; drop it (else an unobservable pole sits at z = 1)
        a, b, cm = a[1:, 1:], b[1:], cm[:, 1:]
    return DiscreteSS(a, b, cm, d, ts)


def controller_model(name: str, gains: GainSet, model: NominalModel, *,
                     sign_gain: float = 0.0) -> DiscreteSS:
    """The linearised controller ``name`` of a gain set: its registered ``linearise`` (the module docstring
    says what the built-in ones model; :mod:`hil.control.registry`)."""
    from hil.control import registry

    spec = registry.get(name)
    return spec.linearise(gains.of(name), model, sign_gain)


# ------------------------------------------------------------------------------------------------ loop
@dataclass(frozen=True)
class Loop:
    """A controller closed around the plant, broken at ``break_at`` for its loop transfer."""

    plant: DiscreteSS
    ctrl: DiscreteSS
    break_at: str = "input"

    def __post_init__(self) -> None:
        if self.break_at not in ("input", "speed"):
            raise ValueError(f"break_at must be 'input' or 'speed', not {self.break_at!r}")

    @property
    def ts(self) -> float:
        return self.plant.ts

    def loop_gain(self, theta: np.ndarray) -> np.ndarray:
        """L(e^{j theta}) (negative-feedback convention: S = 1/(1 + L))."""
        z = np.exp(1j * np.atleast_1d(np.asarray(theta, dtype=float)))
        g = self.plant.freqresp(z)  # (N, 2, 1)
        k = self.ctrl.freqresp(z)  # (N, 1, 2)
        if self.break_at == "input":
            return -(k @ g)[:, 0, 0]
        gw, gi = g[:, 0, 0], g[:, 1, 0]
        kw, ki = k[:, 0, 0], k[:, 0, 1]
        return -kw * gw / (1.0 - ki * gi)

    def closed_loop_poles(self) -> np.ndarray:
        p, c = self.plant, self.ctrl
        if np.any(p.d):
            raise ValueError("plant must have no direct feed-through (it carries the command delay)")
        a_cl = np.block([[p.a + p.b @ c.d @ p.c, p.b @ c.c], [c.b @ p.c, c.a]])
        return np.linalg.eigvals(a_cl)

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.closed_loop_poles())))

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0 - 1e-9

    def sensitivity(self, theta: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + self.loop_gain(theta))

    def ms(self, n: int = 4000) -> tuple[float, float]:
        """(Ms, frequency of the peak [rad/s]); (inf, nan) if the closed loop is unstable."""
        if not self.stable:
            return math.inf, math.nan
        theta = np.concatenate([np.geomspace(1e-6, math.pi, n), [math.pi]])
        mag = np.abs(self.sensitivity(theta))
        i = int(np.argmax(mag))
        lo = theta[max(i - 1, 0)]
        hi = theta[min(i + 1, len(theta) - 1)]
        best_t, best = theta[i], mag[i]
        if hi > lo:
            res = minimize_scalar(lambda th: -abs(self.sensitivity(np.array([th]))[0]), bounds=(lo, hi),
                                  method="bounded", options={"xatol": 1e-10})
            if -res.fun > best:
                best_t, best = float(res.x), float(-res.fun)
        return float(best), float(best_t / self.ts)

    def margins(self, n: int = 20000) -> dict[str, float]:
        """Gain margin (factor), phase margin [deg] and their frequencies [rad/s] from the grid."""
        theta = np.geomspace(1e-6, math.pi, n)
        lg = self.loop_gain(theta)
        gm, w_gm = math.inf, math.nan
        im = lg.imag
        for i in np.nonzero(np.sign(im[:-1]) != np.sign(im[1:]))[0]:
            # refine the phase crossover by bisection on Im(L)
            lo, hi = theta[i], theta[i + 1]
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                if np.sign(self.loop_gain(np.array([mid]))[0].imag) == np.sign(im[i]):
                    lo = mid
                else:
                    hi = mid
            val = self.loop_gain(np.array([0.5 * (lo + hi)]))[0]
            if val.real < 0 and 1.0 / abs(val) < gm:
                gm, w_gm = 1.0 / abs(val), 0.5 * (lo + hi) / self.ts
        mag = np.abs(lg)
        pm, w_pm = math.inf, math.nan
        for i in np.nonzero((mag[:-1] - 1.0) * (mag[1:] - 1.0) < 0)[0]:
            lo, hi = theta[i], theta[i + 1]
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                if (abs(self.loop_gain(np.array([mid]))[0]) - 1.0) * (mag[i] - 1.0) > 0:
                    lo = mid
                else:
                    hi = mid
            val = self.loop_gain(np.array([0.5 * (lo + hi)]))[0]
            margin = 180.0 + math.degrees(math.atan2(val.imag, val.real))
            margin = (margin + 180.0) % 360.0 - 180.0
            if abs(margin) < abs(pm):
                pm, w_pm = margin, 0.5 * (lo + hi) / self.ts
        return {"gain_margin": gm, "gain_margin_w": w_gm, "phase_margin_deg": pm, "crossover_w": w_pm}


def nominal(cfg: PlantConfig) -> NominalModel:
    from hil.control import nominal_model

    return nominal_model(cfg)


def loop(name: str, gains: GainSet, cfg: PlantConfig, *, break_at: str = "input",
         current: str = "exact", sign_gain: float = 0.0) -> Loop:
    """The linearised speed loop of controller ``name`` with gain set ``gains`` on plant ``cfg``."""
    return Loop(plant_model(cfg, current), controller_model(name, gains, nominal(cfg), sign_gain=sign_gain),
                break_at)


def sensitivity_peak(name: str, gains: GainSet, cfg: PlantConfig, *, break_at: str = "input",
                     current: str = "exact", sign_gain: float = 0.0) -> float:
    """Ms of controller ``name``'s linearised loop (``inf`` if its closed loop is unstable)."""
    return loop(name, gains, cfg, break_at=break_at, current=current, sign_gain=sign_gain).ms()[0]


def pi_equivalent(c: float, k1: float, g_sw: float, a0: float) -> tuple[float, float]:
    """(kp, ki) of the PI that an SMC is inside its boundary layer (no observer)."""
    return (c + k1) / a0 + g_sw, c * (k1 / a0 + g_sw)


def worst_ms(name: str, gains: GainSet, cfg: PlantConfig, *, current: str = "exact",
             sign_gain: float = 0.0, n: int = 4000) -> float:
    """The larger Ms of the loop broken at the plant input and at the measured speed.

    For PI and SMC (no iq feedback) the two coincide, so only a controller with an observer (which feeds
    back the measured iq) is broken at the speed too; for SMC-SMDO the speed break is usually the larger.
    The fair gain set bounds this value.
    """
    from hil.control import has_observer

    vals = [loop(name, gains, cfg, break_at=b, current=current, sign_gain=sign_gain).ms(n)[0]
            for b in (("input", "speed") if has_observer(name) else ("input",))]
    return max(vals)
