"""Fixtures for the cross-process bus tests: runs of the daemon pair, the in-process reference, the DBC.

Runs are expensive (2-5 s each), so the ones several tests read are made once per session and cached:
``lockstep_run(controller)`` and ``realtime_run(attempt)`` (``hil run`` through :func:`hil.app.runner.run`,
each on a bus of its own); ``held_realtime_run()`` is the first real-time run that held real time. ``daemons``
starts ``hil-plant``/``hil-ctrl`` processes directly and kills whatever is still running when the test ends,
so no process outlives its test (not even after a timeout).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
DBC_PATH = REPO / "dbc" / "hil_ev.dbc"
SCENARIO = "paper-load-step"
from tests.conftest import CONTROLLERS  # noqa: E402,F401  (the registry's built-in controllers)
# HIL_TEST_NO_TWIN=1 (make test-vcan's guest, where one in-process `hil sim` costs ~40 s): runs skip the
# verdict's lock-step twin; the lock-step tests compare with `hil sim` themselves (test_verdict stays on the host)
NO_TWIN = os.environ.get("HIL_TEST_NO_TWIN") == "1"


@dataclass
class BusRun:
    """One `hil run` of the pair: its output directory and the result dict ``run()`` returned."""

    out: Path
    result: dict[str, Any]

    @property
    def can_log(self) -> Path:
        return Path(self.result["outputs"]["can_log"])

    @property
    def candump(self) -> Path:
        """``candump -L`` of the run (socketcan with can-utils only; see :func:`candump_capture`)."""
        return self.out / "candump.log"

    @property
    def signals(self) -> dict[str, np.ndarray]:
        from hil.record.signals import load

        return load(self.out / "signals.npz")

    def stats(self, node: str) -> dict[str, Any]:
        return json.loads((self.out / f"{node}.json").read_text())


@pytest.fixture(scope="session")
def scenario():
    from hil.config import load_scenario

    return load_scenario(SCENARIO)


@pytest.fixture(scope="session")
def dbc():
    """The DBC loaded by cantools itself (strict), independently of hil's codec."""
    import cantools

    return cantools.database.load_file(str(DBC_PATH), strict=True)


