"""What SocketCAN does that the udp_multicast stand-in hides, on a real vcan0 (``make test-vcan``'s guest).

- own echo: a socketcan socket does not receive its own frames unless ``receive_own_messages`` is set
  (hil never sets it: ``open_bus(receive_own=False)``; the daemons must not hear themselves);
- kernel receive timestamps (SO_TIMESTAMP): ``msg.timestamp`` is when the kernel queued the frame, not
  when Python read it;
- kernel-side ID filters (python-can ``can_filters`` = CAN_RAW filters), and own-ID frames of a second sender;
- a full transmit queue: ENOBUFS, which hil's daemon send path counts and reports instead of raising;
- CAN FD on vcan0 (MTU 72): python-can FD frames, hil's CAN FD profile, and classical sockets that never see them;
- the one-line error (exit 2) when the interface is missing or down.
"""

from __future__ import annotations

import errno
import os
import signal
import time
from pathlib import Path

import can
import pytest

from hil.canbus.bus import open_bus
from tests.conftest import time_scale
from tests.vcan.conftest import CHANNEL, ip, needs_root, needs_socketcan

pytestmark = [pytest.mark.bus, pytest.mark.vcan, needs_socketcan, pytest.mark.timeout(60)]

WAIT_S = 2.0 * time_scale()  # a frame already in the socket's queue; only the reading side is slow
QUIET_S = 0.3  # how long "nothing arrives" is watched


def _frame(can_id: int, n: int = 0, **kw) -> can.Message:
    return can.Message(arbitration_id=can_id, data=n.to_bytes(4, "little") + b"\xa5" * 4, is_extended_id=False,
                       **kw)


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(QUIET_S)) is not None:
        out.append(m)
    return out


def test_no_own_echo_unless_receive_own_is_asked_for():
    with open_bus(CHANNEL) as a, open_bus(CHANNEL) as b, open_bus(CHANNEL, receive_own=True) as echoing:
        a.send(_frame(0x7A1, 1))
        got = b.recv(WAIT_S)
        # python-can's is_rx is False for every frame sent from this host (MSG_DONTROUTE), so on vcan it
        # cannot tell an own echo from a peer's frame: only receive_own_messages decides what comes back
        assert got is not None and got.arbitration_id == 0x7A1 and not got.is_rx
        assert a.recv(QUIET_S) is None, "a socketcan socket heard its own frame without receive_own_messages"
        assert [m.arbitration_id for m in _drain(echoing)] == [0x7A1]  # other senders' frames: always
        echoing.send(_frame(0x7A2, 2))
        own = echoing.recv(WAIT_S)
        assert own is not None and own.arbitration_id == 0x7A2 and not own.is_rx
        assert [m.arbitration_id for m in _drain(b)] == [0x7A2]


def test_receive_timestamps_come_from_the_kernel():
    with open_bus(CHANNEL) as a, open_bus(CHANNEL) as b:
        before = time.time()
        a.send(_frame(0x7A3))
        time.sleep(0.5)
        read_at = time.time()
        got = b.recv(WAIT_S)
        assert got is not None
        # stamped when the kernel queued it (right after the send), not when Python read it 0.5 s later
        assert before - 0.01 <= got.timestamp <= read_at - 0.45, (before, got.timestamp, read_at)


