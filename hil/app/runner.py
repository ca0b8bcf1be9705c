"""`hil run`: start hil-plant and hil-ctrl as two processes on one bus, run a scenario, stop both, measure.

Bus choice (``--bus auto``): vcan0 where it exists; otherwise python-can's udp_multicast inside a private
network namespace that this process creates for itself and its children (only ``lo``, so no multicast
leaves the machine); otherwise a one-line error that says what is missing.
"""

from __future__ import annotations

import functools
import json
import os
import random
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.canbus import netns
from hil.canbus.bus import DEFAULT_MULTICAST_GROUP, vcan_available
from hil.analysis.verdict import verdict
from hil.canbus.codec import Codec, dbc_path
from hil.config import BUS_FAULTS, Scenario, gain_set
from hil.app.lifecycle import StopSignals, child_env, deferred_stop_signals, keep_whole_lines
from hil.errors import BusError, HilError, RecordingError
from hil.analysis.metrics import compute_metrics
from hil.control import has_observer
from hil.plugins import plugin_args
from hil.record.signals import load as load_signals
from hil.record.outputs import atomic_json, atomic_write, check_out_dir, remove_partial
from hil.record.signals import SIGNAL_KEYS, merge, save

STOP_GRACE_S = 10.0
# A fresh interpreter's `import can` on the reference host (2 vCPU, shared: median 0.13 s, 0.2 s loaded);
# `hil run`'s limits are set for that and stretched by how much slower the measured figure is here.
CALIBRATION_IMPORT = "import can"
CALIBRATION_REF_S = 0.25
WAIT_PEER_S = 15.0  # hil-plant's --wait-peer default


@functools.cache
def startup_slowness() -> float:
    """How many times slower than the reference host a process starts here (>= 1), measured once per
    process: a fresh interpreter running CALIBRATION_IMPORT (e.g. ~12x in an emulated QEMU guest)."""
    t0 = time.monotonic()
    try:
        subprocess.run([sys.executable, "-c", CALIBRATION_IMPORT], capture_output=True, timeout=600, check=True)
    except (OSError, subprocess.SubprocessError):
        pass  # the daemons will say what is wrong; the time spent still measures this machine
    return max(1.0, (time.monotonic() - t0) / CALIBRATION_REF_S)


def choose_bus(spec: str) -> str:
    """Resolve ``auto`` to a concrete bus spec (entering a private netns if that is the way)."""
    if spec != "auto":
        return spec
    if vcan_available("vcan0"):
        return "socketcan:vcan0"
    port = random.randint(40000, 49999)
    if netns.is_private_netns():
        return f"udp_multicast:{DEFAULT_MULTICAST_GROUP}:{port}"
    if netns.can_create_netns():
        netns.enter_private_netns()
        return f"udp_multicast:{DEFAULT_MULTICAST_GROUP}:{port}"
    raise BusError("no CAN bus available: vcan0 does not exist (create it with `sudo tools/vcan-up.sh` on a "
                   "kernel with CAN), and a private network namespace for udp_multicast cannot be created "
                   "here (needs root or user namespaces); or pass --bus SPEC for real hardware")


@dataclass
class RunOptions:
    scenario: Scenario
    controller: str
    gains: str | None = None
    gains_file: Path | None = None  # gain sets YAML (default: config/controllers.yaml)
    bus: str = "auto"
    lockstep: bool = False
    out: Path = Path("out/run")
    config: Path | None = None
    rt: bool = True
    rrd: bool = True
    can_log_name: str = "bus.log"
    rerun_connect: str | None = None
    extra_plant_args: tuple[str, ...] = ()
    extra_ctrl_args: tuple[str, ...] = ()
    kill_ctrl_at_s: float | None = None  # drill: SIGKILL hil-ctrl this long after the scenario started...
    restart_after_s: float | None = None  # ...and start a new one this much later (None: never)
    quiet: bool = False
    twin: bool = True  # compare with `hil sim` of the same scenario (its lock-step twin) for the verdict
    dbc: Path | str | None = None  # the DBC (None: by ``fd``)
    fd: bool | None = None  # the CAN FD profile (None: $HIL_CAN_FD, else classical CAN)
    secoc_key: Path | str | None = None  # the authenticated profile with this key file (both daemons)
    stop: StopSignals | None = None  # already noting stop signals (the CLI installs it first thing)
    scenario_arg: str | None = None  # what the user named (a path stays a path)


