"""`hil run`: start hil-plant and hil-ctrl as two processes on one bus, run a scenario, stop both, measure.

Bus choice (``--bus auto``): vcan0 where it exists; otherwise python-can's udp_multicast inside a private
network namespace that this process creates for itself and its children (only ``lo``, so no multicast
leaves the machine); otherwise a one-line error that says what is missing.
"""

from __future__ import annotations

import functools
import json
import random
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.canbus import netns
from hil.canbus.bus import DEFAULT_MULTICAST_GROUP, vcan_available
from hil.analysis.verdict import verdict
from hil.canbus.codec import Codec, dbc_path
from hil.config import BUS_FAULTS, Scenario, gain_set
from hil.errors import BusError, HilError
from hil.analysis.metrics import compute_metrics
from hil.control import has_observer
from hil.plugins import plugin_args
from hil.record.signals import load as load_signals
from hil.record.outputs import atomic_json
from hil.record.signals import merge, save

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
    scenario_arg: str | None = None  # what the user named (a path stays a path)
    twin: bool = True  # compare with `hil sim` of the same scenario (its lock-step twin) for the verdict
    dbc: Path | str | None = None  # the DBC (None: by ``fd``)
    fd: bool | None = None  # the CAN FD profile (None: $HIL_CAN_FD, else classical CAN)


def _daemon_cmd(module: str) -> list[str]:
    return [sys.executable, "-m", module]


def _start(cmd: list[str], err_path: Path) -> subprocess.Popen[bytes]:
    err = open(err_path, "wb")  # noqa: SIM115 - closed after the process ends
    proc = subprocess.Popen(cmd, stdout=err, stderr=subprocess.STDOUT)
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


