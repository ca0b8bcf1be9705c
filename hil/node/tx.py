"""A node's transmit path and frame schedule, pure: values and time in, frames out.

:class:`TxPath` clamps and encodes (alive counter, CRC) every frame a node sends and applies the scenario's
transmit faults (:mod:`hil.node.faults`); a frame a ``delay`` fault holds waits in the path until the node's
time reaches its due time (:meth:`TxPath.release`). :class:`FrameSchedule` says which cyclic messages are
due in a cycle: each message's period is its DBC ``GenMsgCycleTime`` in cycles, plus a phase.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import can

from hil.canbus.codec import Codec
from hil.canbus.e2e import COUNTER_MODULO
from hil.errors import DbcError
from hil.node.faults import TxFaults, flip_payload_bit

#: the longest schedule (cycles, the lcm of the periods) that FrameSchedule.due looks up in a table
_TABLE_MAX = 10_000
#: slack on time comparisons of delayed frames (node times are sums of float cycle lengths)
_TIME_EPS = 1e-9


class TxPath:
    """Encode + faults for the messages ``names`` of one node (each with its own alive counter)."""

    def __init__(self, codec: Codec, names: Iterable[str], faults: TxFaults) -> None:
        self.codec = codec
        self.enc = {n: codec.encoder(n) for n in names}
        self.faults = faults
        self.delayed: list[tuple[float, can.Message]] = []
        self.swallowed = 0  # frames a fault kept off the bus (drop, silence)

    def frame(self, name: str, values: Mapping[str, Any], t: float) -> tuple[can.Message | None, int]:
        """The frame of ``name`` to send now at node time ``t``, and the alive counter it carries.

        None instead of the frame when a fault swallowed it (drop, silence) or holds it (delay: it comes
        out of :meth:`release` later)."""
        enc = self.enc[name]
        counter = enc.next_counter
        act = self.faults.action(name, t, counter) if self.faults else None
        if act is None:  # values saturated into the DBC's ranges (Codec.clamp) as they are encoded
            return enc.encode(values, clamp=True), counter
        if not act.send:
            self.swallowed += 1
            if act.advance_counter:
                enc.next_counter = (counter + 1) % COUNTER_MODULO
            return None, counter
        if act.extra_counter_step:
            enc.next_counter = (enc.next_counter + act.extra_counter_step) % COUNTER_MODULO
            counter = enc.next_counter
        if act.counter is not None:
            counter = act.counter
        msg = enc.encode(values, counter=act.counter, corrupt_crc=act.corrupt_crc, clamp=True)
        if act.corrupt_payload:
            flip_payload_bit(msg.data)
        if act.delay_s > 0:
            self.delayed.append((t + act.delay_s, msg))
            return None, counter
        return msg, counter

    def release(self, t: float) -> list[can.Message]:
        """Delayed frames whose time has come at node time ``t`` (in the order they were held)."""
        if not self.delayed:
            return []
        due = [m for when, m in self.delayed if when <= t + _TIME_EPS]
        if due:
            self.delayed = [(w, m) for w, m in self.delayed if w > t + _TIME_EPS]
        return due


@dataclass(frozen=True)
class Slot:
    name: str
    period: int  # cycles
    phase: int  # cycles, 0 <= phase < period


class FrameSchedule:
    """Which cyclic messages are due in cycle ``k``: ``k % period == phase``, in the order given.

    :param phases: message name -> phase in cycles (dict order = send order within a cycle).
    :param cycle_s: the node's cycle; every message's ``GenMsgCycleTime`` must be a whole number of cycles.
    """

    def __init__(self, codec: Codec, phases: Mapping[str, int], cycle_s: float) -> None:
        slots = []
        for name, phase in phases.items():
            ratio = codec.cycle_time_s(name) / cycle_s
            period = round(ratio)
            if period < 1 or abs(ratio - period) > 1e-6:
                raise DbcError(f"{codec.display}: {name}'s GenMsgCycleTime is not a whole number of "
                               f"{cycle_s * 1e3:g} ms cycles")
            if not 0 <= phase < period:
                raise DbcError(f"{name}: phase {phase} outside its period of {period} cycles")
            slots.append(Slot(name, period, phase))
        self.slots = tuple(slots)
        lcm = math.lcm(*(s.period for s in slots)) if slots else 0
        self._table = tuple(tuple(s.name for s in slots if k % s.period == s.phase)
                            for k in range(lcm if lcm <= _TABLE_MAX else 0))

    def period(self, name: str) -> int:
        return next(s.period for s in self.slots if s.name == name)

    def due(self, k: int) -> tuple[str, ...]:
        """The messages due in cycle ``k`` (looked up: the schedule repeats every ``lcm`` of the periods)."""
        if self._table:
            return self._table[k % len(self._table)]
        return tuple(s.name for s in self.slots if k % s.period == s.phase)


class WindowMax:
    """Per-column maxima since the last :meth:`take` (the timing frames report a window's worst case)."""

    def __init__(self, width: int) -> None:
        self.peaks = [0.0] * width

    def note(self, *values: float) -> None:
        self.peaks = [max(p, v) for p, v in zip(self.peaks, values)]

    def take(self) -> list[float]:
        out, self.peaks = self.peaks, [0.0] * len(self.peaks)
        return out


class EventList:
    """A node's events (scenario time, text), in order; a driver takes the new ones to say and record."""

    def __init__(self) -> None:
        self.items: list[tuple[float, str]] = []
        self._taken = 0

    def add(self, t: float, text: str) -> None:
        self.items.append((t, text))

    def take(self) -> list[tuple[float, str]]:
        new = self.items[self._taken:]
        self._taken = len(self.items)
        return new

    def to_list(self) -> list[dict[str, float | str]]:
        return [{"t": t, "text": x} for t, x in self.items]
