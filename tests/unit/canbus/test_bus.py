"""--bus parsing, open_bus guards and errors, the own-ID echo filter, netns helpers, vcan-up.sh.

No test here opens udp_multicast in the pytest process: the refusal tests replace ``can.Bus`` first, and
the one real multicast test runs in a child that enters its own private network namespace.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import pytest

from hil.canbus import bus as busmod
from hil.canbus import netns
from hil.canbus.bus import BusSpec, FilteredBus, open_bus, parse_bus_spec, vcan_available
from hil.errors import BusError, ConfigError

ROOT = Path(__file__).resolve().parents[3]
NETNS_OK = netns.can_create_netns()


def frame(fid: int, data: bytes = b"\x01") -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)


def chan() -> str:
    return f"test-{uuid.uuid4().hex[:8]}"


# ---------------------------------------------------------------------------------------------- parsing


@pytest.mark.parametrize("spec, interface, channel, kwargs", [
    ("vcan0", "socketcan", "vcan0", {}),
    ("can1", "socketcan", "can1", {}),
    ("socketcan:vcan0", "socketcan", "vcan0", {}),
    ("udp_multicast:239.74.163.2", "udp_multicast", "239.74.163.2", {"fd": False}),
    ("udp_multicast:239.74.163.2:43200", "udp_multicast", "239.74.163.2", {"fd": False, "port": 43200}),
    ("udp_multicast:", "udp_multicast", "239.74.163.2", {"fd": False}),
    ("udp_multicast:[ff15::1]:5000", "udp_multicast", "ff15::1", {"fd": False, "port": 5000}),
    ("udp_multicast:ff15::1", "udp_multicast", "ff15::1", {"fd": False}),
    ("virtual:plant", "virtual", "plant", {}),
    ("pcan:PCAN_USBBUS1", "pcan", "PCAN_USBBUS1", {}),
    (" slcan:/dev/ttyACM0 ", "slcan", "/dev/ttyACM0", {}),
])
def test_parse(spec, interface, channel, kwargs):
    assert parse_bus_spec(spec) == BusSpec(interface, channel, kwargs)


def test_spec_str_round_trips():
    for spec in ("socketcan:vcan0", "udp_multicast:239.74.163.2:43200", "udp_multicast:[ff15::1]:5000"):
        assert str(parse_bus_spec(spec)) == spec


@pytest.mark.parametrize("spec, match", [
    ("foo:bar", r"^--bus 'foo:bar': unknown python-can interface 'foo' \(known: .*socketcan.*virtual\)$"),
    ("udp_multicast:10.0.0.1", "not an IP multicast group"),
    ("udp_multicast:nonsense", "not an IP multicast group"),
    ("udp_multicast:239.74.163.2:0", "port '0' must be a number"),
    ("udp_multicast:239.74.163.2:x", "port 'x' must be a number"),
    ("socketcan:", "socketcan needs a channel"),
    ("auto", "resolved by `hil run`"),
])
def test_parse_errors_are_one_line(spec, match):
    with pytest.raises(ConfigError, match=match) as e:
        parse_bus_spec(spec)
    assert "\n" not in str(e.value)


@pytest.fixture
def no_can_config(monkeypatch, tmp_path):
    for k in list(os.environ):
        if k.startswith("CAN_"):
            monkeypatch.delenv(k)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(tmp_path / "can.conf")])
    return tmp_path


def test_empty_spec_uses_python_can_env(no_can_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "envchan")
    assert parse_bus_spec("") == BusSpec("virtual", "envchan", {})


def test_empty_spec_uses_python_can_file(no_can_config):
    (no_can_config / "can.conf").write_text("[default]\ninterface = udp_multicast\nchannel = 239.74.163.9\n"
                                           "port = 43300\n")
    spec = parse_bus_spec("")
    assert (spec.interface, spec.channel, spec.kwargs["port"]) == ("udp_multicast", "239.74.163.9", 43300)


def test_empty_spec_without_config(no_can_config):
    with pytest.raises(ConfigError, match="no interface in python-can's config"):
        parse_bus_spec("")


# ---------------------------------------------------------------------------------------------- open_bus guards


def eafnosupport():
    raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")


def test_socketcan_without_kernel_support(monkeypatch):
    monkeypatch.setattr(busmod, "_probe_af_can", eafnosupport)
    with pytest.raises(BusError) as e:
        open_bus("vcan0")
    msg = str(e.value)
    assert "vcan0 does not exist" in msg and "no SocketCAN" in msg and "tools/vcan-up.sh" in msg
    assert "--bus auto" in msg
    assert "\n" not in msg
    assert not vcan_available()


def test_missing_vcan_channel(monkeypatch):
    monkeypatch.setattr(busmod, "_probe_af_can", lambda: None)
    name = "vcan" + uuid.uuid4().hex[:6]
    with pytest.raises(BusError) as e:
        open_bus(name)
    assert str(e.value) == (f"{name} does not exist: create it with `sudo tools/vcan-up.sh {name}` "
                            f"(modprobe vcan; ip link add dev {name} type vcan; ip link set up {name})")
    with pytest.raises(BusError, match=r"^nocan7 does not exist \(no such network interface"):
        open_bus("socketcan:nocan7")


def test_real_socketcan_probe_is_consistent():
    # whichever kernel this is, opening a vcan channel that is not there says why in one line
    name = "vcan0" if not vcan_available() else "vcan" + uuid.uuid4().hex[:6]
    with pytest.raises(BusError) as e:
        open_bus(name)
    why = "no SocketCAN" if not busmod.socketcan_supported() else "does not exist"
    assert why in str(e.value) and "\n" not in str(e.value)


class FakeBus(can.BusABC):
    def __init__(self, channel=None, **kwargs):
        self.kwargs = kwargs
        super().__init__(channel=channel)

    def send(self, msg, timeout=None):
        pass

    def _recv_internal(self, timeout):
        return None, True


def test_multicast_refused_outside_private_netns(monkeypatch):
    def no_bus(**kw):
        raise AssertionError("must not open a multicast socket here")

    monkeypatch.setattr(netns, "is_private_netns", lambda: False)
    monkeypatch.setattr(can, "Bus", no_bus)
    monkeypatch.delenv("HIL_ALLOW_MULTICAST", raising=False)
    with pytest.raises(BusError) as e:
        open_bus("udp_multicast:239.74.163.2")
    msg = str(e.value)
    assert "refusing udp_multicast outside a private network namespace" in msg and "HIL_ALLOW_MULTICAST=1" in msg
    assert "\n" not in msg


def test_multicast_kwargs_when_allowed(monkeypatch):
    seen = {}

    def fake_bus(**kw):
        seen.update(kw)
        return FakeBus(**kw)

    monkeypatch.setattr(netns, "is_private_netns", lambda: False)
    monkeypatch.setattr(can, "Bus", fake_bus)
    monkeypatch.setenv("HIL_ALLOW_MULTICAST", "1")
    b = open_bus("udp_multicast:239.74.163.2:43210", receive_own=True)
    b.shutdown()
    # fd=False, the port, and never receive_own_messages (udp_multicast raises on it and echoes anyway)
    assert seen == {"interface": "udp_multicast", "channel": "239.74.163.2", "fd": False, "port": 43210}


def test_open_failure_is_bus_error(monkeypatch):
    def failing_bus(**kw):
        raise can.CanInterfaceNotImplementedError("driver\nnot found")

    monkeypatch.setattr(can, "Bus", failing_bus)
    with pytest.raises(BusError, match=r"^--bus 'pcan:PCAN_USBBUS1': cannot open pcan channel 'PCAN_USBBUS1': "
                                       r"driver not found$"):
        open_bus("pcan:PCAN_USBBUS1")


# ---------------------------------------------------------------------------------------------- virtual + filter


def test_virtual_pair_and_own_id_filter():
    ch = chan()
    with open_bus(f"virtual:{ch}", own_tx_ids={0x060}) as plant, open_bus(f"virtual:{ch}",
                                                                          own_tx_ids={0x050}) as ctrl:
        assert isinstance(plant, FilteredBus) and plant.protocol == can.CanProtocol.CAN_20
        plant.send(frame(0x060, b"fb"))
        ctrl.send(frame(0x050, b"cmd"))
        got = ctrl.recv(1.0)
        assert (got.arbitration_id, bytes(got.data)) == (0x060, b"fb")
        got = plant.recv(1.0)
        assert (got.arbitration_id, bytes(got.data)) == (0x050, b"cmd")
        assert plant.recv(0.0) is None and ctrl.recv(0.0) is None


def test_filter_drops_echoes_and_keeps_foreign_frames_behind_them():
    ch = chan()
    # receive_own_messages=True makes the virtual bus echo like udp_multicast does
    echoing = can.Bus(interface="virtual", channel=ch, receive_own_messages=True)
    node = FilteredBus(echoing, {0x060, 0x200})
    other = can.Bus(interface="virtual", channel=ch)
    try:
        for _ in range(5):
            node.send(frame(0x060))
        node.send(frame(0x200))
        other.send(frame(0x050))
        time.sleep(0.05)
        got = node.recv(0.0)  # a zero timeout still skips all queued echoes
        assert got is not None and got.arbitration_id == 0x050
        assert node.own_dropped == 6
        ext = can.Message(arbitration_id=0x060, data=b"", is_extended_id=True)  # 29-bit: not ours
        other.send(ext)
        assert node.recv(1.0).is_extended_id
        node.send(frame(0x060))
        t0 = time.monotonic()
        assert node.recv(0.05) is None  # only an echo queued: times out
        assert 0.04 < time.monotonic() - t0 < 1.0
    finally:
        node.shutdown()
        other.shutdown()
    assert echoing._is_shutdown


def test_receive_own_returns_echo_unfiltered():
    ch = chan()
    b = open_bus(f"virtual:{ch}", receive_own=True, own_tx_ids={0x060})
    try:
        assert not isinstance(b, FilteredBus)
        b.send(frame(0x060))
        assert b.recv(1.0).arbitration_id == 0x060
    finally:
        b.shutdown()


def test_filtered_bus_works_with_notifier_filters_and_periodic():
    ch = chan()
    node = open_bus(f"virtual:{ch}", own_tx_ids={0x060})
    peer = open_bus(f"virtual:{ch}")
    reader = can.BufferedReader()
    notifier = can.Notifier(node, [reader], timeout=0.05)
    try:
        node.set_filters([{"can_id": 0x050, "can_mask": 0x7FF, "extended": False}])
        peer.send(frame(0x051))
        peer.send(frame(0x050))
        got = reader.get_message(1.0)
        assert got.arbitration_id == 0x050
        task = node.send_periodic(frame(0x060), 0.005)
        seen = [peer.recv(1.0) for _ in range(3)]
        task.stop()
        assert all(m is not None and m.arbitration_id == 0x060 for m in seen)
    finally:
        notifier.stop()
        node.shutdown()
        peer.shutdown()


# ---------------------------------------------------------------------------------------------- netns (children)


def run_py(code: str, *prefix: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([*prefix, sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_can_create_netns_is_bool():
    assert isinstance(NETNS_OK, bool)


@pytest.mark.skipif(not NETNS_OK, reason="cannot create a network namespace here")
def test_is_private_netns_in_a_fresh_namespace():
    r = run_py("from hil.canbus.netns import is_private_netns; print(is_private_netns())", "unshare", "-n")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "True"


def test_a_frame_with_an_own_id_that_is_no_echo_is_delivered_and_counted_as_foreign():
    ch = chan()
    echoing = can.Bus(interface="virtual", channel=ch, receive_own_messages=True)
    node = FilteredBus(echoing, {0x050})
    rogue = can.Bus(interface="virtual", channel=ch)
    quiet = FilteredBus(can.Bus(interface="virtual", channel=ch), {0x050}, echoes=False)  # socketcan-like
    try:
        node.send(can.Message(arbitration_id=0x050, data=b"genuine", is_extended_id=False))
        rogue.send(can.Message(arbitration_id=0x050, data=b"rogue", is_extended_id=False))
        got = node.recv(1.0)
        assert (got.arbitration_id, bytes(got.data)) == (0x050, b"rogue")  # the echo before it dropped
        assert (node.own_dropped, node.own_id_foreign) == (1, 1)
        # a copy of the node's own frame replayed later is no echo once the real echo came back
        rogue.send(can.Message(arbitration_id=0x050, data=b"genuine", is_extended_id=False))
        assert bytes(node.recv(1.0).data) == b"genuine" and node.own_id_foreign == 2
        # without echoes (socketcan's default) every own-ID frame from the bus is foreign
        assert bytes(quiet.recv(1.0).data) == b"genuine" and quiet.own_id_foreign == 1  # node's send
        assert bytes(quiet.recv(1.0).data) == b"rogue"
    finally:
        for b in (node, rogue, quiet):
            b.shutdown()


def test_an_echo_read_hundreds_of_own_frames_late_is_still_an_echo_and_the_window_is_bounded():
    # a receiver draining a backlog reads its echoes long after it sent them: they are no foreign frames
    # (a false intrusion); an echo older than ECHO_WINDOW transmissions is forgotten, memory stays bounded
    ch = chan()
    echoing = can.Bus(interface="virtual", channel=ch, receive_own_messages=True)
    node = FilteredBus(echoing, {0x050, 0x060})
    rogue = can.Bus(interface="virtual", channel=ch)
    try:
        n = 600
        for i in range(n):  # 16 distinct payloads, as an alive counter gives: each frame sent ~37 times
            node.send(can.Message(arbitration_id=0x050 + 0x10 * (i % 2), data=bytes([i % 16]), is_extended_id=False))
        rogue.send(can.Message(arbitration_id=0x050, data=b"rogue", is_extended_id=False))
        got = node.recv(1.0)
        assert bytes(got.data) == b"rogue" and (node.own_dropped, node.own_id_foreign) == (n, 1)
        assert node._pending == {}  # every remembered transmission met its echo
        for _ in range(FilteredBus.ECHO_WINDOW + 10):  # sent, echoes never read
            node.send(can.Message(arbitration_id=0x060, data=b"y", is_extended_id=False))
        assert len(node._sent) == FilteredBus.ECHO_WINDOW
        assert sum(len(q) for q in node._pending.values()) == FilteredBus.ECHO_WINDOW
    finally:
        for b in (node, rogue):
            b.shutdown()


@pytest.mark.skipif(not NETNS_OK, reason="cannot create a network namespace here")
def test_enter_private_netns_and_multicast_echo_filter_in_a_child():
    code = r"""
