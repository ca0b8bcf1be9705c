"""hil.record.telemetry against independent expectations: exact read-back, SIGTERM, merge, viewer link, errors."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from hil.record import telemetry as T
from hil.errors import RecordingError

ROOT = Path(__file__).resolve().parents[3]

PLANT = [
    "speed/actual_rpm",
    "current/iq_a",
    "current/id_a",
    "current/iq_ref_a",
    "current/id_ref_a",
    "torque/electromagnetic_nm",
    "torque/load_nm",
    "observer/d_true_nm",
    "vehicle/speed_kmh",
    "vehicle/grade_pct",
    "inverter/vdc_v",
    "inverter/state",
    "timing/plant/lateness_us",
    "timing/plant/compute_us",
    "timing/plant/round_trip_us",
    "timing/plant/frame_age_us",
    "timing/plant/misses",
    "e2e/plant/state",
    "e2e/plant/errors",
]
CTRL = [
    "speed/reference_rpm",
    "observer/d_hat_nm",
    "observer/sliding",
    "timing/ctrl/lateness_us",
    "timing/ctrl/compute_us",
    "timing/ctrl/round_trip_us",
    "timing/ctrl/frame_age_us",
    "timing/ctrl/misses",
    "e2e/ctrl/state",
    "e2e/ctrl/errors",
]


def expected_ns(t_s: np.ndarray) -> np.ndarray:
    """The documented time quantisation, computed independently: round(t·1e9) with Python's round()."""
    return np.array([round(float(x) * 1e9) for x in t_s], dtype=np.int64)