def run(opts: RunOptions, progress: Any = None) -> dict[str, Any]:
    """Run one scenario over the bus; returns the result dict (``hil run --json`` prints it)."""
    say = progress or (lambda _s: None)
    bus = choose_bus(opts.bus)
    out = opts.out
    out.mkdir(parents=True, exist_ok=True)
    rec_id = str(uuid.uuid4())
    dbc = dbc_path(opts.dbc, opts.fd)
    can_info = can_profile(dbc)  # a bad DBC stops the run here, before any process starts
    common = ["--bus", bus, "--quiet", "--dbc", str(dbc), *plugin_args()]  # plugins: the daemons know them too
    if opts.lockstep:
        common.append("--lockstep")
    if not opts.rt:
        common.append("--no-rt")
    if opts.config is not None:
        common += ["--config", str(opts.config)]
    if opts.rerun_connect:
        common += ["--rerun-connect", opts.rerun_connect]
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
    started = out / "plant.started"
    started.unlink(missing_ok=True)
    slow = startup_slowness()
    plant_cmd += ["--started-file", str(started), "--wait-peer", f"{WAIT_PEER_S * slow:.0f}"]
    plant_cmd += list(opts.extra_plant_args)
    for stale in ("plant.npz", "ctrl.npz", "plant.json", "ctrl.json", "ctrl2.npz", "ctrl2.json", "ctrl2.rrd"):
        (out / stale).unlink(missing_ok=True)

    say(f"{opts.scenario.name} / {opts.controller}: bus {bus}, {'lock-step' if opts.lockstep else 'real time'}")
    t0 = time.monotonic()
    ctrl = _start(ctrl_cmd, out / "ctrl.stderr.txt")
    plant = _start(plant_cmd, out / "plant.stderr.txt")
    restarts = 0
    limit = (60.0 + 20.0 * opts.scenario.duration_s) * slow
    try:
        while plant.poll() is None:
            if time.monotonic() - t0 > limit:
                raise HilError(f"run did not finish within {limit:.0f} s (start-up here measured {slow:.1f}x "
                               f"the reference host's); stopped both daemons")
            if ctrl.poll() is not None and opts.kill_ctrl_at_s is None:
                raise HilError(f"hil-ctrl exited early (code {ctrl.returncode}): "
                               f"{_tail(out / 'ctrl.stderr.txt', 3)}")
            if opts.kill_ctrl_at_s is not None and restarts == 0 and started.exists():
                t_started = float(started.read_text() or "0")
                if time.time() - t_started >= opts.kill_ctrl_at_s:
                    ctrl.kill()  # SIGKILL: a crash, not a clean stop
                    ctrl.wait(5)
                    ctrl._hil_err.close()  # type: ignore[attr-defined]
                    say(f"drill: killed hil-ctrl at t = {time.time() - t_started:.3f} s")
                    restarts = 1
                    if opts.restart_after_s is not None:
                        time.sleep(opts.restart_after_s)
                        ctrl = _start(_renamed(ctrl_cmd, out, "ctrl", "ctrl2"), out / "ctrl2.stderr.txt")
                        say(f"drill: restarted hil-ctrl at t = {time.time() - t_started:.3f} s")
            time.sleep(0.005 if opts.kill_ctrl_at_s is not None else 0.05)
    finally:
        plant_rc = _stop(plant)
        _stop(ctrl)
    wall = time.monotonic() - t0
    if plant_rc != 0:
        raise HilError(f"hil-plant failed (code {plant_rc}): {_tail(out / 'plant.stderr.txt', 3)}")
    plant_rec = load_signals(out / "plant.npz")
    ctrl_path = out / "ctrl.npz"
    ctrl_rec = load_signals(ctrl_path) if ctrl_path.exists() else {"k": np.zeros(0)}
    signals = merge(plant_rec, ctrl_rec)
    gains_name = gain_set(opts.gains, opts.gains_file)[0]
    save(out / "signals.npz", signals, scenario=opts.scenario.name, controller=opts.controller,
         gains=gains_name, bus=bus)
    pstats = json.loads((out / "plant.json").read_text())
    cstats = json.loads((out / "ctrl.json").read_text()) if (out / "ctrl.json").exists() else {}
    c2 = out / "ctrl2.json"
    if c2.exists():  # a restarted controller (drill): its events belong to the run
        cstats.setdefault("events", [])
        cstats["events"] += [{"t": e["t"], "text": f"restarted controller (its own cycle count): {e['text']}"}
                             for e in json.loads(c2.read_text()).get("events", [])]
    metrics = compute_metrics(signals, opts.scenario, has_observer=has_observer(opts.controller))
    twin = _twin_metrics(opts)
    result: dict[str, Any] = {
        "scenario": opts.scenario.name, "controller": opts.controller, "gains": gains_name,
        "bus": bus, "mode": "lockstep" if opts.lockstep else "realtime",
        "verdict": verdict(opts.scenario, pstats, cstats, realtime=not opts.lockstep, metrics=metrics,
                           twin=twin, drill_from_s=opts.kill_ctrl_at_s).to_dict(),
        "metrics": metrics,
        "twin_metrics": twin,
        "can": can_info,
        "timing": timing_summary(pstats, cstats),
        "rt": {"plant": pstats.get("rt"), "ctrl": cstats.get("rt")},
        "events": pstats.get("events", []) + cstats.get("events", []),
        "wall_s": round(wall, 3),
        "outputs": {"signals": str(out / "signals.npz"), "can_log": str(out / opts.can_log_name)},
    }
    if opts.rrd:
        result["outputs"]["rrd"] = str(_merge_rrd(out))
    atomic_json(out / "result.json", result)
    return result


def _twin_metrics(opts: RunOptions) -> dict[str, Any] | None:
    """The metrics of ``hil sim`` of the same run, where the simulation can be its twin: no bus faults
    (their timing over a real bus is not lock-step's) and no drill."""
    if not opts.twin or opts.kill_ctrl_at_s is not None or any(f.kind in BUS_FAULTS
                                                                for f in opts.scenario.faults):
        return None
    from hil.app.sim import Quantisers, simulate
    from hil.config import load_plant_config

    sim = simulate(opts.scenario, opts.controller, gain_set(opts.gains, opts.gains_file)[1],
                   load_plant_config(opts.config), Quantisers.from_dbc(dbc_path(opts.dbc, opts.fd)))
    return compute_metrics(sim, opts.scenario, has_observer=has_observer(opts.controller))


def _renamed(cmd: list[str], out: Path, old: str, new: str) -> list[str]:
    """The same command line with the per-process outputs DIR/old.* renamed DIR/new.*."""
    prefix = str(out / old) + "."
    return [str(out / new) + a[len(prefix) - 1:] if a.startswith(prefix) else a for a in cmd]


def _merge_rrd(out: Path) -> Path:
    from hil.record.telemetry import merge_recordings

    parts = [p for p in (out / "plant.rrd", out / "ctrl.rrd", out / "ctrl2.rrd") if p.exists()]
    target = out / "run.rrd"
    merge_recordings(parts, target)
    for p in parts:
        p.unlink(missing_ok=True)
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