import can
from hil.canbus import netns
from hil.canbus.bus import open_bus
netns.enter_private_netns()
assert netns.is_private_netns()
a = open_bus("udp_multicast:239.74.163.2:43901", own_tx_ids={0x060})
b = open_bus("udp_multicast:239.74.163.2:43901", own_tx_ids={0x050})
try:
    a.send(can.Message(arbitration_id=0x060, data=b"A", is_extended_id=False))
    b.send(can.Message(arbitration_id=0x050, data=b"B", is_extended_id=False))
    ra, rb = a.recv(2.0), b.recv(2.0)
    assert (ra.arbitration_id, bytes(ra.data)) == (0x050, b"B"), ra
    assert (rb.arbitration_id, bytes(rb.data)) == (0x060, b"A"), rb
    assert a.recv(0.2) is None and b.recv(0.2) is None
    assert a.own_dropped == 1 and b.own_dropped == 1
    assert not a.protocol == can.CanProtocol.CAN_FD
finally:
    a.shutdown(); b.shutdown()
print("ok")
"""
    r = run_py(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"


def test_a_datagram_that_is_no_valid_frame_is_counted_and_dropped_in_a_child():
    # a third node's 20-byte frame without the FD flag: python-can's udp_multicast cannot unpack it and raises
    # from recv; the receiver counts it, drops it and goes on with the next frame
    code = r"""