def nasty_values(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    v = rng.standard_normal((n, k)) * 10.0 ** rng.integers(-300, 300, size=(n, k))
    v[::7, 0] = -0.0
    v[::11, -1] = 5e-324  # subnormal
    v[::13, k // 2] = np.inf
    return v


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------------------------------------ naming
def test_signal_table_matches_the_spec() -> None:
    assert len(T.SIGNALS) == 29 and len(set(T.SIGNALS)) == 29
    assert set(PLANT) | set(CTRL) == set(T.SIGNALS) and not set(PLANT) & set(CTRL)


@pytest.mark.parametrize(
    "signals, fragment",
    [
        (["speed/actual_rpm", "speed/bogus"], "unknown telemetry signal 'speed/bogus'"),
        (["nogroup/x"], "unknown"),
        (["speed"], "unknown"),
        (["timing/actual_rpm"], "unknown"),
        (["speed/actual_rpm", "speed/actual_rpm"], "twice"),
        ("speed/actual_rpm", "not one string"),
    ],
)
def test_unknown_or_repeated_signals_raise_at_construction(tmp_path: Path, signals, fragment: str) -> None:
    with pytest.raises(ValueError, match=fragment):
        T.Recorder(signals=signals, recording_id="bad", rrd_path=tmp_path / "x.rrd")
    assert not (tmp_path / "x.rrd").exists()  # nothing created for a bad configuration


def test_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="flush_period_s"):
        T.Recorder(signals=PLANT, recording_id="r", rrd_path=tmp_path / "x.rrd", flush_period_s=0)
    with pytest.raises(ValueError, match="rrd_path or connect"):
        T.Recorder(signals=PLANT, recording_id="r")
    with pytest.raises(ValueError, match="rerun-connect"):
        T.Recorder(signals=PLANT, recording_id="r", rrd_path=tmp_path / "x.rrd", connect="ftp://x:1")
    with pytest.raises(RecordingError, match="does not exist"):
        T.Recorder(signals=PLANT, recording_id="r", rrd_path=tmp_path / "no" / "x.rrd")


# ------------------------------------------------------------------------------------------------ round trip
def test_values_and_times_read_back_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    signals = list(PLANT)
    rng.shuffle(signals)  # any order: the column mapping must follow `signals`
    n = 10_000  # > one buffer (4096 rows): exercises the buffer hand-over too
    t = 12.5 + np.arange(n) * 1e-3 + rng.uniform(-2e-4, 2e-4, n)  # jittered, not on a grid
    v = nasty_values(rng, n, len(signals))
    path = tmp_path / "plant.rrd"
    with T.Recorder(signals=signals, recording_id="rt", rrd_path=path, flush_period_s=0.05) as rec:
        for k in range(n):
            rec.log(t[k], v[k].tolist() if k % 2 else v[k])  # list or ndarray rows
            if k == 5000:
                time.sleep(0.15)  # let the background thread flush a partial buffer mid-run
        rec.event(13.0, "feedback timeout: zero command", "ERROR")
        rec.event(12.9, "E2E wrong sequence")
    assert rec.error is None and rec.rows_logged == n and rec.rows_sent == n
    ok, msg = T.verify_recording(path)
    assert ok, msg

    got = T.read_recording(path, time_ns=True)
    assert set(got) == set(signals)
    want_ns = expected_ns(t)
    for j, name in enumerate(signals):
        t_ns, vals = got[name]
        assert t_ns.dtype == np.int64 and vals.dtype == np.float64
        np.testing.assert_array_equal(t_ns, want_ns, err_msg=name)
        assert vals.tobytes() == v[:, j].tobytes(), name  # bit-exact, including -0.0 and subnormals

    got_s = T.read_recording(path)
    t_s, _ = got_s["speed/actual_rpm"]
    np.testing.assert_array_equal(t_s, want_ns / 1e9)
    assert np.max(np.abs(t_s - t)) <= 0.5e-9 + 1e-15 * np.max(t)

    assert T.read_events(path) == [
        (12.9, "WARN", "E2E wrong sequence"),
        (13.0, "ERROR", "feedback timeout: zero command"),
    ]


def test_entities_multi_series_for_full_groups_and_single_for_partial(tmp_path: Path) -> None:
    path = tmp_path / "e.rrd"
    with T.Recorder(signals=PLANT, recording_id="ent", rrd_path=path) as rec:
        for k in range(100):
            rec.log(k * 1e-3, [float(k)] * len(PLANT))
    chunks = list(RrdReader(path).stream())
    temporal = {ch.entity_path for ch in chunks if not ch.is_static}
    assert {tuple(ch.timeline_names) for ch in chunks if not ch.is_static} == {("sim_time",)}  # no log_time
    # full groups → one entity each; partial groups (speed, observer) → one entity per signal
    assert temporal == {
        "/current",
        "/torque",
        "/vehicle",
        "/inverter",
        "/timing/plant",
        "/e2e/plant",
        "/speed/actual_rpm",
        "/observer/d_true_nm",
    }
    assert len(RrdReader(path).blueprints()) == 1


def test_wrong_row_length_raises_and_does_not_corrupt(tmp_path: Path) -> None:
    path = tmp_path / "w.rrd"
    with T.Recorder(signals=["speed/actual_rpm", "speed/reference_rpm"], recording_id="w", rrd_path=path) as rec:
        rec.log(0.0, [1.0, 2.0])
        with pytest.raises(ValueError):
            rec.log(0.001, [1.0, 2.0, 3.0])
        with pytest.raises(ValueError):
            rec.log(0.001, [9.0])  # would broadcast over both columns
        rec.log(0.002, [3.0, 4.0])
    got = T.read_recording(path, time_ns=True)
    np.testing.assert_array_equal(got["speed/actual_rpm"][0], [0, 2_000_000])
    np.testing.assert_array_equal(got["speed/reference_rpm"][1], [2.0, 4.0])


def test_close_is_idempotent_and_log_after_close_is_a_no_op(tmp_path: Path) -> None:
    path = tmp_path / "c.rrd"
    rec = T.Recorder(signals=["inverter/vdc_v"], recording_id="c", rrd_path=path, blueprint=False)
    rec.log(0.0, [750.0])
    rec.close()
    rec.close()
    rec.log(1.0, [1.0])
    rec.event(1.0, "late")
    rec.flush()
    assert T.read_recording(path)["inverter/vdc_v"][1].tolist() == [750.0]
    assert T.read_events(path) == []
    assert RrdReader(path).blueprints() == []


def test_disabled_recorder_has_the_same_api() -> None:
    rec = T.Recorder.disabled()
    assert isinstance(rec, T.Recorder) and not rec.enabled
    with rec as r:
        r.log(0.0, [1.0, 2.0])
        r.event(0.0, "x", level="INFO")
        r.flush()
    rec.close()
    assert rec.error is None and rec.viewer_status is None


# ------------------------------------------------------------------------------------------------ SIGTERM
CHILD = textwrap.dedent(
    """
    import signal, sys, time
    from pathlib import Path
    from hil.record.telemetry import Recorder

    def on_term(signum, frame):
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, on_term)
    sigs = ["speed/actual_rpm", "speed/reference_rpm", "timing/ctrl/misses"]
    rec = Recorder(signals=sigs, recording_id="term", rrd_path=Path(sys.argv[1]))
    k = 0
    try:
        with rec:
            t0 = time.monotonic()
            while True:
                rec.log(k * 1e-3, [k * 0.5, -k * 0.25, float(k % 3)])
                k += 1
                if k % 100 == 0:
                    print(k, flush=True)
                while time.monotonic() < t0 + k * 1e-3:
                    time.sleep(0.0002)
    finally:
        print("logged", rec.rows_logged, flush=True)
    """
)


def test_sigterm_mid_run_leaves_a_verified_file_with_every_row(tmp_path: Path) -> None:
    path = tmp_path / "ctrl.rrd"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT
    )
    try:
        for line in proc.stdout:  # type: ignore[union-attr]
            if int(line) >= 700:  # 0.7 s in: past the first 0.5 s flush, mid-way to the next
                break
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0
    logged = int(out.strip().splitlines()[-1].split()[1])
    assert logged >= 700
    ok, msg = T.verify_recording(path)
    assert ok, msg
    got = T.read_recording(path, time_ns=True)
    k = np.arange(logged)
    np.testing.assert_array_equal(got["speed/actual_rpm"][0], k * 1_000_000)
    np.testing.assert_array_equal(got["speed/actual_rpm"][1], k * 0.5)
    np.testing.assert_array_equal(got["speed/reference_rpm"][1], -k * 0.25)
    np.testing.assert_array_equal(got["timing/ctrl/misses"][1], (k % 3).astype(float))


