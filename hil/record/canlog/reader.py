"""Reading CAN logs: :func:`read_log`, with the file and line (or byte offset) of the first bad record."""

from __future__ import annotations

import base64
import binascii
import struct
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import can

from hil.errors import LogError
from hil.record.canlog.formats import _have_asammdf, _mf4_missing, _suffix

_CAN_ERR_FLAG = 0x20000000
_CSV_HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"
_FD_LENGTHS = {0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64}


def read_log(path: Path | str) -> Iterator[can.Message]:
    """Iterate the frames of a CAN log (format by suffix). Raises LogError naming file and line/byte.

    Missing, unreadable or unknown-format files raise here; bad records raise while iterating, after the
    frames before them have been yielded.
    """
    p = Path(path)
    suffix = _suffix(p)
    if not p.exists():
        raise LogError(f"{p}: no such CAN log")
    if p.is_dir():
        raise LogError(f"{p}: is a directory, not a CAN log")
    try:
        with open(p, "rb") as f:
            f.read(1)
    except OSError as e:
        raise LogError(f"{p}: cannot read CAN log: {e.strerror or e}") from e
    if suffix == ".log":
        return _read_candump(p)
    if suffix == ".csv":
        return _read_csv(p)
    if suffix == ".asc":
        return _read_asc(p)
    if suffix == ".blf":
        return _read_blf(p)
    if not _have_asammdf():
        raise _mf4_missing(p)
    return _read_generic(p, can.MF4Reader)  # pragma: no cover - needs asammdf


class _Lines:
    """Text lines with their numbers; a last line without newline raises LogError (the file was cut off)."""

    def __init__(self, path: Path, kind: str) -> None:
        self.path = path
        self.kind = kind
        self.lineno = 0
        self.line = ""
        self._f = open(path, encoding="utf-8", errors="strict", newline="")  # noqa: SIM115
        self.closed = False

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        try:
            line = self._f.readline()
        except UnicodeDecodeError as e:
            raise LogError(f"{self.path}:{self.lineno + 1}: not a text {self.kind} (undecodable byte {e.start})") from e
        if not line:
            raise StopIteration
        self.lineno += 1
        self.line = line
        if not line.endswith("\n"):
            if line.strip():
                raise LogError(
                    f"{self.path}:{self.lineno}: truncated {self.kind} line (file ends mid-line): {line.strip()!r}"
                )
            raise StopIteration
        return line

    def readline(self) -> str:
        try:
            return next(self)
        except StopIteration:
            return ""

    def close(self) -> None:
        self._f.close()
        self.closed = True

    def bad(self, what: str, why: str) -> LogError:
        return LogError(f"{self.path}:{self.lineno}: malformed {what} line: {self.line.strip()!r} ({why})")


def _hexbytes(s: str) -> bytes:
    if len(s) % 2:
        raise ValueError("odd number of hex digits")
    return bytes.fromhex(s)


