"""Lock-step's own handshake, outside the protocol: the plant's "cycle k is out" and the controller's
"cycle k is done".

In lock-step the plant advances cycle k only once the controller has handled everything the plant sent in
cycle k, whatever a fault did to those frames (dropped, delayed, corrupted: the handshake does not depend
on them). After its frames of cycle k the plant sends a step frame (ID :data:`STEP_ID`, payload k); the
controller handles the frames before it at node time ``k * cycle``, runs its tick for that time, sends what
the tick gives, then a done frame (ID :data:`DONE_ID`, payload k). The plant handles every frame before
the done frame at the same node time. Both IDs are outside the DBC and never reach a node, a CAN log or the
bus-load count: the handshake belongs to the transport, like a simulator's clock. k = :data:`HELLO` asks
"is a lock-step controller there?" before the scenario starts.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import can

from hil.errors import PeerLostError

STEP_ID = 0x7F0
DONE_ID = 0x7F1
HELLO = 0xFFFFFFFF


def handshake_frame(frame_id: int, k: int) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=k.to_bytes(4, "little"), is_extended_id=False,
                       is_fd=False, check=False)


def handshake_cycle(msg: can.Message, frame_id: int) -> int | None:
    """The cycle a handshake frame of ``frame_id`` names, or None if ``msg`` is not one."""
    if msg.arbitration_id != frame_id or msg.is_extended_id or len(msg.data) != 4:
        return None
    return int.from_bytes(bytes(msg.data), "little")


def await_done(bus: can.BusABC, k: int, handle: Callable[[can.Message], None], timeout_s: float) -> None:
    """The plant's side: hand every frame to ``handle`` until the controller's done frame for cycle k."""
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        msg = bus.recv(remaining)
        if msg is None or msg.arbitration_id == STEP_ID:
            continue
        if msg.arbitration_id != DONE_ID:
            handle(msg)
        elif handshake_cycle(msg, DONE_ID) == k:
            return
    raise PeerLostError(f"lock-step: cycle {k} not done by the controller within {timeout_s:g} s "
                        "(controller gone?)")


def is_handshake(msg: can.Message) -> bool:
    return msg.arbitration_id in (STEP_ID, DONE_ID) and not msg.is_extended_id