def _daemon_cmd(module: str) -> list[str]:
    return [sys.executable, "-m", module]


def _start(cmd: list[str], err_path: Path) -> subprocess.Popen[bytes]:
    """Start a daemon that ends with this process (PR_SET_PDEATHSIG) and holds stop signals pending from its
    first instruction until its outputs are open (the mask is inherited; see hil.app.lifecycle), so that a stop
    at any moment ends with the daemon's outputs closed, never with the default death halfway through imports."""
    err = open(err_path, "wb")  # noqa: SIM115 - closed after the process ends
    with deferred_stop_signals():
        proc = subprocess.Popen(cmd, stdout=err, stderr=subprocess.STDOUT, env=child_env())
    proc._hil_err = err  # type: ignore[attr-defined]
    return proc


def _stop(proc: subprocess.Popen[bytes], grace: float = STOP_GRACE_S) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    proc._hil_err.close()  # type: ignore[attr-defined]
    return proc.returncode


def _tail(path: Path, n: int = 6) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join(lines[-n:])


def _exit_text(code: int | None) -> str:
    if code is not None and code < 0:
        return f"killed by {signal.Signals(-code).name}"
    return f"exit code {code}"


def _commands(opts: RunOptions, bus: str, out: Path, rec_id: str, dbc: Path) -> tuple[list[str], list[str]]:
    """(plant, controller) command lines of one run."""
    common = ["--bus", bus, "--quiet", "--dbc", str(dbc), *plugin_args()]  # plugins: the daemons know them too
    if opts.lockstep:
        common.append("--lockstep")
    if not opts.rt:
        common.append("--no-rt")
    if opts.config is not None:
        common += ["--config", str(opts.config)]
    if opts.rerun_connect:
        common += ["--rerun-connect", opts.rerun_connect]
    if opts.secoc_key is not None:
        common += ["--secoc-key", str(opts.secoc_key)]
    scenario_arg = opts.scenario_arg or opts.scenario.name
    ctrl_cmd = _daemon_cmd("hil.cli.ctrl") + common + [
        "--controller", opts.controller, "--scenario", scenario_arg,
        "--signals", str(out / "ctrl.npz"), "--stats", str(out / "ctrl.json")]
    if opts.gains:
        ctrl_cmd += ["--gains", opts.gains]
    if opts.gains_file is not None:
        ctrl_cmd += ["--gains-file", str(opts.gains_file)]
    plant_cmd = _daemon_cmd("hil.cli.plant") + common + [
        "--scenario", scenario_arg,
        "--signals", str(out / "plant.npz"), "--stats", str(out / "plant.json"),
        "--can-log", str(out / opts.can_log_name)]
    if opts.rrd:
        ctrl_cmd += ["--rrd", str(out / "ctrl.rrd"), "--recording-id", rec_id]
        plant_cmd += ["--rrd", str(out / "plant.rrd"), "--recording-id", rec_id]
    ctrl_cmd += list(opts.extra_ctrl_args)
    plant_cmd += ["--started-file", str(out / "plant.started"),
                  "--wait-peer", f"{WAIT_PEER_S * startup_slowness():.0f}"] + list(opts.extra_plant_args)
    return plant_cmd, ctrl_cmd


@dataclass
class _Pair:
    """The two daemons of a run while it goes on, and what went wrong with them."""

    plant: subprocess.Popen[bytes]
    ctrl: subprocess.Popen[bytes]
    run_faults: list[str] = field(default_factory=list)
    drill_killed: bool = False


