"""hil.record.canlog: round trips per format, canplayer/cantools compatibility, bad logs, full disk."""

from __future__ import annotations

import errno
import io
import re
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil.record.canlog import SUPPORTED_SUFFIXES, CanLogWriter, read_log
from hil.errors import LogError

T0 = 1_700_000_000.123456
FORMATS = [".log", ".asc", ".blf", ".csv"]


def frames(n: int = 300) -> list[can.Message]:
    """Standard and extended IDs, every classic length, both directions, a few remote frames."""
    out = []
    for i in range(n):
        ext = i % 5 == 0
        remote = i % 37 == 3
        length = i % 9
        out.append(
            can.Message(
                timestamp=T0 + i * 1e-3 + (i % 7) * 1.3e-5,
                arbitration_id=(0x1ABC000 + i) if ext else (0x060 + i % 0x700),
                is_extended_id=ext,
                is_remote_frame=remote,
                dlc=length,
                data=b"" if remote else bytes((i * 7 + j) & 0xFF for j in range(length)),
                is_rx=i % 2 == 0,
            )
        )
    return out


def write_all(path: Path, msgs: list[can.Message], **kw) -> CanLogWriter:
    w = CanLogWriter(path, **kw)
    for m in msgs:
        w.write(m)
    w.close()
    return w


# ------------------------------------------------------------------------------------------------ round trip
@pytest.mark.parametrize("suffix", FORMATS)
def test_round_trip(tmp_path: Path, suffix: str) -> None:
    msgs = frames()
    path = tmp_path / f"bus{suffix}"
    w = write_all(path, msgs)
    assert w.error is None and w.frames_written == len(msgs) and w.frames_dropped == 0
    got = list(read_log(path))
    assert len(got) == len(msgs)
    for a, b in zip(msgs, got):
        assert b.arbitration_id == a.arbitration_id
        assert b.is_extended_id == a.is_extended_id
        assert b.is_remote_frame == a.is_remote_frame
        if not (a.is_remote_frame and suffix == ".log"):  # python-can writes a remote frame as "R", no length
            assert b.dlc == a.dlc
        assert bytes(b.data) == bytes(a.data)
        if suffix != ".csv":  # CSV keeps neither direction nor channel
            assert b.is_rx == a.is_rx
    dts = [b.timestamp - a.timestamp for a, b in zip(msgs, got)]
    if suffix == ".asc":
        # the trigger block start is stored to 1 ms, offsets to 1 µs: one common shift in [-1 ms, 0]
        assert -1e-3 - 1e-6 <= dts[0] <= 1e-6
        assert max(dts) - min(dts) <= 2e-6
    else:
        tol = {".log": 0.6e-6, ".blf": 1e-6, ".csv": 0.0}[suffix]
        assert max(abs(d) for d in dts) <= tol + 1e-7 * (suffix != ".csv")
    if suffix == ".log":
        assert {m.channel for m in got} == {"vcan0"}


def test_candump_lines_are_canplayer_syntax(tmp_path: Path) -> None:
    path = tmp_path / "bus.log"
    write_all(path, frames(50), channel="vcan7")
    pat = re.compile(r"^\(\d{10}\.\d{6}\) vcan7 ([0-9A-F]{3}|[0-9A-F]{8})#(R\d?|([0-9A-F]{2}){0,8}) [RT]$")
    lines = path.read_text().splitlines()
    assert len(lines) == 50
    bad = [ln for ln in lines if not pat.match(ln)]
    assert bad == []
    assert lines[1].startswith("(1700000000.124469) vcan7 061#")  # 6 decimals, as canplayer requires


def test_output_decodes_with_the_cantools_cli(tmp_path: Path) -> None:
    dbc = tmp_path / "mini.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: CTRL PLANT\n\n'
        "BO_ 96 Cmd: 8 CTRL\n"
        ' SG_ TorqueCmd : 0|16@1- (0.01,0) [-300|300] "Nm" PLANT\n'
        ' SG_ Counter : 16|4@1+ (1,0) [0|14] "" PLANT\n\n'
        "BO_ 2566844672 Status: 4 PLANT\n"
        ' SG_ SpeedRpm : 0|32@1- (0.125,0) [-12000|12000] "rpm" CTRL\n\n'
    )
    import cantools

    db = cantools.database.load_file(str(dbc))
    cmd, status = db.get_message_by_name("Cmd"), db.get_message_by_name("Status")
    path = tmp_path / "bus.log"
    w = CanLogWriter(path)
    for i in range(5):
        w.write(can.Message(timestamp=T0 + i * 1e-3, arbitration_id=cmd.frame_id, is_extended_id=False,
                            data=cmd.encode({"TorqueCmd": 12.5 * i, "Counter": i}), is_rx=False))
        w.write(can.Message(timestamp=T0 + i * 1e-3 + 5e-4, arbitration_id=status.frame_id, is_extended_id=True,
                            data=status.encode({"SpeedRpm": 100.125 * i})))
    w.close()
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc)],
        stdin=path.open(), capture_output=True, text=True, timeout=60, check=True,
    ).stdout.splitlines()
    assert len(out) == 10
    assert out[2].endswith(":: Cmd(TorqueCmd: 12.5 Nm, Counter: 1)"), out[2]
    assert out[9].endswith(":: Status(SpeedRpm: 400.5 rpm)"), out[9]