def _parse_candump(line: str) -> can.Message:
    parts = line.split()
    if len(parts) not in (3, 4):
        raise ValueError("expected '(TIME) IFACE ID#DATA [R|T]'")
    ts_s, channel, frame = parts[:3]
    is_rx = True
    if len(parts) == 4:
        if parts[3] not in ("R", "T", "r", "t"):
            raise ValueError(f"direction {parts[3]!r} is not R or T")
        is_rx = parts[3] in ("R", "r")
    if not (ts_s.startswith("(") and ts_s.endswith(")")):
        raise ValueError("timestamp must be '(seconds.micros)'")
    body = ts_s[1:-1]
    sec, dot, frac = body.partition(".")
    if not (sec.isdigit() and dot and frac.isdigit()):
        raise ValueError(f"bad timestamp {ts_s!r}")
    ts = float(body)
    if "#" not in frame:
        raise ValueError("no '#' between id and data")
    id_s, _, data_s = frame.partition("#")
    if len(id_s) not in (3, 8):
        raise ValueError(f"id {id_s!r} must have 3 (standard) or 8 (extended) hex digits")
    can_id = int(id_s, 16)
    ext = len(id_s) == 8
    if not ext and can_id > 0x7FF:
        raise ValueError(f"standard id {id_s} above 0x7FF")
    is_fd = brs = esi = remote = False
    if data_s.startswith("#"):  # CAN FD: ##<flags><data>
        if len(data_s) < 2:
            raise ValueError("CAN FD frame without flags nibble")
        is_fd = True
        flags = int(data_s[1], 16)
        brs, esi = bool(flags & 1), bool(flags & 2)
        data_s = data_s[2:]
    if data_s[:1] in ("R", "r") and not is_fd:
        remote = True
        dlc = int(data_s[1:], 16) if len(data_s) > 1 else 0
        if dlc > 8:
            raise ValueError(f"remote frame length {dlc} > 8")
        data = b""
    else:
        if "_" in data_s and not is_fd:  # classic frame with len8_dlc suffix: data_<dlc>
            data_s, _, dlc_s = data_s.partition("_")
            int(dlc_s, 16)
        data = _hexbytes(data_s)
        dlc = len(data)
        if is_fd:
            if dlc not in _FD_LENGTHS:
                raise ValueError(f"{dlc} bytes is not a CAN FD length")
        elif dlc > 8:
            raise ValueError(f"{dlc} data bytes in a classic frame")
    if ext and can_id & _CAN_ERR_FLAG:
        return can.Message(timestamp=ts, is_error_frame=True, channel=channel, is_rx=is_rx, check=False)
    if ext and can_id > 0x1FFFFFFF:
        raise ValueError(f"extended id {id_s} above 0x1FFFFFFF")
    return can.Message(
        timestamp=ts,
        arbitration_id=can_id,
        is_extended_id=ext,
        is_remote_frame=remote,
        is_fd=is_fd,
        bitrate_switch=brs,
        error_state_indicator=esi,
        dlc=dlc,
        data=data,
        channel=channel,
        is_rx=is_rx,
        check=False,
    )


def _read_candump(p: Path) -> Iterator[can.Message]:
    lines = _Lines(p, "candump")
    try:
        for line in lines:
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            try:
                msg = _parse_candump(s)
            except ValueError as e:
                raise lines.bad("candump", str(e)) from None
            yield msg
    finally:
        lines.close()


def _read_csv(p: Path) -> Iterator[can.Message]:
    lines = _Lines(p, "CSV")
    try:
        first = lines.readline()
        if not first:
            return
        if first.strip() != _CSV_HEADER:
            raise lines.bad("CSV header", f"expected {_CSV_HEADER!r}")
        for line in lines:
            s = line.strip()
            if not s:
                continue
            try:
                fields = s.split(",")
                if len(fields) != 7:
                    raise ValueError(f"{len(fields)} fields, expected 7")
                ts, aid, ext, rtr, err, dlc_s, data_s = fields
                if any(x not in ("0", "1") for x in (ext, rtr, err)):
                    raise ValueError("extended/remote/error must be 0 or 1")
                data = base64.b64decode(data_s, validate=True)
                dlc = int(dlc_s)
                if rtr == "0" and err == "0" and len(data) != dlc:
                    raise ValueError(f"dlc {dlc} but {len(data)} data bytes")
                msg = can.Message(
                    timestamp=float(ts),
                    arbitration_id=int(aid, 16),
                    is_extended_id=ext == "1",
                    is_remote_frame=rtr == "1",
                    is_error_frame=err == "1",
                    dlc=dlc,
                    data=data,
                    check=False,
                )
            except (ValueError, binascii.Error) as e:
                raise lines.bad("CSV", str(e)) from None
            yield msg
    finally:
        lines.close()


