"""The drive's torque envelope and what it implies, computed from the plant config alone (no simulation).

The torque the drive can make at a speed (peak current and the voltage circle at id = 0), the corner speed,
the DC-link voltage a torque needs, and the fastest possible speed rise (10-90 %) on J dw/dt = T_max(w) - B w:
the limits ``hil report`` and ``tools/tune_fair.py`` hold every controller against.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from hil.config import PlantConfig

RAD_S_PER_RPM = math.pi / 30.0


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
    """T_max(w): the motoring edge of the torque-speed envelope (MTPA and field weakening when the inverter
    does them, else id = 0: Kt * max_iq(w))."""
    if not cfg.inverter.field_weakening:
        return cfg.motor.torque_constant * max_iq_a(w_mech, cfg)
    from hil.plant.envelope import max_torque

    m = cfg.motor
    return max_torque(1.0, m.pole_pairs * w_mech, cfg.inverter.v_max, cfg.inverter.i_max_a, m.rs_ohm, m.ld_h,
                      m.lq_h, m.flux_wb, float(m.pole_pairs))[0]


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



def physics_facts(cfg: PlantConfig, target_rpm: float, paper_rise_s: float | None = None) -> dict:
    """The numbers the report's 'where we differ' section states, all computed from the plant config;
    ``paper_rise_s``: the paper's rise time, for the inertia that would make the envelope that slow."""
    from scipy.optimize import brentq

    m, mech, inv = cfg.motor, cfg.mechanics, cfg.inverter
    rated_w = m.rated_speed_rpm * RAD_S_PER_RPM
    t_rated = max_torque_nm(rated_w, cfg)
    env = envelope_rise_time_s(cfg, target_rpm)

    def rise_with_j(j: float) -> float:
        mech_j = mech.model_copy(update={"inertia_kgm2": j})
        return envelope_rise_time_s(cfg.model_copy(update={"mechanics": mech_j}), target_rpm)

    j_for_paper = None
    if paper_rise_s is not None:
        try:
            j_for_paper = brentq(lambda j: rise_with_j(j) - paper_rise_s, 1e-3, 10.0)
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