def _supervise(opts: RunOptions, pair: _Pair, ctrl_cmd: list[str], stop: StopSignals, say: Any) -> None:
    """Wait for the plant to finish its scenario; a controller that dies is a fault of the run, not its end."""
    out = opts.out
    started = out / "plant.started"
    t0 = time.monotonic()
    slow = startup_slowness()
    limit = (60.0 + 20.0 * opts.scenario.duration_s) * slow
    while pair.plant.poll() is None and stop.received is None:
        if time.monotonic() - t0 > limit:
            raise HilError(f"run did not finish within {limit:.0f} s (start-up here measured {slow:.1f}x "
                           f"the reference host's); stopped both daemons")
        if pair.ctrl.poll() is not None and not pair.drill_killed and not pair.run_faults:
            at = _scenario_time(started)
            pair.run_faults.append(f"hil-ctrl died ({_exit_text(pair.ctrl.returncode)})"
                                   + (f" at t = {at:.3f} s of the scenario" if at is not None else
                                      " before the scenario started")
                                   + f": {_tail(out / 'ctrl.stderr.txt', 1) or 'no message'}")
            say(f"fault of the run: {pair.run_faults[-1]}")
        if opts.kill_ctrl_at_s is not None and not pair.drill_killed:
            at = _scenario_time(started)
            if at is not None and at >= opts.kill_ctrl_at_s:
                _kill_drill(opts, pair, ctrl_cmd, started, say)
        time.sleep(0.005 if opts.kill_ctrl_at_s is not None else 0.05)


def _scenario_time(started: Path) -> float | None:
    """Seconds since the plant started its scenario clock (None before)."""
    try:
        return time.time() - float(started.read_text() or "nan")
    except (OSError, ValueError):
        return None


def _kill_drill(opts: RunOptions, pair: _Pair, ctrl_cmd: list[str], started: Path, say: Any) -> None:
    pair.ctrl.kill()  # SIGKILL: a crash, not a clean stop
    pair.ctrl.wait(5)
    pair.ctrl._hil_err.close()  # type: ignore[attr-defined]
    pair.drill_killed = True
    say(f"drill: killed hil-ctrl at t = {_scenario_time(started) or 0.0:.3f} s")
    if opts.restart_after_s is not None:
        time.sleep(opts.restart_after_s)
        pair.ctrl = _start(_renamed(ctrl_cmd, opts.out, "ctrl", "ctrl2"), opts.out / "ctrl2.stderr.txt")
        say(f"drill: restarted hil-ctrl at t = {_scenario_time(started) or 0.0:.3f} s")


def run(opts: RunOptions, progress: Any = None) -> dict[str, Any]:
    """Run one scenario over the bus; returns the result dict (``hil run --json`` prints it).

    SIGINT/SIGTERM during the run stop both daemons; every output is still written and the result says
    ``interrupted`` (the CLI then exits 130/143). A controller that dies is reported in ``run_faults``;
    outputs that could not be written are in ``output_errors``.
    """
    say = progress or (lambda _s: None)
    bus = choose_bus(opts.bus)
    out = check_out_dir(opts.out)
    rec_id = str(uuid.uuid4())
    dbc = dbc_path(opts.dbc, opts.fd, opts.secoc_key is not None)
    can_info = can_profile(dbc)  # a bad DBC stops the run here, before any process starts
    plant_cmd, ctrl_cmd = _commands(opts, bus, out, rec_id, dbc)
    for stale in ("plant.started", "plant.npz", "ctrl.npz", "plant.json", "ctrl.json", "ctrl2.npz",
                  "ctrl2.json", "ctrl2.rrd", "result.json"):
        (out / stale).unlink(missing_ok=True)
    say(f"{opts.scenario.name} / {opts.controller}: bus {bus}, {'lock-step' if opts.lockstep else 'real time'}")
    t0 = time.monotonic()
    with opts.stop or StopSignals() as stop:
        if stop.received is not None:  # stopped before anything started: the outputs say so
            stop.hold()
            return _collect(opts, bus, None, None, stop.name, time.monotonic() - t0, rec_id, can_info)
        ctrl = _start(ctrl_cmd, out / "ctrl.stderr.txt")
        pair = _Pair(plant=_start(plant_cmd, out / "plant.stderr.txt"), ctrl=ctrl)
        try:
            _supervise(opts, pair, ctrl_cmd, stop, say)
        finally:
            stop.hold()  # from here on: write every output, whatever else arrives
            plant_rc = _stop(pair.plant)
            _stop(pair.ctrl)
        if stop.received is not None:
            say(f"{stop.name}: stopped both daemons; writing the outputs")
        return _collect(opts, bus, plant_rc, pair, stop.name, time.monotonic() - t0, rec_id, can_info)