import can
from hil.canbus import netns
from hil.canbus.bus import open_bus
netns.enter_private_netns()
a = open_bus("udp_multicast:239.74.163.2:43902", own_tx_ids={0x060})
b = open_bus("udp_multicast:239.74.163.2:43902", own_tx_ids={0x050})
try:
    b.send(can.Message(arbitration_id=0x050, data=bytes(20), is_extended_id=False, check=False))
    b.send(can.Message(arbitration_id=0x050, data=b"B", is_extended_id=False))
    ra = a.recv(2.0)
    assert (ra.arbitration_id, bytes(ra.data)) == (0x050, b"B"), ra
    assert a.malformed == 1, a.malformed
    b.send(can.Message(arbitration_id=0x050, data=bytes(20), is_extended_id=False, check=False))
    assert a.recv(0.3) is None and a.malformed == 2
    print("ok")
finally:
    a.shutdown()
    b.shutdown()
"""
    r = run_py(code)
    assert (r.returncode, r.stdout.strip()) == (0, "ok"), r.stderr


def test_enter_private_netns_failure_is_bus_error_in_a_child():
    code = r"""
import ctypes, errno
from hil.canbus import netns
from hil.errors import BusError
class FakeLibc:
    def unshare(self, flags):
        ctypes.set_errno(errno.EPERM)
        return -1
netns.ctypes.CDLL = lambda *a, **k: FakeLibc()
try:
    netns.enter_private_netns()
except BusError as e:
    print(e)
"""
    r = run_py(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ("cannot create a private network namespace: unshare(CLONE_NEWNET) failed: "
                                "Operation not permitted (needs root or CAP_SYS_ADMIN)")


@pytest.mark.skipif(not NETNS_OK, reason="cannot create a network namespace here")
def test_vcan_up_script_in_a_throwaway_namespace():
    r = subprocess.run(["unshare", "-n", "sh", str(ROOT / "tools" / "vcan-up.sh"), "vcan0"], capture_output=True,
                       text=True, timeout=30)
    if r.returncode == 0:
        assert "vcan0" in r.stdout
    else:
        assert r.returncode == 2, r.stderr
        assert "no SocketCAN/vcan support" in r.stderr and "udp_multicast" in r.stderr
    r = subprocess.run(["unshare", "-n", "sh", str(ROOT / "tools" / "vcan-up.sh"), "lo"], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 0 and "already existed" in r.stdout