# ------------------------------------------------------------------------------------------------ merge
def test_two_recorders_one_recording_id_merge_into_one_recording(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    n = 1500
    t = np.arange(n) * 1e-3
    vp = rng.standard_normal((n, len(PLANT)))
    vc = rng.standard_normal((n, len(CTRL)))
    plant = T.Recorder(signals=PLANT, recording_id="run-42", rrd_path=tmp_path / "plant.rrd", blueprint=True)
    ctrl = T.Recorder(signals=CTRL, recording_id="run-42", rrd_path=tmp_path / "ctrl.rrd", blueprint=False)
    with plant, ctrl:  # concurrently open, like the two daemons
        for k in range(n):
            plant.log(t[k], vp[k])
            ctrl.log(t[k], vc[k])
        ctrl.event(0.5, "controller FAULT", "ERROR")
    merged = T.merge_recordings([tmp_path / "plant.rrd", tmp_path / "ctrl.rrd"], tmp_path / "run.rrd")
    ok, msg = T.verify_recording(merged)
    assert ok, msg
    r = RrdReader(merged)
    assert [(s.application_id, s.recording_id) for s in r.recordings()] == [("hil-ev", "run-42")]
    assert len(r.blueprints()) == 1  # only the plant sent it
    got = T.read_recording(merged, time_ns=True)
    assert set(got) == set(T.SIGNALS)
    for j, name in enumerate(PLANT):
        np.testing.assert_array_equal(got[name][1], vp[:, j])
    for j, name in enumerate(CTRL):
        np.testing.assert_array_equal(got[name][0], expected_ns(t))
        np.testing.assert_array_equal(got[name][1], vc[:, j])
    assert T.read_events(merged) == [(0.5, "ERROR", "controller FAULT")]


def test_merge_errors(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        T.merge_recordings([tmp_path / "missing.rrd"], tmp_path / "out.rrd")
    with pytest.raises(RecordingError, match="nothing to merge"):
        T.merge_recordings([], tmp_path / "out.rrd")


# ------------------------------------------------------------------------------------------------ bad files
def test_verify_and_read_report_bad_files(tmp_path: Path) -> None:
    good = tmp_path / "g.rrd"
    with T.Recorder(signals=["vehicle/speed_kmh"], recording_id="g", rrd_path=good) as rec:
        for k in range(3000):
            rec.log(k * 1e-3, [k / 10])
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size - 100])  # a killed writer: no footer
    ok, msg = T.verify_recording(cut)
    assert not ok and "cut.rrd" in msg
    prefix = T.read_recording(cut)["vehicle/speed_kmh"][1]  # the complete prefix is still readable
    np.testing.assert_array_equal(prefix, np.arange(len(prefix)) / 10)

    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"this is not a recording\n" * 10)
    assert not T.verify_recording(junk)[0]
    with pytest.raises(RecordingError, match="junk.rrd"):
        T.read_recording(junk)
    with pytest.raises(RecordingError, match="no such recording"):
        T.read_recording(tmp_path / "missing.rrd")
    assert T.verify_recording(tmp_path / "missing.rrd")[0] is False


