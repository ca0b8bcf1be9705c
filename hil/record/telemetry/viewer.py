"""The live link to a Rerun viewer: its own thread and RecordingStream, so that a viewer that is down, slow or
wrong never blocks the file or grows memory (see the package docstring, "Live viewer")."""

from __future__ import annotations

import socket
import threading
import time
import urllib.parse
from collections import deque

import rerun as rr

from hil.realtime.rt import demote_current_thread
from hil.record.telemetry.entities import build_blueprint

_SERVE_MEMORY_LIMIT = "64MiB"
_VIEWER_QUEUE_BATCHES = 32
_VIEWER_RETRY_S = 3.0
_VIEWER_PROBE_TIMEOUT_S = 0.5
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"  # + empty SETTINGS
_VIEWER_FLUSH_TIMEOUT_S = 2.0
_YIELD_S = 1e-4  # pause between Rerun calls so the control loop gets the GIL


def _parse_connect(connect: str) -> tuple[str, str, int]:
    """``connect`` → ``("client", url, port)`` or ``("serve", "127.0.0.1", port)``."""
    c = connect.strip()
    if c == "serve" or c.startswith("serve:"):
        port_s = c[len("serve:") :] if c.startswith("serve:") else "9876"
        try:
            port = int(port_s)
        except ValueError:
            raise ValueError(f"--rerun-connect {connect!r}: expected serve or serve:PORT") from None
        return "serve", "127.0.0.1", port
    if c.isdigit():
        c = f"127.0.0.1:{c}"
    if "://" not in c:
        c = f"rerun+http://{c}/proxy"
    u = urllib.parse.urlsplit(c)
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname:
        raise ValueError(
            f"--rerun-connect {connect!r}: expected rerun+http://HOST:PORT/proxy, HOST:PORT, PORT or serve[:PORT]"
        )
    port = u.port or (443 if u.scheme in ("rerun", "rerun+https") else 9876)
    if not u.path or u.path == "/":
        c = urllib.parse.urlunsplit((u.scheme, u.netloc, "/proxy", "", ""))
    return "client", c, port


class _ViewerLink(threading.Thread):
    """Owns the live-viewer RecordingStream; never lets the viewer block the file or grow memory."""

    def __init__(self, connect: str, application_id: str, recording_id: str, blueprint: bool, styles):
        super().__init__(name="hil-telemetry-viewer", daemon=True)
        self.mode, self.target, self.port = _parse_connect(connect)
        self._app = application_id
        self._rid = recording_id
        self._blueprint = blueprint
        self._styles = styles
        self._queue: deque = deque(maxlen=_VIEWER_QUEUE_BATCHES)
        self._wake = threading.Event()
        self._halt = threading.Event()
        self._stream: rr.RecordingStream | None = None
        self._next_try = 0.0
        self.status = "starting"
        self.batches_dropped = 0

    def submit(self, batch: list[tuple[str, object, object]]) -> None:
        if len(self._queue) == self._queue.maxlen:
            self.batches_dropped += 1
        self._queue.append(batch)
        self._wake.set()

    def stop(self, timeout: float) -> None:
        self._halt.set()
        self._wake.set()
        self.join(timeout)

    def _reachable(self) -> bool:
        """Something speaking HTTP/2 (gRPC) listens at the target? Never lets rerun connect to anything else.

        A GrpcSink whose server never completes the HTTP/2 handshake (a wrong port that some other service
        accepts) blocks ``set_sinks`` and, at interpreter exit, rerun's shutdown flush, without end. So for
        ``rerun+http`` the probe sends the HTTP/2 client preface and wants the server's SETTINGS frame back.
        """
        u = urllib.parse.urlsplit(self.target)
        try:
            with socket.create_connection((u.hostname or "127.0.0.1", self.port), timeout=_VIEWER_PROBE_TIMEOUT_S) as s:
                if u.scheme != "rerun+http":
                    return True  # TLS: a TCP connect is all we can check cheaply
                s.settimeout(_VIEWER_PROBE_TIMEOUT_S)
                s.sendall(_H2_PREFACE)
                head = b""
                while len(head) < 9:
                    chunk = s.recv(9 - len(head))
                    if not chunk:
                        return False
                    head += chunk
                return head[3] == 0x04  # frame type SETTINGS
        except OSError:
            return False

    def _open(self) -> None:
        if self.mode == "client" and not self._reachable():
            self.status = f"unreachable: no gRPC server at {self.target}; live data dropped, retrying"
            return
        stream = rr.RecordingStream(self._app, recording_id=self._rid, send_properties=False)
        stream.set_log_time_enabled(False)
        bp = build_blueprint() if self._blueprint else None
        if self.mode == "serve":
            sink = rr.GrpcServerSink(
                bind_ip="127.0.0.1", port=self.port, server_memory_limit=_SERVE_MEMORY_LIMIT
            )
            where = sink.uri
        else:
            sink = rr.GrpcSink(self.target)
            where = self.target
        stream.set_sinks(sink, default_blueprint=bp)
        for ent, style in self._styles:
            stream.log(ent, style, static=True)
        self._stream = stream
        self.status = f"{'serving' if self.mode == 'serve' else 'connected'}: {where}"

    def _drop_stream(self, why: str) -> None:
        stream, self._stream = self._stream, None
        self.status = f"lost: {why}; live data dropped, retrying"
        if stream is not None:
            try:
                stream.disconnect()
            except Exception:  # noqa: BLE001 - a dead viewer must never take the recorder down
                pass

    def run(self) -> None:
        demote_current_thread()
        try:
            while not self._halt.is_set():
                self._wake.wait(1.0)
                self._wake.clear()
                if self._stream is None and time.monotonic() >= self._next_try:
                    try:
                        self._open()
                    except Exception as e:  # noqa: BLE001
                        self.status = f"failed: {e}; retrying"
                    if self._stream is None:
                        self._next_try = time.monotonic() + _VIEWER_RETRY_S
                if self._stream is None:
                    self._queue.clear()
                    continue
                sent = False
                while self._queue:
                    for ent, idx, cols in self._queue.popleft():
                        self._stream.send_columns(ent, indexes=[idx], columns=cols)
                        time.sleep(_YIELD_S)  # let the control loop have the GIL
                    sent = True
                if sent:
                    try:
                        self._stream.flush(timeout_sec=_VIEWER_FLUSH_TIMEOUT_S)
                    except Exception as e:  # noqa: BLE001 - severed or stalled: drop it
                        self._drop_stream(str(e).splitlines()[0] if str(e) else type(e).__name__)
                        self._next_try = time.monotonic() + _VIEWER_RETRY_S
        finally:
            stream, self._stream = self._stream, None
            if stream is not None:
                try:
                    stream.flush(timeout_sec=1.0)
                except Exception:  # noqa: BLE001
                    pass
                try:
                    stream.disconnect()
                except Exception:  # noqa: BLE001
                    pass
            self.status = "closed"
