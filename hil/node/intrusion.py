"""A second transmitter on one of a node's IDs (pure: verdicts and frames in, findings out).

E2E (alive counter + CRC) protects against random faults, not against a malicious node: the CRC polynomial is
public, so a rogue node can send a valid frame with counter c+1 right after each genuine frame c. The
receiver accepts the rogue frame (OK) and rejects the genuine one that follows (REPEATED). This monitor sees
the signatures that one transmitter per ID cannot produce:

- **two sequences on one ID**: accepted (OK) frames alternating with conflicting ones, twice within a few
  cycles. A conflicting frame is REPEATED (the counter of the last accepted frame) with a different payload,
  or 1..MaxDeltaCounter counts *behind* the last accepted frame. One faulty sender cannot alternate like
  that: a frozen counter gives REPEATED frames only, a delayed window interleaves frames ~10 counts apart;
- **a genuine frame turning REPEATED**, on the first conflict: a REPEATED frame with a different payload
  where its accepted twin came less than half a period after the accepted frame before it, or it came less
  than half a period after its twin. The rogue's frame c+1 falls between the genuine c and c+1 (or the zero
  command of a controller that saw the rogue), so one of the two gaps is under half a period; one sender's
  frozen counter repeats, a whole period later, a frame that came a whole period after its predecessor;
- **own ID from the bus**: a frame with an ID this node transmits arriving from the bus (not an echo of its
  own transmission);
- **a second answer** (the plant, on MCU_CurrentCmd): an enabled command answering the feedback the
  latched command answered, with other currents; one controller answers each feedback once (its cyclic
  repeat carries the same values), so a rogue answering after the genuine command is found on its first
  frame, whatever the timing, and that frame is not acted on.

A finding is reported once per ``hold_s`` window per message (the receiver raises an intrusion event, counts
every conflicting frame and keeps its safe reaction while findings or conflicting frames keep coming and for
``hold_s`` after the last, see :meth:`active`: a receiver that resumed while the intruder still sends would
give it a new detection window each time).

**The detection window is a property of the protocol, counted in cycles of the victim message, not in time**
(:data:`DETECTION_WINDOW_CYCLES`): the alternation rule counts frames of the message, so however late the
receiver runs, stalls or drains a backlog, a second transmitter that keeps pace with the victim (each of its
frames the counter step after a genuine frame) is found at the latest on its third frame, two cycles of the
victim after its first one, and mostly at once (the first-conflict rule, which does look at arrival times).
The spoofed value is acted on at most until then. Each finding names the frame it was found on (counter and
payload, receive stamp), so that a test can place it in the receiver's CAN log.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hil.canbus.e2e import COUNTER_MODULO, MAX_DELTA_COUNTER, E2EState

#: how long after the last finding a receiver stays in its safe reaction (and a new finding is a new event)
HOLD_S = 0.05
#: the protocol's promise: a second transmitter keeping pace with the victim message is found within this many
#: cycles of that message (genuine frames) after its first frame, on the intruder's third frame at the latest
DETECTION_WINDOW_CYCLES = 3
#: an alternation: a conflicting frame followed, within this many frames of the message, by an accepted one
WINDOW_FRAMES = 3
#: an accepted frame less than this many periods after the accepted frame before it is early: a REPEATED
#: frame with other data after it is a second transmitter at once
EARLY_PERIODS = 0.5
#: alternations (conflict, then an accepted frame) that make a second transmitter, within MEMORY_FRAMES
#: frames of the message of each other (frames, not time: a controller in FAULT sends more slowly, a stalled
#: receiver drains a backlog at once, and neither changes the count)
ALTERNATIONS = 2
MEMORY_FRAMES = 25
#: a REPEATED frame this many periods or more after its accepted twin is the counter gone round after lost
#: frames (one sender), not a second sequence (a rogue's twin comes within a period)
WRAP_PERIODS = COUNTER_MODULO // 2
_FOREVER = -(1 << 62)


@dataclass
class _Sequence:
    counter: int | None = None
    data: bytes = b""
    frames: int = 0  # frames of this message judged so far
    conflict_at: int | None = None  # frame number of a conflicting frame waiting for the accepted one after it
    alternations: int = 0
    alternation_at: int = _FOREVER  # frame number of the last alternation
    t_ok: float = float("-inf")  # arrival of the last accepted frame
    early: bool = False  # the last accepted frame came early (EARLY_PERIODS) after the one before it


@dataclass(frozen=True)
class Finding:
    """One new intrusion: when (scenario time), what, and the frame it was found on (or the own-ID frame)."""

    t: float
    text: str
    message: str
    counter: int | None = None
    data: bytes = b""
    rx_stamp: float | None = None  # the frame's receive stamp (``can.Message.timestamp``), as in a CAN log

    def to_dict(self) -> dict[str, object]:
        return {"t": self.t, "text": self.text, "message": self.message, "counter": self.counter,
                "data": self.data.hex(), "rx_stamp": self.rx_stamp}


@dataclass
class IntrusionMonitor:
    """Second-transmitter detection for the messages one node receives, and for its own IDs."""

    periods_s: dict[str, float] = field(default_factory=dict)  # each watched message's cycle time
    hold_s: float = HOLD_S
    frames: dict[str, int] = field(default_factory=dict)  # conflicting frames per message (or own-ID name)
    findings: list[Finding] = field(default_factory=list)  # each new intrusion
    _seq: dict[str, _Sequence] = field(default_factory=dict)
    _t_last_finding: float = float("-inf")

    def on_checked(self, name: str, state: E2EState, counter: int | None, data: bytes,
                   t: float, stamp: float | None = None, rx_stamp: float | None = None) -> str | None:
        """Judge a frame of ``name`` after its E2E verdict ``state`` at node time ``t``; returns the
        finding's text (a new intrusion) or None. Call for every frame of the messages the node receives.
        ``stamp``: the time to report a finding at (scenario time), if not ``t``; ``rx_stamp``: the frame's
        receive stamp, kept with a finding to name the frame."""
        seq = self._seq.setdefault(name, _Sequence())
        seq.frames += 1
        period = self.periods_s.get(name, 0.001)
        frame = (counter, bytes(data), rx_stamp)
        if state is E2EState.OK:
            found = None
            # an alternation: a conflict, then (within WINDOW_FRAMES) a frame that goes on from the one accepted
            # before the conflict: a second sequence interleaved with the first. (Lost frames make a counter
            # jump forward, which mod 16 can look "behind"; the next frame then goes on from the jump, not
            # from the frame before it: no alternation.)
            if seq.conflict_at is not None and seq.frames - seq.conflict_at <= WINDOW_FRAMES and \
                    counter is not None and seq.counter is not None and \
                    1 <= (counter - seq.counter) % COUNTER_MODULO <= MAX_DELTA_COUNTER:
                if seq.frames - seq.alternation_at > MEMORY_FRAMES:
                    seq.alternations = 0
                seq.alternations += 1
                seq.alternation_at = seq.frames
                if seq.alternations >= ALTERNATIONS:
                    found = self._found(name, t, f"accepted frames alternate with conflicting ones "
                                                 f"(counter {counter})", stamp, frame)
            seq.counter, seq.data, seq.conflict_at = counter, bytes(data), None
            seq.early, seq.t_ok = t - seq.t_ok < EARLY_PERIODS * period, t
            return found
        if counter is None or seq.counter is None:
            return None
        behind = (seq.counter - counter) % COUNTER_MODULO
        repeated = state is E2EState.REPEATED and bytes(data) != seq.data
        back = state is E2EState.WRONG_SEQUENCE and 1 <= behind <= MAX_DELTA_COUNTER
        if repeated and t - seq.t_ok >= WRAP_PERIODS * period:
            repeated = False  # 15 (or 31...) frames lost: the counter went round once, one sender
        if not (repeated or back):
            return None
        seq.conflict_at = seq.frames
        if repeated and (seq.early or t - seq.t_ok < EARLY_PERIODS * period):
            seq.early = False
            return self._found(name, t, f"a frame repeats counter {counter} with other data within half a "
                                        "period of another frame", stamp, frame)
        if self.active(t):  # a known intruder: every conflicting frame is counted and prolongs the reaction
            self.frames[name] = self.frames.get(name, 0) + 1
            self._t_last_finding = max(self._t_last_finding, t)
        return None

    def on_own_id(self, name: str, t: float, stamp: float | None = None, data: bytes = b"",
                  rx_stamp: float | None = None) -> str | None:
        """A frame with one of this node's own IDs arrived from the bus (someone else sends it)."""
        return self._found(name, t, "a frame with this node's own ID arrived from the bus", stamp,
                           (None, bytes(data), rx_stamp))

    def on_second_answer(self, name: str, t: float, stamp: float | None = None, counter: int | None = None,
                         data: bytes = b"", rx_stamp: float | None = None) -> str | None:
        """A valid frame of ``name`` answering what its sender had answered already, with other values
        (:meth:`hil.node.plant.PlantNode.on_frame`: one controller answers each feedback once)."""
        return self._found(name, t, "a second answer with other values to one feedback", stamp,
                           (counter, bytes(data), rx_stamp))

    def _found(self, name: str, t: float, why: str, stamp: float | None,
               frame: tuple[int | None, bytes, float | None]) -> str | None:
        self.frames[name] = self.frames.get(name, 0) + 1
        new = t - self._t_last_finding > self.hold_s
        self._t_last_finding = t
        if not new:
            return None
        text = f"intrusion on {name}: {why} (a second transmitter)"
        self.findings.append(Finding(t if stamp is None else stamp, text, name, *frame))
        return text

    def active(self, t: float) -> bool:
        """Whether a finding is recent enough (``hold_s``) to keep the node in its safe reaction."""
        return t - self._t_last_finding <= self.hold_s

    def stats(self) -> dict[str, object]:
        return {"intrusion_frames": dict(self.frames), "intrusions": [f.to_dict() for f in self.findings]}