# ------------------------------------------------------------------------------------------------ viewer link
def test_unreachable_viewer_neither_blocks_nor_loses_the_file(tmp_path: Path) -> None:
    path = tmp_path / "v.rrd"
    port = free_port()  # nothing listens there
    t0 = time.monotonic()
    rec = T.Recorder(signals=["speed/actual_rpm"], recording_id="v", rrd_path=path, connect=f"127.0.0.1:{port}",
                     flush_period_s=0.05)
    with rec:
        assert time.monotonic() - t0 < 2.0
        for k in range(2000):
            rec.log(k * 1e-3, [float(k)])
        time.sleep(0.3)
        assert rec.viewer_status is not None and rec.viewer_status.startswith("unreachable"), rec.viewer_status
    assert time.monotonic() - t0 < 6.0  # rerun's own GrpcSink would block 5 s at set_sinks and 5 s at disconnect
    assert rec.error is None
    np.testing.assert_array_equal(T.read_recording(path)["speed/actual_rpm"][1], np.arange(2000.0))


def test_live_stream_reaches_a_late_grpc_proxy_and_survives_its_death(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr("hil.record.telemetry.viewer._VIEWER_RETRY_S", 0.2)
    port = free_port()
    live = tmp_path / "live.rrd"
    path = tmp_path / "f.rrd"
    rec = T.Recorder(signals=["torque/electromagnetic_nm", "torque/load_nm"], recording_id="live",
                     rrd_path=path, connect=f"rerun+http://127.0.0.1:{port}/proxy", flush_period_s=0.05)
    proxy = None
    try:
        with rec:
            rec.log(0.0, [-1.0, 1.0])  # before the viewer exists: file only
            time.sleep(0.3)
            assert rec.viewer_status.startswith("unreachable"), rec.viewer_status
            proxy = subprocess.Popen(  # the viewer side starts late
                [T.rerun_cli(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port), "--save", str(live)],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
            )
            deadline = time.monotonic() + 15
            while not (rec.viewer_status or "").startswith("connected"):
                assert time.monotonic() < deadline, rec.viewer_status
                time.sleep(0.05)
            for k in range(500):
                rec.log(k * 1e-3, [float(k), -float(k)])
            deadline = time.monotonic() + 10
            while not live.exists() or live.stat().st_size < 2000:
                assert time.monotonic() < deadline, rec.viewer_status
                time.sleep(0.05)
            time.sleep(0.3)
            os.killpg(proxy.pid, signal.SIGINT)
            proxy.wait(timeout=10)
            for k in range(500, 1000):  # the viewer is gone: keep logging
                rec.log(k * 1e-3, [float(k), -float(k)])
                if k % 100 == 0:
                    time.sleep(0.06)
            deadline = time.monotonic() + 10
            while (rec.viewer_status or "").startswith("connected"):
                assert time.monotonic() < deadline, rec.viewer_status
                time.sleep(0.05)
            assert rec.viewer_status.startswith(("lost", "unreachable")), rec.viewer_status
        # the file has everything, the proxy's copy the rows sent while it was up
        got = T.read_recording(path)["torque/load_nm"][1]
        np.testing.assert_array_equal(got, np.concatenate([[1.0], -np.arange(1000.0)]))
        seen = T.read_recording(live)["torque/electromagnetic_nm"][1]
        np.testing.assert_array_equal(seen[:500], np.arange(500.0))
    finally:
        if proxy is not None and proxy.poll() is None:
            os.killpg(proxy.pid, signal.SIGKILL)
            proxy.wait()


def test_connect_parsing() -> None:
    assert T._parse_connect("9877") == ("client", "rerun+http://127.0.0.1:9877/proxy", 9877)
    assert T._parse_connect("localhost:9000") == ("client", "rerun+http://localhost:9000/proxy", 9000)
    assert T._parse_connect("rerun+http://127.0.0.1:1/proxy") == ("client", "rerun+http://127.0.0.1:1/proxy", 1)
    assert T._parse_connect("serve") == ("serve", "127.0.0.1", 9876)
    assert T._parse_connect("serve:9999") == ("serve", "127.0.0.1", 9999)
    with pytest.raises(ValueError):
        T._parse_connect("serve:x")


# ------------------------------------------------------------------------------------------------ view
def test_view_without_display_says_how(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "run.rrd"
    with T.Recorder(signals=["vehicle/grade_pct"], recording_id="view", rrd_path=path) as rec:
        rec.log(0.0, [1.0])
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    msg = T.view(path)
    assert f"rerun {path}" in msg and f"rerun --serve-web {path} --bind 127.0.0.1" in msg
    with pytest.raises(RecordingError):
        T.view(tmp_path / "missing.rrd")

    # with a display: starts the viewer binary on the file (a stand-in binary records its argv)
    fake = tmp_path / "fake-rerun"
    argv_file = tmp_path / "argv"
    fake.write_text(f"#!/bin/sh\necho \"$@\" > {argv_file}\n")
    fake.chmod(0o755)
    monkeypatch.setattr("hil.record.telemetry.reader.rerun_cli", lambda: str(fake))
    monkeypatch.setenv("DISPLAY", ":99")
    msg = T.view(path)
    assert msg.startswith(f"opened the Rerun viewer on {path}")
    deadline = time.monotonic() + 5
    while not argv_file.exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert argv_file.read_text().strip() == str(path)


def test_only_telemetry_imports_rerun() -> None:
    offenders = []
    for py in (ROOT / "hil").rglob("*.py"):
        if py.parent == ROOT / "hil" / "record" / "telemetry":  # the one package that may
            continue
        src = py.read_text(encoding="utf-8")
        if "import rerun" in src or "from rerun" in src:
            offenders.append(str(py.relative_to(ROOT)))
    assert offenders == []


RT_CHILD = textwrap.dedent(
    """
    import os, sys, threading
    from pathlib import Path
    from hil.record.telemetry import Recorder
    from hil.record.canlog import CanLogWriter
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
    rec = Recorder(signals=["speed/actual_rpm"], recording_id="rt", rrd_path=Path(sys.argv[1]) / "rt.rrd")
    w = CanLogWriter(Path(sys.argv[1]) / "rt.log")
    rec.log(0.0, [1.0]); rec.flush()
    import time; time.sleep(0.3)
    ours = {rec._thread.native_id: "hil-telemetry", w._thread.native_id: "hil-canlog",
            threading.main_thread().native_id: "main"}
    for tid in sorted(os.listdir("/proc/self/task")):
        name = ours.get(int(tid)) or open(f"/proc/self/task/{tid}/comm").read().strip()
        print(name, os.sched_getscheduler(int(tid)))
    rec.close(); w.close()
    """
)


def _sched_fifo_permitted() -> bool:
    """Whether a child process may switch itself to SCHED_FIFO here (root or CAP_SYS_NICE)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True, timeout=30).returncode == 0


@pytest.mark.skipif(not _sched_fifo_permitted(), reason="SCHED_FIFO not permitted here (needs root or CAP_SYS_NICE)")
def test_background_threads_do_not_inherit_sched_fifo(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", RT_CHILD, str(tmp_path)], capture_output=True, text=True,
                         env=env, timeout=60, check=True).stdout
    policy = {}
    for line in out.splitlines():
        name, pol = line.rsplit(" ", 1)
        policy.setdefault(name, set()).add(int(pol))
    for name in ("hil-telemetry", "ChunkBatcher::c", "RecordingStream", "file_writer", "hil-canlog"):
        assert policy.get(name) == {os.SCHED_OTHER}, (name, out)
    assert policy["main"] == {os.SCHED_FIFO}  # the caller keeps its own policy


def test_serve_binds_loopback_only(tmp_path: Path) -> None:
    port = free_port()
    rec = T.Recorder(signals=["speed/actual_rpm"], recording_id="srv", rrd_path=tmp_path / "s.rrd",
                     connect=f"serve:{port}", flush_period_s=0.05)
    with rec:
        rec.log(0.0, [1.0])
        deadline = time.monotonic() + 10
        while not (rec.viewer_status or "").startswith("serving"):
            assert time.monotonic() < deadline, rec.viewer_status
            time.sleep(0.02)
        assert rec.viewer_status == f"serving: rerun+http://127.0.0.1:{port}/proxy"
        listening = set()
        for table in ("/proc/net/tcp", "/proc/net/tcp6"):
            with open(table) as f:
                for line in f.readlines()[1:]:
                    local, state = line.split()[1], line.split()[3]
                    addr, p = local.split(":")
                    if state == "0A" and int(p, 16) == port:  # LISTEN
                        listening.add(addr)
        assert listening == {"0100007F"}  # 127.0.0.1, nothing on 0.0.0.0 or ::


BLACKHOLE_CHILD = textwrap.dedent(
    """
    import socket, sys, threading, time
    from pathlib import Path
    from hil.record.telemetry import Recorder
    srv = socket.socket(); srv.bind(("127.0.0.1", 0)); srv.listen(8)  # accepts TCP, never speaks HTTP/2
    conns = []
    threading.Thread(target=lambda: [conns.append(srv.accept()) for _ in iter(int, 1)], daemon=True).start()
    rec = Recorder(signals=["speed/actual_rpm"], recording_id="bh", rrd_path=Path(sys.argv[1]),
                   connect=f"127.0.0.1:{srv.getsockname()[1]}", flush_period_s=0.05)
    for k in range(1000):
        rec.log(k * 1e-3, [float(k)])
    time.sleep(1.0)
    print(rec.viewer_status, len(conns) > 0, flush=True)
    rec.close()
    """
)


def test_a_port_that_is_not_a_grpc_server_does_not_hang_the_process(tmp_path: Path) -> None:
    # rerun's GrpcSink would block set_sinks and the exit-time flush forever on such a port
    path = tmp_path / "bh.rrd"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-c", BLACKHOLE_CHILD, str(path)], capture_output=True, text=True,
                         env=env, timeout=60, check=True).stdout
    assert time.monotonic() - t0 < 20
    assert out.startswith("unreachable: no gRPC server") and out.strip().endswith("True"), out
    np.testing.assert_array_equal(T.read_recording(path)["speed/actual_rpm"][1], np.arange(1000.0))
