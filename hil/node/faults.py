"""Fault injection on a node's own transmit path, from a scenario's timed ``faults:`` events. Pure: the
daemons ask :meth:`TxFaults.action` before each frame and carry out the answer.

=================  ===========================================================================================
kind               what the sending node does while the event is active (``message`` limits it to one frame)
=================  ===========================================================================================
drop               loses the frame (``value`` = probability, default 1); its alive counter still advances
delay              holds the frame ``value`` ms, then sends it (the receiver sees it late and out of date)
corrupt-crc        inverts the CRC byte (receiver: ERROR)
corrupt-payload    flips a payload bit after the CRC was computed (receiver: ERROR)
repeat-counter     freezes the alive counter at the last value sent before the fault (receiver: REPEATED)
skip-counter       advances the alive counter by 5 per frame, beyond MaxDeltaCounter 3 (receiver:
                   WRONG_SEQUENCE for every frame of the window)
silence            sends nothing at all (a hung node)
=================  ===========================================================================================

Sensor faults (``speed-offset``, ``speed-noise``, ``speed-stuck``) act inside the plant model
(:class:`hil.node.plant.PlantNode`), and parameter jumps (J, Rs, flux, Vdc sag) are the scenario's ``params``.
Killing and restarting a daemon is ``hil run --kill-ctrl-at``; flooding and fuzzing a live bus is ``hil fault``.
"""

from __future__ import annotations

import random
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

from hil.canbus.e2e import COUNTER_MODULO
from hil.config import BUS_FAULTS, FaultEvent

SKIP_STEP = 5  # > MaxDeltaCounter (3): every frame of a skip-counter window is out of sequence


@dataclass(frozen=True)
class TxAction:
    send: bool = True
    counter: int | None = None
    corrupt_crc: bool = False
    corrupt_payload: bool = False
    delay_s: float = 0.0
    advance_counter: bool = False  # a dropped frame was "sent and lost": the counter moves on
    extra_counter_step: int = 0  # skip-counter: advance the counter this much more before encoding


class TxFaults:
    """The bus faults of one node (``plant`` or ``ctrl``) of a scenario."""

    def __init__(self, events: Sequence[FaultEvent], node: str, seed: int = 0) -> None:
        self.events = tuple(e for e in events if e.node == node and e.kind in BUS_FAULTS)
        self.rng = random.Random(seed)
        self.applied: Counter[str] = Counter()
        self._announced: set[int] = set()
        self._frozen: dict[tuple[int, str], int] = {}  # repeat-counter: the value held per event and message

    def __bool__(self) -> bool:
        return bool(self.events)

    def newly_active(self, t: float) -> list[str]:
        """One line for each event that started at or before ``t`` and was not reported yet (event log)."""
        out = []
        for i, e in enumerate(self.events):
            if i not in self._announced and e.t <= t:
                self._announced.add(i)
                out.append(f"fault {e.kind} on {e.message or 'all frames'} for {e.duration_s * 1e3:g} ms")
        return out

    def action(self, message: str, t: float, next_counter: int) -> TxAction | None:
        """What to do with the next frame of ``message`` at scenario time ``t``; None: send it normally."""
        act: TxAction | None = None
        for i, e in enumerate(self.events):
            if not (e.t <= t < e.t + e.duration_s) or (e.message is not None and e.message != message):
                continue
            kind = e.kind
            self.applied[kind] += 1
            if kind == "silence":
                return TxAction(send=False)
            if kind == "drop":
                if self.rng.random() < (e.value if e.value is not None else 1.0):
                    return TxAction(send=False, advance_counter=True)
                continue
            if kind == "delay":
                act = TxAction(delay_s=(e.value or 0.0) / 1000.0)
            elif kind == "corrupt-crc":
                act = TxAction(corrupt_crc=True)
            elif kind == "corrupt-payload":
                act = TxAction(corrupt_payload=True)
            elif kind == "repeat-counter":
                held = self._frozen.setdefault((i, message), (next_counter - 1) % COUNTER_MODULO)
                act = TxAction(counter=held)
            elif kind == "skip-counter":
                act = TxAction(extra_counter_step=SKIP_STEP - 1)
        return act


def flip_payload_bit(data: bytearray) -> None:
    """Flip the top bit of the last payload byte (byte 0 holds the CRC in our DBC)."""
    data[-1] ^= 0x80