def _collect(opts: RunOptions, bus: str, plant_rc: int | None, pair: _Pair | None, interrupted: str | None,
             wall: float, rec_id: str, can_info: dict[str, Any]) -> dict[str, Any]:
    """Everything the daemons left, as far as it goes: signals.npz, run.rrd, the CAN log, result.json."""
    out = opts.out
    run_faults = pair.run_faults if pair is not None else []
    if not (out / "plant.npz").exists() and not (out / "plant.json").exists() and interrupted is None:
        raise HilError(f"hil-plant failed ({_exit_text(plant_rc)}): {_tail(out / 'plant.stderr.txt', 3)}")
    errors: list[str] = []
    pstats, cstats = _stats(out / "plant.json", errors), _stats(out / "ctrl.json", errors)
    _add_restarted(out, cstats, errors)
    for stats in (pstats, cstats):
        errors += stats.get("output_errors") or []
    if plant_rc != 0 and interrupted is None and not pstats.get("output_errors"):
        run_faults.append(f"hil-plant failed ({_exit_text(plant_rc)}): {_tail(out / 'plant.stderr.txt', 1)}")
    log_path = out / opts.can_log_name
    if not log_path.exists():  # stopped before the plant opened it: an empty log is the whole truth
        atomic_write(log_path, lambda f: None)
    if keep_whole_lines(log_path):
        errors.append(f"{log_path}: its last line was cut off (writer killed) and removed")
    gains_name = gain_set(opts.gains, opts.gains_file)[0]
    signals = _merged_signals(out, errors)
    metrics = compute_metrics(signals, opts.scenario, has_observer=has_observer(opts.controller)) \
        if signals is not None and len(signals.get("t", ())) > 1 else None
    twin = _twin_metrics(opts) if interrupted is None else None
    judged = verdict(opts.scenario, pstats, cstats, realtime=not opts.lockstep, metrics=metrics or {},
                     twin=twin, drill_from_s=opts.kill_ctrl_at_s).to_dict()
    if run_faults or interrupted:
        judged["valid"] = False
        judged["reasons"] = [*judged.get("reasons", []), *run_faults] + (
            [f"stopped by {interrupted} before the scenario's end"] if interrupted else [])
    result: dict[str, Any] = {
        "scenario": opts.scenario.name, "controller": opts.controller, "gains": gains_name,
        "bus": bus, "mode": "lockstep" if opts.lockstep else "realtime",
        "verdict": judged,
        "metrics": metrics,
        "twin_metrics": twin,
        "can": can_info,
        "timing": timing_summary(pstats, cstats),
        "rt": {"plant": pstats.get("rt"), "ctrl": cstats.get("rt")},
        "events": pstats.get("events", []) + cstats.get("events", []),
        "wall_s": round(wall, 3),
        "interrupted": interrupted,
        "cut_short": interrupted is not None or pstats.get("cycles") != _n_cycles(opts),
        "run_faults": run_faults,
        "outputs": {"can_log": str(log_path)},
    }
    if opts.scenario.cycle is not None and metrics is not None:
        result["cycle"] = _cycle_metrics(opts, signals)
    if signals is not None:
        result["outputs"]["signals"] = _save_signals(out, signals, result, errors)
    if opts.rrd:
        result["outputs"]["rrd"] = _merge_rrd(out, errors, rec_id, interrupted)
    result["output_errors"] = errors
    result["outputs"] = {k: v for k, v in result["outputs"].items() if v is not None}
    atomic_json(out / "result.json", result)
    return result