@pytest.fixture(scope="session")
def sim_reference(scenario) -> Callable[[str], tuple[dict[str, np.ndarray], dict[str, Any]]]:
    """``hil sim`` of the scenario per controller (default gains): (signals, metrics), cached."""
    from hil.analysis.metrics import compute_metrics
    from hil.app.sim import simulate
    from hil.config import gain_set, load_plant_config
    from hil.control import has_observer

    cache: dict[str, tuple[dict[str, np.ndarray], dict[str, Any]]] = {}

    def get(controller: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if controller not in cache:
            _, gains = gain_set(None)
            signals = simulate(scenario, controller, gains, load_plant_config(None))
            cache[controller] = (signals, compute_metrics(signals, scenario,
                                                          has_observer=has_observer(controller)))
        return cache[controller]

    return get


@contextmanager
def candump_capture(bus: str, path: Path) -> Iterator[None]:
    """On socketcan, where can-utils is installed: ``candump -L CHANNEL > path`` around the block (the kernel's
    view of the bus, for tests/integration/test_bus_candump.py); elsewhere nothing."""
    if not bus.startswith("socketcan:") or shutil.which("candump") is None:
        yield
        return
    with path.open("w") as f:
        dump = subprocess.Popen(["candump", "-L", bus.partition(":")[2]], stdout=f, stderr=subprocess.DEVNULL)
    try:
        time.sleep(0.5)  # a C program: listening long before the daemons have imported Python
        yield
        time.sleep(0.5)
    finally:
        Daemons.stop(dump, signal.SIGINT)


def _run_pair(bus: str, scenario, controller: str, out: Path, *, lockstep: bool) -> BusRun:
    from hil.app.runner import RunOptions, run

    with candump_capture(bus, out / "candump.log"):
        result = run(RunOptions(scenario=scenario, controller=controller, bus=bus, lockstep=lockstep, out=out,
                                rrd=False, twin=not NO_TWIN))
    return BusRun(out, result)


@pytest.fixture(scope="session")
def lockstep_run(new_bus_spec, tmp_path_factory, scenario) -> Callable[[str], BusRun]:
    """``hil run --lockstep`` of the scenario for ``controller`` (default gains), once per session."""
    cache: dict[str, BusRun] = {}

    def get(controller: str) -> BusRun:
        if controller not in cache:
            out = tmp_path_factory.mktemp(f"lockstep-{controller}")
            cache[controller] = _run_pair(new_bus_spec(), scenario, controller, out, lockstep=True)
        return cache[controller]

    return get


@pytest.fixture(scope="session")
def realtime_run(new_bus_spec, tmp_path_factory, scenario) -> Callable[[int], BusRun]:
    """Real-time ``hil run`` (rt set-up on) of the scenario with smc-smdo; ``attempt`` n is the n-th run."""
    cache: dict[int, BusRun] = {}

    def get(attempt: int = 0) -> BusRun:
        if attempt not in cache:
            out = tmp_path_factory.mktemp(f"realtime-{attempt}")
            cache[attempt] = _run_pair(new_bus_spec(), scenario, "smc-smdo", out, lockstep=False)
        return cache[attempt]

    return get


REALTIME_ATTEMPTS = 4
MAX_MISSED_SLOTS = 0.02  # a run whose plant skipped more of its slots than this did not hold real time


def realtime_trouble(run: BusRun) -> list[str]:
    """Why a real-time run did not hold real time (empty: it did).

    It did not if a supervisor tripped -- the plant went SAFE (no command for 5 ms) or the controller went
    through FAULT and back (no feedback for 5 ms) -- or if the plant skipped more than MAX_MISSED_SLOTS of its
    cycles. That happens when the VM is paused or the CPU is shared with other real-time work; such a run
    is not the closed loop the metrics and the frame periods describe any more.
    """
    plant, ctrl = run.stats("plant"), run.stats("ctrl")
    why = []
    if plant["safe_state_entries_s"]:
        why.append(f"plant SAFE at t = {plant['safe_state_entries_s']} s")
    # the controller always faults once at the very end, when the plant stops; a recovery means mid-run
    if ctrl["recoveries_s"]:
        why.append(f"controller FAULT and back {len(ctrl['recoveries_s'])} time(s)")
    cycles = max(1, plant["cycles"])
    if plant["deadline_misses"] > MAX_MISSED_SLOTS * cycles:
        why.append(f"plant skipped {plant['deadline_misses']} of {cycles} slots")
    return why


def run_summary(run: BusRun) -> str:
    t = run.result["timing"]
    return (f"{run.out.name}: {'; '.join(realtime_trouble(run)) or 'held real time'} "
            f"(deadline misses {t['deadline_misses']}, frames lost {t['frames_lost']}, "
            f"round trip max {t['round_trip_us']['max']} us)")


@pytest.fixture(scope="session")
def held_realtime_run(realtime_run) -> Callable[[], BusRun]:
    """The first of up to REALTIME_ATTEMPTS real-time runs that held real time (see realtime_trouble);
    fails the test, with every attempt's account, when none did."""
    def get() -> BusRun:
        attempts = []
        for i in range(REALTIME_ATTEMPTS):
            run = realtime_run(i)
            attempts.append(run)
            if not realtime_trouble(run):
                return run
        pytest.fail(f"none of {REALTIME_ATTEMPTS} real-time runs held real time, so none shows the closed "
                    f"loop this test is about (is other real-time work sharing the CPU?):\n"
                    + "\n".join(run_summary(r) for r in attempts), pytrace=False)

    return get


class Daemons:
    """Start ``python -m hil.cli.<name>`` processes; :meth:`cleanup` kills what is left."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[tuple[subprocess.Popen[bytes], Any]] = []

    def start(self, name: str, *args: str) -> subprocess.Popen[bytes]:
        err = open(self.tmp / f"{name}.stderr.txt", "wb")  # noqa: SIM115 - closed in cleanup
        proc = subprocess.Popen([sys.executable, "-m", f"hil.cli.{name}", *args], cwd=REPO,
                                stdout=subprocess.DEVNULL, stderr=err)
        self.procs.append((proc, err))
        return proc

    def stderr(self, name: str) -> str:
        path = self.tmp / f"{name}.stderr.txt"
        return path.read_text(errors="replace") if path.exists() else ""

    @staticmethod
    def stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM, grace_s: float = 10.0) -> int:
        """Send ``sig`` (if still running) and wait for the exit; SIGKILL after ``grace_s``."""
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        return proc.returncode

    def cleanup(self) -> None:
        for proc, err in self.procs:
            if proc.poll() is None:
                proc.kill()
                try:
                    proc.wait(5)
                except subprocess.TimeoutExpired:
                    pass
            err.close()


@pytest.fixture
def daemons(tmp_path: Path) -> Iterator[Daemons]:
    d = Daemons(tmp_path)
    try:
        yield d
    finally:
        d.cleanup()


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.02) -> None:
    """Poll ``predicate`` until true; fail the test naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(poll_s)
    pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}", pytrace=False)
