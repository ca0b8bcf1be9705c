"""The lock-step cycle of :mod:`hil.app.sim` as one numba kernel: rest-of-bus VCU, the plant node's sensors
(with the scenario's sensor faults), the DBC quantisation of the three loop frames, the controller node and
its law, the plant node's parameter events, physics step and record.

It composes the same compiled functions the Python nodes call (the plant's :func:`run_cycle`, the
controllers' ``*_law``), so both paths compute the same numbers operation for operation; what is
re-expressed here is only the nodes' bookkeeping (which value goes where in cycle k), and the equality
test (tests/unit/test_compiled.py) holds it to the node path bit for bit.

Inputs are flat arrays (see :mod:`hil.compiled.inputs` for how they are built):

- ``q``: 6 x 4 quantiser terms (scale, offset, lo, hi) for Fb_Speed, Fb_Iq, Fb_Id, CurrentCmd_IqRef,
  CurrentCmd_IdRef, SpeedReq_Speed;
- ``law``: the controller (:data:`LAW_FIELDS`);
- ``machine``, ``drive``, ``load_rec``: the plant kernel's parameter groups (one-record structured arrays);
- ``ev_k``, ``ev_v``: parameter events (cycle, then J, Rs, flux, v_max with NaN for "unchanged");
- ``sf``: sensor faults in scenario order (kind, t_start, t_end, value), ``noise``: the standard normal
  draws of the node's generator, in the order the node would draw them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from hil.control.pi import pi_law
from hil.control.smc import smc_law
from hil.control.smdo import smdo_law
from hil.plant.envelope import iq_limits
from hil.plant.loads import NU, U_GRADE, U_TORQUE
from hil.plant.battery import ocv
from hil.plant.state import X_T, X_VDC
from hil.plant.system import RPM_PER_RAD_S, X_ID, X_IQ, X_TE, X_TL, X_VLIM, X_W, run_cycle

RAD_S_PER_RPM = 2.0 * math.pi / 60.0

# quantiser rows
Q_FB_SPEED, Q_FB_IQ, Q_FB_ID, Q_CMD_IQ, Q_CMD_ID, Q_REQ_SPEED, Q_ST_VDC, NQ = range(8)
# the frame schedule (``periods``): VCU_SpeedRequest's period, INV_Status's period and phase [cycles], and how
# often the plant model samples its energy series (hil.node.plant_model.ENERGY_EVERY)
P_VCU, P_STATUS, P_STATUS_PHASE, P_ENERGY, NP = range(5)
# a measured DC voltage this close to the controller's changes nothing (hil.control.base.VDC_DEADBAND_V)
VDC_DEADBAND_V = 0.05
# the controller: kind and its parameters
#: ... and the nominal machine of its envelope limit (``envelope`` 0: +-i_max alone; ``v_env``: the voltage
#: radius NominalModel.iq_limits uses, Vdc/sqrt(3) (1 - margin))
#: (``vdc``, ``margin``: the DC voltage the envelope is at, which follows INV_Status, and the voltage margin)
LAW_FIELDS = ("kind", "kp", "ki", "c", "k1", "k3", "phi", "use_sign", "observer", "l1", "l2", "phi0",
              "a0", "ts", "i_max", "j0", "envelope", "v_env", "rs", "ld", "lq", "flux", "pp", "vdc", "margin")
(L_KIND, L_KP, L_KI, L_C, L_K1, L_K3, L_PHI, L_SIGN, L_OBS, L_L1, L_L2, L_PHI0, L_A0, L_TS, L_IMAX, L_J0,
 L_ENV, L_VENV, L_RS, L_LD, L_LQ, L_FLUX, L_PP, L_VDC, L_MARGIN, NL) = range(26)
LAW_PI, LAW_SMC = 0, 1
# sensor faults
SF_OFFSET, SF_NOISE, SF_STUCK = 0, 1, 2
# record columns: hil.node.plant.RECORD_FIELDS and hil.node.ctrl.CTRL_RECORD_FIELDS (checked on import of
# hil.compiled)
N_PLANT_FIELDS = 14
N_CTRL_FIELDS = 7
# rows of the controller's envelope-limit memo (powers of two): few for a short run (allocating costs),
# more for a long one (a drive cycle revisits the speeds it passed before)
LIMIT_MEMO_SHORT, LIMIT_MEMO_LONG, LONG_RUN_CYCLES = 4096, 65536, 100_000
# status: OK, or OUT_OF_RANGE + the quantiser row of the value that left its DBC range
OK, OUT_OF_RANGE = 0, 1


@njit(cache=True)
def quantise(v: float, q: np.ndarray, row: int) -> tuple[float, bool]:
    """The bus round trip of one linear signal (Quantiser.q): (decoded value, whether it was in range)."""
    scale = q[row, 0]
    offset = q[row, 1]
    raw = np.rint((v - offset) / scale)
    return raw * scale + offset, q[row, 2] <= v <= q[row, 3]


@njit(cache=True)
def faulty_speed(speed: float, t: float, sf: np.ndarray, noise: np.ndarray, state: np.ndarray) -> float:
    """PlantNode._faulty_speed; ``state`` = [stuck (0/1), stuck value, next noise draw]."""
    for i in range(sf.shape[0]):
        kind = int(sf[i, 0])
        active = sf[i, 1] <= t < sf[i, 2]
        if kind == SF_STUCK:
            if active and state[0] == 0.0:
                state[1] = speed
            state[0] = 1.0 if active else 0.0
        elif active and kind == SF_OFFSET:
            speed += sf[i, 3]
        elif active and kind == SF_NOISE:
            j = int(state[2])
            speed += 0.0 + sf[i, 3] * noise[j]
            state[2] = j + 1
    return state[1] if state[0] != 0.0 else speed


@njit(cache=True)
def law_limits(law: np.ndarray, speed_rpm: float) -> tuple[float, float]:
    """NominalModel.iq_limits: (lo, hi) of iq* at the measured speed, by the same envelope function."""
    if law[L_ENV] == 0.0:
        return -law[L_IMAX], law[L_IMAX]
    return iq_limits(speed_rpm * RAD_S_PER_RPM, law[L_VENV], law[L_IMAX], law[L_RS], law[L_LD], law[L_LQ],
                     law[L_FLUX], law[L_PP])


@njit(cache=True)
def cached_limits(law: np.ndarray, speed_rpm: float, memo: np.ndarray) -> tuple[float, float]:
    """:func:`law_limits` remembered per measured speed and DC voltage: a run's nominal machine is fixed, the
    measured speed takes few values (the DBC's 0.0625 rpm steps) and the DC voltage the envelope is at moves
    only with INV_Status, so most cycles find their (lo, hi) here; a pure function's memo gives the same
    bits. ``memo`` rows: (speed, Vdc, lo, hi), NaN where empty; direct-mapped by the speed's step count.
    Zero is not remembered (-0.0 == 0.0 as keys)."""
    row = memo[int(speed_rpm * 16.0) & (memo.shape[0] - 1)]
    if row[0] == speed_rpm and row[1] == law[L_VDC] and speed_rpm != 0.0:
        return row[2], row[3]
    lo, hi = law_limits(law, speed_rpm)
    row[0], row[1], row[2], row[3] = speed_rpm, law[L_VDC], lo, hi
    return lo, hi


@njit(cache=True)
def control_step(law: np.ndarray, cs: np.ndarray, speed_ref: float, speed: float, iq: float,
                 memo: np.ndarray) -> tuple:
    """The controller's step on the quantised feedback; ``cs`` = [integrator or sigma, w_hat, d_hat].
    Returns (iq*, d_hat [N*m], s)."""
    lo, hi = cached_limits(law, speed, memo)
    if int(law[L_KIND]) == LAW_PI:
        iq_ref, cs[0] = pi_law(law[L_KP], law[L_KI], law[L_TS], lo, hi, cs[0], speed_ref, speed)
        return iq_ref, 0.0, 0.0
    observer = law[L_OBS] != 0.0
    d_hat = 0.0
    if observer:
        cs[1], cs[2] = smdo_law(law[L_A0], law[L_TS], law[L_L1], law[L_L2], law[L_PHI0], cs[1], cs[2],
                                speed * RAD_S_PER_RPM, iq)
        d_hat = cs[2]
    iq_ref, s, cs[0] = smc_law(law[L_C], law[L_K1], law[L_K3], law[L_PHI], law[L_SIGN] != 0.0, law[L_A0],
                               law[L_TS], lo, hi, cs[0], speed_ref, speed, observer, d_hat)
    return iq_ref, law[L_J0] * d_hat, s


@njit(cache=True)
def plant_vdc(drive: np.ndarray, x: np.ndarray) -> float:
    """Plant.vdc_v, INV_Status's InvSt_Vdc: the battery's terminals at its last current (its open-circuit
    voltage before the first step), or the supply's."""
    d = drive[0]
    if d.battery > 0.5:
        return x[X_VDC] if x[X_T] > 0.0 else ocv(d, d.soc0)
    return d.vmax * math.sqrt(3.0)


@njit(cache=True)
def follow_vdc(law: np.ndarray, vdc: float) -> None:
    """SpeedLoop.on_status (NominalModel.at_vdc): the controller's envelope moves to the measured DC voltage
    unless that is within the deadband of the one it has."""
    if law[L_ENV] == 0.0 or abs(vdc - law[L_VDC]) < VDC_DEADBAND_V:
        return
    law[L_VDC] = vdc
    law[L_VENV] = vdc / math.sqrt(3.0) * (1.0 - law[L_MARGIN])


@njit(cache=True)
def run_lockstep(machine: np.ndarray, drive: np.ndarray, load_rec: np.ndarray, x: np.ndarray, t: np.ndarray,
                 ref: np.ndarray, load: np.ndarray, grade: np.ndarray, ev_k: np.ndarray, ev_v: np.ndarray,
                 sf: np.ndarray, noise: np.ndarray, law: np.ndarray, q: np.ndarray, cycle_s: float,
                 periods: np.ndarray, plant_rows: np.ndarray, ctrl_rows: np.ndarray,
                 energy_x: np.ndarray) -> tuple[int, int]:
    """Run every cycle of ``t`` in place (``x`` the plant state, ``law`` the controller's, rows the records:
    (field, cycle), the fields of hil.node's record layouts,
    ``energy_x`` the plant state after every ``periods[P_ENERGY]``-th cycle and the last); (cycles done,
    status)."""
    n = t.shape[0]
    cs = np.zeros(3)
    sensor = np.zeros(3)
    speed_ref_c = 0.0
    iq_cmd = 0.0
    id_cmd = 0.0
    n_ev = ev_k.shape[0]
    i_ev = 0
    u = np.zeros(NU)
    i_energy = 0
    memo = np.full((LIMIT_MEMO_LONG if n > LONG_RUN_CYCLES else LIMIT_MEMO_SHORT, 4), np.nan)
    for k in range(n):
        if k % periods[P_VCU] == 0:  # VCU_SpeedRequest
            speed_ref_c, ok = quantise(ref[k], q, Q_REQ_SPEED)
            if not ok:
                return k, OUT_OF_RANGE + Q_REQ_SPEED
        speed = x[X_W] * RPM_PER_RAD_S  # INV_Feedback
        if sf.shape[0]:
            speed = faulty_speed(speed, k * cycle_s, sf, noise, sensor)
        fb_speed, ok1 = quantise(speed, q, Q_FB_SPEED)
        fb_iq, ok2 = quantise(x[X_IQ], q, Q_FB_IQ)
        _fb_id, ok3 = quantise(x[X_ID], q, Q_FB_ID)
        if not (ok1 and ok2 and ok3):
            return k, OUT_OF_RANGE + (Q_FB_SPEED if not ok1 else (Q_FB_IQ if not ok2 else Q_FB_ID))
        if k == 0:  # the controller node's first feedback: bumpless reset from the measured speed
            cs[1] = fb_speed * RAD_S_PER_RPM
        iq_ref, d_hat_nm, s = control_step(law, cs, speed_ref_c, fb_speed, fb_iq, memo)
        ctrl_rows[0, k] = k
        ctrl_rows[1, k] = speed_ref_c
        ctrl_rows[2, k] = fb_speed
        ctrl_rows[3, k] = iq_ref
        ctrl_rows[4, k] = d_hat_nm
        ctrl_rows[5, k] = s
        ctrl_rows[6, k] = 1.0  # ControllerState.RUN
        cmd_iq, ok1 = quantise(iq_ref, q, Q_CMD_IQ)  # MCU_CurrentCmd
        cmd_id, ok2 = quantise(0.0, q, Q_CMD_ID)
        if not (ok1 and ok2):
            return k, OUT_OF_RANGE + (Q_CMD_IQ if not ok1 else Q_CMD_ID)
        if k % periods[P_STATUS] == periods[P_STATUS_PHASE]:  # INV_Status, after INV_Feedback: the next step's
            vdc, ok = quantise(plant_vdc(drive, x), q, Q_ST_VDC)
            if not ok:
                return k, OUT_OF_RANGE + Q_ST_VDC
            follow_vdc(law, vdc)
        while i_ev < n_ev and ev_k[i_ev] == k:  # the plant node's parameter event of cycle k
            parameter_event(machine, drive, ev_v[i_ev])
            i_ev += 1
        u[U_TORQUE] = load[k]
        u[U_GRADE] = grade[k]
        advance(machine, drive, load_rec, x, u, plant_rows, k, t[k], ref[k], grade[k], iq_cmd, id_cmd)
        iq_cmd = cmd_iq
        id_cmd = cmd_id
        if (k + 1) % periods[P_ENERGY] == 0 or k + 1 == n:  # PlantModel._sample_energy
            energy_x[i_energy] = x
            i_energy += 1
    return n, OK


@njit(cache=True)
def parameter_event(machine: np.ndarray, drive: np.ndarray, v: np.ndarray) -> None:
    """Plant.set_params: J, Rs, flux of the true machine and the DC link's v_max (NaN: unchanged)."""
    m = machine[0]
    if not math.isnan(v[0]):
        m.j = v[0]
    if not math.isnan(v[1]):
        m.rs = v[1]
    if not math.isnan(v[2]):
        m.flux = v[2]
    if not math.isnan(v[3]):
        drive[0].vmax = v[3]


@njit(cache=True)
def advance(machine: np.ndarray, drive: np.ndarray, load_rec: np.ndarray, x: np.ndarray, u: np.ndarray,
            rows: np.ndarray, k: int, t: float, ref: float, grade: float, iq_cmd: float, id_cmd: float) -> None:
    """PlantNode.advance with the inverter running: record the state at t_k (column k of ``rows``: one row
    per field, so each signal comes out contiguous), step the physics over cycle k. The vehicle-speed row holds the shaft speed [rad/s] after the step; the caller converts it with the
    load model's own function."""
    speed = x[X_W] * RPM_PER_RAD_S
    iq = x[X_IQ]
    i_d = x[X_ID]
    run_cycle(x, machine, drive, load_rec, iq_cmd, id_cmd, True, u)
    tl = x[X_TL]
    r = rows[:, k]
    r[0] = t
    r[1] = speed
    r[2] = ref
    r[3] = iq
    r[4] = i_d
    r[5] = iq_cmd
    r[6] = id_cmd
    r[7] = x[X_TE]
    r[8] = tl
    r[9] = tl + machine[0].b * x[X_W]
    r[10] = x[X_W]
    r[11] = grade
    r[12] = 1.0  # InverterState.RUN
    r[13] = x[X_VLIM]


@njit(cache=True, parallel=True)
def run_batch(machine: np.ndarray, drive: np.ndarray, load_rec: np.ndarray, x: np.ndarray, t: np.ndarray,
              ref: np.ndarray, load: np.ndarray, grade: np.ndarray, ev_k: np.ndarray, ev_v: np.ndarray,
              n_ev: np.ndarray, sf: np.ndarray, n_sf: np.ndarray, noise: np.ndarray, law: np.ndarray,
              q: np.ndarray, cycle_s: float, periods: np.ndarray, plant_rows: np.ndarray, ctrl_rows: np.ndarray,
              energy_x: np.ndarray, status: np.ndarray) -> None:
    """:func:`run_lockstep` for every member (first axis) in parallel; ``status[i]`` = (cycles, code)."""
    for i in prange(x.shape[0]):
        done, code = run_lockstep(machine[i], drive[i], load_rec[i], x[i], t, ref[i], load[i], grade[i],
                                  ev_k[i, : n_ev[i]], ev_v[i, : n_ev[i]], sf[i, : n_sf[i]], noise[i], law[i], q,
                                  cycle_s, periods, plant_rows[i], ctrl_rows[i], energy_x[i])
        status[i, 0] = done
        status[i, 1] = code
