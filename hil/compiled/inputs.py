"""The compiled loop's flat inputs, built from the same objects the Python nodes are built from: a
:class:`~hil.node.plant_model.PlantModel` (plant parameter groups, schedule, sensor faults and their noise
generator), the controller from :func:`hil.control.make_controller`, and the DBC (quantisers, the speed
request's period).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.canbus.codec import Codec, dbc_path
from hil.compiled.loop import (L_A0, L_C, L_ENV, L_FLUX, L_IMAX, L_J0, L_K1, L_K3, L_KI, L_KIND, L_KP, L_L1,
                               L_L2, L_LD, L_LQ, L_MARGIN, L_OBS, L_PHI, L_PHI0, L_PP, L_RS, L_SIGN, L_TS, L_VDC,
                               L_VENV, LAW_PI, LAW_SMC, NL, NQ, Q_CMD_ID, Q_CMD_IQ, Q_FB_ID, Q_FB_IQ, Q_FB_SPEED,
                               Q_REQ_SPEED, Q_ST_VDC, SF_NOISE, SF_OFFSET, SF_STUCK)
from hil.config import BUS_FAULTS, GainSet, PlantConfig, Scenario
from hil.control import make_controller, nominal_model
from hil.control.pi import PiController
from hil.control.smc import SmcController
from hil.node.plant import PLANT_MESSAGES
from hil.node.plant_model import ENERGY_EVERY, PlantModel
from hil.plant.system import drive_record

#: (message, signal) of each quantiser row of the loop
QUANTISED = {Q_FB_SPEED: ("INV_Feedback", "Fb_Speed"), Q_FB_IQ: ("INV_Feedback", "Fb_Iq"),
             Q_FB_ID: ("INV_Feedback", "Fb_Id"), Q_CMD_IQ: ("MCU_CurrentCmd", "CurrentCmd_IqRef"),
             Q_CMD_ID: ("MCU_CurrentCmd", "CurrentCmd_IdRef"),
             Q_REQ_SPEED: ("VCU_SpeedRequest", "SpeedReq_Speed"), Q_ST_VDC: ("INV_Status", "InvSt_Vdc")}
#: the drive group's firmware fields (current-loop gains and its nominal machine): they keep the nominal
#: values when the true machine differs; the rest of the group (DC link, current limit, timing) is hardware
FIRMWARE_FIELDS = ("kpd", "kid", "kpq", "kiq", "ld0", "lq0", "flux0", "pp0", "rs0", "decouple")
SENSOR_KINDS = {"speed-offset": SF_OFFSET, "speed-noise": SF_NOISE, "speed-stuck": SF_STUCK}

_dbc_cache: dict[tuple[str, int, int], tuple[np.ndarray, float, float] | None] = {}


def _schedule_fits() -> bool:
    """The plant's frame schedule the loop assumes: the speed request in phase 0, before the feedback, and
    INV_Status (whose Vdc the controller's envelope follows) after it."""
    order = list(PLANT_MESSAGES)
    return (PLANT_MESSAGES.get("VCU_SpeedRequest") == 0 and "INV_Status" in PLANT_MESSAGES
            and order.index("VCU_SpeedRequest") < order.index("INV_Feedback") < order.index("INV_Status"))


def dbc_facts(dbc: Path | None = None) -> tuple[np.ndarray, float, float] | None:
    """The loop's quantiser rows and the GenMsgCycleTime [s] of VCU_SpeedRequest and INV_Status from the DBC,
    cached per file path, size and mtime; None if a loop signal is not linear or the plant's frame schedule
    is not the one the loop assumes (the compiled loop then does not apply)."""
    dbc = dbc_path(dbc)
    st = dbc.stat()
    key = (str(dbc), st.st_size, st.st_mtime_ns)
    if key not in _dbc_cache:
        codec = Codec(dbc)
        q = np.zeros((NQ, 4))
        facts: tuple[np.ndarray, float, float] | None = (q, codec.cycle_time_s("VCU_SpeedRequest"),
                                                          codec.cycle_time_s("INV_Status"))
        for row, (msg, sig) in QUANTISED.items():
            terms = codec.quantiser(msg).linear_terms(sig)
            if terms is None:
                facts = None
                break
            q[row] = terms
        if not _schedule_fits():
            facts = None
        _dbc_cache[key] = facts
    return _dbc_cache[key]


@dataclass
class LockstepInputs:
    """Everything :func:`hil.compiled.loop.run_lockstep` needs for one run."""

    machine: np.ndarray
    drive: np.ndarray
    load_rec: np.ndarray
    t: np.ndarray
    ref: np.ndarray
    load: np.ndarray
    grade: np.ndarray
    ev_k: np.ndarray
    ev_v: np.ndarray
    sf: np.ndarray
    noise: np.ndarray
    law: np.ndarray
    q: np.ndarray
    cycle_s: float
    periods: np.ndarray  # hil.compiled.loop.P_*: the frame schedule and the energy series' sampling
    model: PlantModel  # the plant model the inputs come from: it takes the run's end state (finish_model)
    vehicle_speed: Callable[[np.ndarray], np.ndarray]
    load_name: str = "bench"  # the scenario's load model (the controller's nominal inertia includes it)


def has_bus_faults(scenario: Scenario) -> bool:
    return any(e.kind in BUS_FAULTS for e in scenario.faults)


def controller_law(controller: object) -> np.ndarray | None:
    """The law vector of a controller built by make_controller; None for a kind the loop does not know."""
    law = np.zeros(NL)
    m = getattr(controller, "model", None)
    if m is None:
        return None
    law[L_A0], law[L_TS], law[L_IMAX], law[L_J0] = m.a0, m.ts_s, m.i_max_a, m.inertia_kgm2
    env = m.machine
    if env is not None:  # the terms of NominalModel.iq_limits, computed the same way
        law[L_ENV], law[L_VENV] = 1.0, env.vdc_v / math.sqrt(3.0) * (1.0 - env.voltage_margin)
        law[L_VDC], law[L_MARGIN] = env.vdc_v, env.voltage_margin
        law[L_RS], law[L_LD], law[L_LQ], law[L_FLUX] = env.rs_ohm, env.ld_h, env.lq_h, env.flux_wb
        law[L_PP] = float(env.pole_pairs)
    if type(controller) is PiController:
        law[L_KIND], law[L_KP], law[L_KI] = LAW_PI, controller.kp, controller.ki
        return law
    if type(controller) is SmcController:
        law[L_KIND] = LAW_SMC
        c = controller
        law[L_C], law[L_K1], law[L_K3], law[L_PHI] = c.c, c.k1, c.k3, c.phi
        law[L_SIGN] = 1.0 if controller.switching == "sign" else 0.0
        obs = controller.observer
        if obs is not None:
            law[L_OBS], law[L_L1], law[L_L2], law[L_PHI0] = 1.0, obs.l1, obs.l2, obs.phi0
        return law
    return None


def build_inputs(scenario: Scenario, controller: str, gains: GainSet, plant_cfg: PlantConfig,
                 nominal_cfg: PlantConfig | None = None, dbc: Path | None = None) -> LockstepInputs | None:
    """The run's inputs, or None where the compiled loop does not apply (bus faults, an unknown controller
    kind, a non-linear loop signal). ``nominal_cfg`` (default ``plant_cfg``) is what the speed controller
    and the current loop's firmware were tuned to; ``plant_cfg`` is the true machine."""
    plant = plant_inputs(scenario, plant_cfg, nominal_cfg, dbc)
    return None if plant is None else with_controller(plant, controller, gains, nominal_cfg or plant_cfg)


def with_controller(plant: LockstepInputs, controller: str, gains: GainSet,
                    nominal_cfg: PlantConfig) -> LockstepInputs | None:
    """``plant`` (from :func:`plant_inputs`) with the named controller, tuned to ``nominal_cfg``."""
    law = controller_law(make_controller(controller, gains, nominal_model(nominal_cfg, plant.load_name)))
    return None if law is None else dataclasses.replace(plant, law=law)


def plant_inputs(scenario: Scenario, plant_cfg: PlantConfig, nominal_cfg: PlantConfig | None = None,
                 dbc: Path | None = None) -> LockstepInputs | None:
    """Everything but the controller (``law`` empty); None where the compiled loop does not apply.
    ``dbc``: the DBC whose quantisation the frames get (default :func:`hil.canbus.codec.dbc_path`)."""
    facts = dbc_facts(dbc)
    if facts is None or has_bus_faults(scenario):
        return None
    q, vcu_period_s, status_period_s = facts
    node = PlantModel(plant_cfg, scenario)
    plant = node.plant
    drive = plant.drive.copy()
    if nominal_cfg is not None:
        nominal = drive_record(nominal_cfg)
        for name in FIRMWARE_FIELDS:
            drive[name] = nominal[name]
    sched = node.schedule
    ev_k = np.array(sorted(sched.param_events), dtype=np.int64)
    ev_v = np.full((len(ev_k), 4), np.nan)
    for i, k in enumerate(ev_k):
        e = sched.param_events[int(k)]
        for j, v in enumerate((e.inertia_kgm2, e.rs_ohm, e.flux_wb,
                               None if e.vdc_v is None else e.vdc_v / math.sqrt(3.0))):
            if v is not None:
                ev_v[i, j] = v
    sf = np.array([(SENSOR_KINDS[e.kind], e.t, e.t + e.duration_s, e.value or 0.0)
                   for e in node.sensor_faults], dtype=float).reshape(-1, 4)
    t_cycle = np.arange(sched.n_cycles) * sched.cycle_s  # the node's k * cycle_s
    draws = sum(int(np.count_nonzero((row[1] <= t_cycle) & (t_cycle < row[2])))
                for row in sf if row[0] == SF_NOISE)
    noise = node.sensor.rng.standard_normal(draws) if draws else np.zeros(0)
    to_kmh = plant.load_model.speed_kmh
    return LockstepInputs(machine=plant.machine.copy(), drive=drive, load_rec=plant.load_params.copy(),
                          t=np.asarray(sched.t, dtype=float), ref=sched.speed_ref_rpm,
                          load=sched.load_torque_nm, grade=sched.grade_pct, ev_k=ev_k,
                          ev_v=ev_v, sf=sf, noise=noise, law=np.zeros(0), q=q, cycle_s=sched.cycle_s,
                          periods=np.array([round(vcu_period_s / sched.cycle_s),
                                            round(status_period_s / sched.cycle_s), PLANT_MESSAGES["INV_Status"],
                                            ENERGY_EVERY], dtype=np.int64), model=node,
                          vehicle_speed=(lambda w: to_kmh(plant_cfg, w)) if to_kmh is not None else np.zeros_like,
                          load_name=scenario.load)