def _cycle_metrics(opts: RunOptions, signals: dict) -> dict:
    """The ``cycle`` object of a drive-cycle run (as `hil sim` prints it), from the recorded speed."""
    from hil.config import load_plant_config
    from hil.cycles import scenario_cycle_metrics

    return scenario_cycle_metrics(opts.scenario, load_plant_config(opts.config), signals)


def _twin_metrics(opts: RunOptions) -> dict[str, Any] | None:
    """The metrics of ``hil sim`` of the same run, where the simulation can be its twin: no bus faults
    (their timing over a real bus is not lock-step's) and no drill."""
    if not opts.twin or opts.kill_ctrl_at_s is not None or any(f.kind in BUS_FAULTS
                                                                for f in opts.scenario.faults):
        return None
    from hil.app.sim import Quantisers, simulate
    from hil.config import load_plant_config

    sim = simulate(opts.scenario, opts.controller, gain_set(opts.gains, opts.gains_file)[1],
                   load_plant_config(opts.config),
                   Quantisers.from_dbc(dbc_path(opts.dbc, opts.fd, opts.secoc_key is not None)))
    return compute_metrics(sim, opts.scenario, has_observer=has_observer(opts.controller))


def _n_cycles(opts: RunOptions) -> int:
    return int(round(opts.scenario.duration_s * 1000.0))


def _stats(path: Path, errors: list[str]) -> dict[str, Any]:
    if not path.exists():
        return {}
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        errors.append(f"{path}: unreadable ({exc})")
        return {}


def _add_restarted(out: Path, cstats: dict[str, Any], errors: list[str]) -> None:
    """A restarted controller (drill): its events belong to the run."""
    c2 = _stats(out / "ctrl2.json", errors)
    if c2:
        cstats.setdefault("events", [])
        cstats["events"] += [{"t": e["t"], "text": f"restarted controller (its own cycle count): {e['text']}"}
                             for e in c2.get("events", [])]


def _merged_signals(out: Path, errors: list[str]) -> dict[str, np.ndarray] | None:
    if not (out / "plant.npz").exists():  # stopped before the plant recorded anything
        return {key: np.zeros(0) for key in SIGNAL_KEYS}
    try:
        plant_rec = load_signals(out / "plant.npz")
    except RecordingError as exc:
        errors.append(str(exc))
        return None
    ctrl_rec: dict[str, np.ndarray] = {"k": np.zeros(0)}
    if (out / "ctrl.npz").exists():
        try:
            ctrl_rec = load_signals(out / "ctrl.npz")
        except RecordingError as exc:
            errors.append(str(exc))
    return merge(plant_rec, ctrl_rec)


def _save_signals(out: Path, signals: dict[str, np.ndarray], result: dict[str, Any],
                  errors: list[str]) -> str | None:
    try:
        save(out / "signals.npz", signals, scenario=result["scenario"], controller=result["controller"],
             gains=result["gains"], bus=result["bus"])
    except RecordingError as exc:
        errors.append(str(exc))
        return None
    return str(out / "signals.npz")


def _renamed(cmd: list[str], out: Path, old: str, new: str) -> list[str]:
    """The same command line with the per-process outputs DIR/old.* renamed DIR/new.*."""
    prefix = str(out / old) + "."
    return [str(out / new) + a[len(prefix) - 1:] if a.startswith(prefix) else a for a in cmd]