def test_kernel_side_id_filters_and_foreign_own_id_frames():
    """python-can's ``can_filters`` on socketcan are CAN_RAW filters: the kernel drops the other IDs, nothing
    is matched in Python. And ``open_bus(own_tx_ids=...)`` on socketcan delivers (and counts) another
    sender's frame with an own ID, since the kernel never echoes: that is a second transmitter."""
    wanted = [{"can_id": 0x102, "can_mask": 0x7FF, "extended": False},
              {"can_id": 0x103, "can_mask": 0x7FF, "extended": False}]
    traffic = [_frame(0x100), _frame(0x102), _frame(0x101), _frame(0x103),
               can.Message(arbitration_id=0x102, data=b"\x01", is_extended_id=True)]
    with can.Bus(interface="socketcan", channel=CHANNEL, can_filters=wanted) as filtered, \
            open_bus(CHANNEL, own_tx_ids={0x100, 0x101}) as node, open_bus(CHANNEL) as other:
        assert filtered._is_filtered  # python-can set CAN_RAW_FILTER: no user-space matching
        for m in traffic:
            other.send(m)
        assert [(m.arbitration_id, m.is_extended_id) for m in _drain(filtered)] == [(0x102, False), (0x103, False)]
        assert [m.arbitration_id for m in _drain(node)] == [0x100, 0x102, 0x101, 0x103, 0x102]
        assert node.own_id_foreign == 2 and node.own_dropped == 0
        node.send(_frame(0x100))  # its own frame: out on the bus, never back to itself
        assert [m.arbitration_id for m in _drain(other)] == [0x100] and node.recv(QUIET_S) is None


@needs_root
def test_a_flood_into_a_full_transmit_queue_is_counted_as_enobufs_never_raised(scratch_vcan):
    """A transmit queue of txqueuelen 10 frames (CAN's default length) in front of a bus that does not drain
    for 2 s (netem: delay 2 s, limit = txqueuelen; on real CAN: no node ACKs, or a bus too slow for the
    load): the kernel answers the rest of a flood with ENOBUFS; hil's send counts each, never raises."""
    from hil.canbus.codec import Codec
    from hil.daemon.common import TxCounter, send

    dev = scratch_vcan("vcanflood")
    ip("link", "set", dev, "txqueuelen", "10")
    qlen = int(Path(f"/sys/class/net/{dev}/tx_queue_len").read_text())
    assert qlen == 10
    tc = os.popen(f"tc qdisc replace dev {dev} root netem delay 2s limit {qlen} 2>&1").read()
    assert "netem" in os.popen(f"tc qdisc show dev {dev}").read(), tc
    codec = Codec()
    tx = TxCounter(codec.profile)
    n = 300
    with open_bus(dev) as sender, open_bus(dev) as listener:
        enc, values = codec.encoder("INV_Feedback"), codec.initial_values("INV_Feedback")
        for _ in range(n):
            send(sender, enc.encode(values), tx, None)  # the daemons' way out (send_frames): never raises
        assert tx.errors > 0 and tx.frames >= qlen, f"a {n}-frame burst into a {qlen}-frame queue: {tx}"
        assert tx.frames + tx.errors == n
        assert os.strerror(errno.ENOBUFS) in tx.last_error, tx.last_error
        # the accepted frames leave the queue 2 s after they went in (late, on a starved guest): wait for each
        heard: list[can.Message] = []
        while len(heard) < tx.frames and (m := listener.recv(2.0 + WAIT_S)) is not None:
            heard.append(m)
        assert listener.recv(QUIET_S) is None, "more frames arrived than the sender counted as sent"
        assert len(heard) == tx.frames  # every frame the sender counted as sent arrived, the rest did not
        assert all(codec.decode(m).crc_ok for m in heard)
    assert tx.stats(1.0)["tx_errors"] == tx.errors and tx.stats(1.0)["tx_last_error"] == tx.last_error