def test_snapshot_unstamped_frames_and_listener_use(tmp_path: Path) -> None:
    path = tmp_path / "bus.log"
    w = CanLogWriter(path)
    m = can.Message(arbitration_id=0x100, is_extended_id=False, data=bytearray(b"\x01\x02"))  # timestamp 0.0
    before = time.time()
    w.write(m)
    m.data[0] = 0xFF  # the caller reuses its message: the log keeps what was written
    m.arbitration_id = 0x200
    with can.Bus(interface="virtual", channel="canlog-test", receive_own_messages=False) as rx, \
            can.Bus(interface="virtual", channel="canlog-test") as tx:
        notifier = can.Notifier(rx, [w], timeout=0.05)
        tx.send(can.Message(arbitration_id=0x300, is_extended_id=False, data=b"\x03"))
        deadline = time.time() + 5
        while len(w._queue) + w.frames_written < 2 and time.time() < deadline:
            time.sleep(0.01)
        notifier.stop()
    w.close()
    w.close()  # idempotent
    w.write(m)  # after close: dropped, counted, no error
    got = list(read_log(path))
    assert [(g.arbitration_id, bytes(g.data)) for g in got] == [(0x100, b"\x01\x02"), (0x300, b"\x03")]
    assert before <= got[0].timestamp <= time.time()
    assert w.frames_dropped == 1 and w.error is None


def test_background_thread_writes_without_explicit_flush(tmp_path: Path) -> None:
    path = tmp_path / "bus.log"
    w = CanLogWriter(path, flush_period_s=0.02)
    for m in frames(20):
        w.write(m)
    deadline = time.time() + 5
    while w.frames_written < 20 and time.time() < deadline:
        time.sleep(0.01)
    assert len(path.read_text().splitlines()) == 20  # on disk before close()
    w.close()


# ------------------------------------------------------------------------------------------------ format choice
def test_unknown_suffix_names_the_supported_ones(tmp_path: Path) -> None:
    for name in ("bus.txt", "bus", "bus.trc"):
        with pytest.raises(LogError) as ei:
            CanLogWriter(tmp_path / name)
        assert all(s in str(ei.value) for s in SUPPORTED_SUFFIXES)
        with pytest.raises(LogError, match="unknown CAN log format"):
            read_log(tmp_path / name)


def test_mf4_needs_asammdf(tmp_path: Path) -> None:
    try:
        import asammdf  # noqa: F401
    except ImportError:
        with pytest.raises(LogError, match="asammdf"):
            CanLogWriter(tmp_path / "bus.mf4")
        (tmp_path / "x.mf4").write_bytes(b"MDF     4.10")
        with pytest.raises(LogError, match="asammdf"):
            read_log(tmp_path / "x.mf4")
    else:  # pragma: no cover - not installed here
        path = tmp_path / "bus.mf4"
        write_all(path, frames(20))
        assert [m.arbitration_id for m in read_log(path)] == [m.arbitration_id for m in frames(20)]


def test_cannot_create(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="cannot create"):
        CanLogWriter(tmp_path / "missing-dir" / "bus.log")