def _merge_rrd(out: Path, errors: list[str], rec_id: str, interrupted: str | None) -> str | None:
    """plant.rrd + ctrl.rrd (+ ctrl2.rrd) -> run.rrd (with its footer); the parts go once it is written.
    A run stopped before either daemon recorded anything gets a recording that says so."""
    from hil.record.telemetry import merge_recordings

    parts = [p for p in (out / "plant.rrd", out / "ctrl.rrd", out / "ctrl2.rrd") if p.exists()]
    target = out / "run.rrd"
    try:
        if not parts and interrupted is not None and _free_bytes(out) > PLACEHOLDER_MIN_FREE:
            return str(_placeholder_rrd(target, rec_id, f"run stopped by {interrupted} "
                                                        "before the daemons recorded anything"))
        if not parts:
            errors.append(f"{target}: not written: neither daemon left a whole recording")
            return None
        merge_recordings(parts, target)
    except RecordingError as exc:
        remove_partial(target)
        errors.append(str(exc))
        return None
    for p in parts:
        p.unlink(missing_ok=True)
    return str(target)


#: the Rerun SDK's file sink does not give up on a full disk; a placeholder is only written with room to spare
PLACEHOLDER_MIN_FREE = 8 << 20


def _free_bytes(path: Path) -> int:
    try:
        st = os.statvfs(path)
    except OSError:
        return 0
    return st.f_bavail * st.f_frsize


def _placeholder_rrd(target: Path, rec_id: str, text: str) -> Path:
    from hil.record.telemetry import Recorder

    rec = Recorder(signals=("speed/actual_rpm",), recording_id=rec_id, rrd_path=target, blueprint=True)
    rec.event(0.0, text)
    rec.close()
    if rec.error is not None:
        raise rec.error
    return target


def can_profile(dbc: Path) -> dict[str, Any]:
    """The bus profile of a run, from its DBC: frame format, bit rates, worst-case load of the DBC's cyclic
    messages."""
    codec = Codec(dbc)
    p = codec.profile
    return {"dbc": codec.display, "profile": p.name, "fd": p.is_fd, "nominal_bps": p.nominal_bps,
            "data_bps": p.data_bps, "worst_case_load_pct": round(100.0 * codec.worst_case_load(), 2)}


def _pick(d: dict[str, Any] | None) -> dict[str, float | None]:
    d = d or {}
    return {k: (None if d.get(k) is None or d.get(k) != d.get(k) else round(float(d[k]), 1))
            for k in ("p50", "p99", "p99_9", "max")}


def bus_load_pct(plant: dict[str, Any], ctrl: dict[str, Any]) -> float | None:
    """The bus load a real-time run put on the bus: both nodes' worst-case frame times (at the DBC's bit
    rates) over the run's scenario time (its cycles at 1 ms). None for a lock-step run: it runs faster than
    real time and answers every frame as soon as it can, so no figure of it means a bus load."""
    sim_s = (plant.get("cycles") or 0) * 1e-3
    if plant.get("mode") == "lockstep" or not sim_s:
        return None
    busy = plant.get("tx_bus_time_s", 0.0) + ctrl.get("tx_bus_time_s", 0.0)
    return round(100.0 * busy / sim_s, 2)


def timing_summary(plant: dict[str, Any], ctrl: dict[str, Any]) -> dict[str, Any]:
    e2e = plant.get("e2e", {})
    return {
        "loop_lateness_us": _pick(plant.get("loop_lateness_us")),
        "round_trip_us": _pick(plant.get("round_trip_us")),
        "ctrl_lateness_us": _pick(ctrl.get("loop_lateness_us")),
        "deadline_misses": int(plant.get("deadline_misses", 0)),
        "ctrl_status_misses": int(ctrl.get("status_misses", 0)),
        "cycles": plant.get("cycles"),
        "stale_command_cycles": plant.get("stale_command_cycles"),
        "frames_lost": int(plant.get("stale_command_cycles", 0)) + int(e2e.get("wrong_sequence", 0)),
        "bus_load_pct": bus_load_pct(plant, ctrl),
    }