def test_can_fd_frames_on_vcan0():
    mtu = int(Path(f"/sys/class/net/{CHANNEL}/mtu").read_text())
    assert mtu == 72, f"{CHANNEL} has MTU {mtu}: not CAN FD capable (ip link set {CHANNEL} mtu 72)"
    payload = bytes(range(64))
    with can.Bus(interface="socketcan", channel=CHANNEL, fd=True) as a, \
            can.Bus(interface="socketcan", channel=CHANNEL, fd=True) as b, \
            can.Bus(interface="socketcan", channel=CHANNEL, fd=False) as classic:
        a.send(can.Message(arbitration_id=0x321, data=payload, is_fd=True, bitrate_switch=True,
                           is_extended_id=False))
        got = b.recv(WAIT_S)
        assert got is not None and got.is_fd and got.bitrate_switch and bytes(got.data) == payload
        assert got.dlc == 64
        assert classic.recv(QUIET_S) is None, "a classical CAN socket received an FD frame"
        # hil's classical codec: an FD frame with a DBC ID but 64 bytes is refused as a wrong length, never
        # decoded as if it were the 8-byte message
        from hil.canbus.codec import Codec

        codec = Codec()
        fid = codec.frame_id("INV_Feedback")
        a.send(can.Message(arbitration_id=fid, data=payload, is_fd=True, is_extended_id=False))
        fd_frame = b.recv(WAIT_S)
        assert fd_frame is not None and fd_frame.is_fd
        decoded = codec.decode(fd_frame)
        assert decoded is not None and decoded.name == "INV_Feedback" and not decoded.dlc_ok
        a.send(_frame(0x322, 7))  # classical frames reach both kinds of socket
        assert b.recv(WAIT_S).arbitration_id == 0x322 and classic.recv(WAIT_S).arbitration_id == 0x322


def test_the_can_fd_profile_over_vcan0():
    """hil's CAN FD profile (dbc/hil_ev_fd.dbc) through ``open_bus(fd=True)`` on both ends: FD frames with the
    bit-rate switch, decoded with counter and CRC intact; a classical hil bus never sees them."""
    from hil.canbus.codec import FD_DBC, Codec

    codec = Codec(FD_DBC)
    names = [n for n in ("INV_Feedback", "MCU_CurrentCmd") if n in codec.message_names]
    assert names
    with open_bus(CHANNEL, fd=True) as tx, open_bus(CHANNEL, fd=True) as rx, open_bus(CHANNEL) as classic:
        sent = []
        for name in names:
            enc = codec.encoder(name)
            for _ in range(3):
                msg = enc.encode(codec.initial_values(name))
                assert msg.is_fd
                tx.send(msg)
                sent.append(msg)
        got = _drain(rx)
        assert [(m.arbitration_id, bytes(m.data), m.is_fd, m.bitrate_switch) for m in got] == \
            [(m.arbitration_id, bytes(m.data), True, m.bitrate_switch) for m in sent]
        decoded = [codec.decode(m) for m in got]
        assert all(d is not None and d.crc_ok and d.dlc_ok for d in decoded)
        assert [d.counter for d in decoded] == [0, 1, 2] * len(names)
        assert classic.recv(QUIET_S) is None, "a classical hil bus received FD frames"


def _plant_main_error(channel: str, capsys) -> tuple[int, list[str]]:
    """``hil-plant --bus CHANNEL`` in this process (a process start costs ~30 s in the guest); its exit
    code and stderr lines. The daemon's SIGINT/SIGTERM handlers are put back afterwards."""
    from hil.cli.plant import main

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = main(["--bus", channel, "--wait-peer", "1", "--quiet"])
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
    captured = capsys.readouterr()
    assert captured.out == ""
    return rc, captured.err.strip().splitlines()


def test_a_missing_vcan_interface_is_one_line_exit_2(capsys):
    absent = next(f"vcan{n}" for n in range(90, 200) if not Path(f"/sys/class/net/vcan{n}").exists())
    rc, lines = _plant_main_error(absent, capsys)
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0].startswith("hil-plant: error:") and f"{absent} does not exist" in lines[0], lines
    assert f"ip link add dev {absent} type vcan" in lines[0], lines


@needs_root
def test_a_vcan_interface_that_is_down_is_one_line_exit_2(capsys, scratch_vcan):
    down = scratch_vcan("vcandown", up=False)
    rc, lines = _plant_main_error(down, capsys)
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0].startswith("hil-plant: error:") and f"{down} is down" in lines[0], lines
    assert f"ip link set up {down}" in lines[0], lines