# ------------------------------------------------------------------------------------------------ bad logs
def test_missing_and_unreadable(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no such CAN log"):
        read_log(tmp_path / "nope.log")
    (tmp_path / "d.log").mkdir()
    with pytest.raises(LogError, match="is a directory"):
        read_log(tmp_path / "d.log")


GOOD = "(1700000000.000000) vcan0 060#0011223344556677 T\n"


@pytest.mark.parametrize(
    "bad, why",
    [
        ("(1700000000.001000) vcan0 060#00112G T", "non-hexadecimal|odd|invalid"),
        ("(1700000000.001000) vcan0 0600011 T", "no '#'"),
        ("(1700000000.001000) vcan0 0060#0011 T", "3 \\(standard\\) or 8"),
        ("(1700000000.001000) vcan0 060#001 T", "odd number"),
        ("(1700000000.001000) vcan0 060#001122334455667788 T", "9 data bytes"),
        ("(17000x0000.001000) vcan0 060#00 T", "bad timestamp"),
        ("1700000000.001000 vcan0 060#00 T", "timestamp must be"),
        ("(1700000000.001000) vcan0 060#00 X", "direction"),
        ("(1700000000.001000) vcan0", "expected"),
        ("(1700000000.001000) vcan0 800#00 T", "above 0x7FF"),
    ],
)
def test_malformed_candump_line_names_file_and_line(tmp_path: Path, bad: str, why: str) -> None:
    path = tmp_path / "bus.log"
    path.write_text(GOOD + "\n# a comment\n" + bad + "\n" + GOOD)
    it = read_log(path)
    assert next(it).arbitration_id == 0x60  # frames before the bad line are delivered
    with pytest.raises(LogError) as ei:
        list(it)
    msg = str(ei.value)
    assert msg.startswith(f"{path}:4: malformed candump line: "), msg
    assert re.search(why, msg), msg


@pytest.mark.parametrize("suffix", [".log", ".asc", ".csv"])
def test_truncated_text_log_is_reported_at_its_last_line(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"bus{suffix}"
    msgs = frames(40)
    write_all(path, msgs)
    text = path.read_text()
    if suffix == ".asc":
        text = text[: text.rindex("End TriggerBlock")]
    cut = text[: len(text) - 12]  # cut off mid-line, like a killed writer
    path.write_text(cut)
    nlines = cut.count("\n") + 1
    got = []
    with pytest.raises(LogError) as ei:
        for m in read_log(path):
            got.append(m)
    assert str(ei.value).startswith(f"{path}:{nlines}: truncated"), str(ei.value)
    assert len(got) == 39
    assert [bytes(m.data) for m in got] == [bytes(m.data) for m in msgs[:39]]


def test_malformed_asc_and_csv_lines(tmp_path: Path) -> None:
    asc = tmp_path / "bus.asc"
    write_all(asc, frames(10))
    lines = asc.read_text().splitlines(keepends=True)
    i = next(k for k, ln in enumerate(lines) if " d 4 " in ln)
    lines[i] = lines[i].split(" d 4 ")[0] + " d 3 00 11\n"  # dlc 3, two bytes
    asc.write_text("".join(lines))
    with pytest.raises(LogError, match=rf"^{re.escape(str(asc))}:{i + 1}: malformed ASC line: .*dlc 3 but 2"):
        list(read_log(asc))

    csv = tmp_path / "bus.csv"
    write_all(csv, frames(5))
    lines = csv.read_text().splitlines(keepends=True)
    lines[3] = "1700000000.1,0x61,0,0,0,2,@@@\n"
    csv.write_text("".join(lines))
    with pytest.raises(LogError, match=rf"^{re.escape(str(csv))}:4: malformed CSV line"):
        list(read_log(csv))
    csv.write_text("time,id\n")
    with pytest.raises(LogError, match=":1: malformed CSV header"):
        list(read_log(csv))


def test_truncated_and_corrupt_blf_name_the_byte(tmp_path: Path) -> None:
    path = tmp_path / "bus.blf"
    w = CanLogWriter(path)
    for k, m in enumerate(frames(600)):
        w.write(m)
        if k % 200 == 199:
            w.flush()  # three containers
    w.close()
    data = path.read_bytes()
    assert len(list(read_log(path))) == 600
    path.write_bytes(data[:-30])
    with pytest.raises(LogError, match=r"bus\.blf: byte \d+: truncated BLF object"):
        list(read_log(path))
    path.write_bytes(data[:200] + b"XXXX" + data[204:])
    with pytest.raises(LogError, match=r"bus\.blf: byte \d+: malformed BLF"):
        list(read_log(path))
    path.write_bytes(b"not a blf file at all" * 10)
    with pytest.raises(LogError, match=r"bus\.blf: byte 0: not a BLF file"):
        list(read_log(path))


# ------------------------------------------------------------------------------------------------ full disk
class FullDisk(io.RawIOBase):
    """A file on a disk that fills up after ``quota`` bytes: a partial write, then ENOSPC (errno 28)."""

    def __init__(self, path: Path, quota: int) -> None:
        self._f = open(path, "wb", buffering=0)
        self.quota = quota

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, off: int, whence: int = 0) -> int:
        return self._f.seek(off, whence)

    def tell(self) -> int:
        return self._f.tell()

    def write(self, b) -> int:
        room = self.quota - self._f.tell()
        if room <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        return self._f.write(bytes(b)[:room])

    def close(self) -> None:
        self._f.close()
        super().close()


@pytest.mark.parametrize("suffix", FORMATS)
def test_disk_full_keeps_earlier_frames_readable(tmp_path: Path, suffix: str, monkeypatch) -> None:
    path = tmp_path / f"bus{suffix}"
    msgs = frames(3000)
    probe = tmp_path / f"probe{suffix}"
    w = CanLogWriter(probe)
    for m in msgs[:1000]:
        w.write(m)
    w.flush()
    quota = probe.stat().st_size + 2000  # room for the first flush and a bit of the second
    w.close()

    def opener(p: Path, binary: bool):
        raw = FullDisk(p, quota)
        buf = io.BufferedWriter(raw)
        return buf if binary else io.TextIOWrapper(buf, encoding="utf-8", newline="\n")

    monkeypatch.setattr("hil.record.canlog.writer._open_file", opener)
    w = CanLogWriter(path)
    for m in msgs[:1000]:
        w.write(m)
    w.flush()
    assert w.error is None and w.frames_written == 1000
    for m in msgs[1000:]:
        w.write(m)  # never raises into the loop
    w.flush()
    w.write(msgs[0])
    w.close()
    assert isinstance(w.error, LogError)
    assert "Errno 28" in str(w.error) and str(path) in str(w.error) and "1000 frames kept" in str(w.error)
    assert w.frames_written == 1000 and w.frames_dropped == 2001
    got = list(read_log(path))  # no LogError: the file ends at the last good flush
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(m.arbitration_id, bytes(m.data)) for m in msgs[:1000]]