def _check_frame(msg: can.Message) -> str | None:
    if msg.is_error_frame or msg.is_remote_frame:
        return None
    n = len(msg.data) if msg.data is not None else 0
    if msg.is_fd:
        return None if n == msg.dlc else f"length {msg.dlc} but {n} data bytes"
    return None if n == min(msg.dlc, 8) else f"dlc {msg.dlc} but {n} data bytes (truncated?)"


def _checked(reader: Iterable[can.Message], bad_data: Callable[[str], LogError],
             bad_frame: Callable[[str], LogError]) -> Iterator[can.Message]:
    """The frames of a python-can reader; whatever it raises, or a frame that fails :func:`_check_frame`,
    becomes the LogError the callbacks build from the reason (they name the file and the place)."""
    it = iter(reader)
    while True:
        try:
            msg = next(it)
        except StopIteration:
            return
        except LogError:
            raise
        except Exception as e:  # noqa: BLE001 - python-can raises ValueError, IndexError, zlib.error...
            raise bad_data(f"{type(e).__name__}: {e}") from None
        why = _check_frame(msg)
        if why:
            raise bad_frame(why)
        yield msg


def _read_asc(p: Path) -> Iterator[can.Message]:
    lines = _Lines(p, "ASC")
    try:
        reader = can.ASCReader(lines, relative_timestamp=False)
        bad = lambda why: lines.bad("ASC", why)  # noqa: E731
        yield from _checked(reader, bad, bad)
    finally:
        lines.close()


_BLF_FILE_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
_BLF_OBJ_HEADER = struct.Struct("<4sHHLL")


def _scan_blf(p: Path) -> None:
    """Check the BLF object structure (python-can's reader silently drops a cut-off last container)."""
    size = p.stat().st_size
    with open(p, "rb") as f:
        head = f.read(_BLF_FILE_HEADER.size)
        if len(head) < _BLF_FILE_HEADER.size or head[:4] != b"LOGG":
            raise LogError(f"{p}: byte 0: not a BLF file (no LOGG header)")
        off = _BLF_FILE_HEADER.unpack(head)[1]
        while off < size:
            f.seek(off)
            h = f.read(_BLF_OBJ_HEADER.size)
            if len(h) < _BLF_OBJ_HEADER.size:
                raise LogError(f"{p}: byte {off}: truncated BLF object header ({len(h)} of 16 bytes)")
            sig, _hsize, _ver, obj_size, _typ = _BLF_OBJ_HEADER.unpack(h)
            if sig != b"LOBJ":
                raise LogError(f"{p}: byte {off}: malformed BLF object (signature {sig!r}, expected b'LOBJ')")
            if obj_size < _BLF_OBJ_HEADER.size:
                raise LogError(f"{p}: byte {off}: malformed BLF object (size {obj_size})")
            end = off + obj_size
            if end > size:
                raise LogError(f"{p}: byte {off}: truncated BLF object ({obj_size} bytes, {size - off} in the file)")
            off = end + obj_size % 4


def _read_blf(p: Path) -> Iterator[can.Message]:
    _scan_blf(p)
    return _read_generic(p, can.BLFReader)


def _read_generic(p: Path, cls: type) -> Iterator[can.Message]:
    kind = p.suffix.lstrip(".").upper()
    try:
        reader = cls(str(p))
    except Exception as e:  # noqa: BLE001
        raise LogError(f"{p}: byte 0: not a readable {kind} file ({type(e).__name__}: {e})") from None
    try:
        yield from _checked(
            reader,
            lambda why: LogError(f"{p}: byte {_tell(reader)}: malformed {kind} data ({why})"),
            lambda why: LogError(f"{p}: byte {_tell(reader)}: malformed {kind} frame: {why}"))
    finally:
        try:
            reader.stop()
        except Exception:  # noqa: BLE001
            pass


def _tell(reader: object) -> str:
    try:
        return str(reader.file.tell())  # type: ignore[attr-defined]
    except Exception:  # noqa: BLE001
        return "?"
