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
  own transmission).

A finding is reported once per ``hold_s`` window per message (the receiver raises an intrusion event, counts
every conflicting frame and keeps its safe reaction while findings keep coming, see :meth:`active`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hil.canbus.e2e import COUNTER_MODULO, MAX_DELTA_COUNTER, E2EState

#: how long after the last finding a receiver stays in its safe reaction (and a new finding is a new event)
HOLD_S = 0.05
#: a conflicting frame and the accepted frame after it must come within this many of the message's periods
#: (``periods_s``; 1 ms when not given) to count as an alternation
WINDOW_PERIODS = 3
WINDOW_S = WINDOW_PERIODS * 0.001
#: an accepted frame less than this many periods after the accepted frame before it is early: a REPEATED
#: frame with other data after it is a second transmitter at once
EARLY_PERIODS = 0.5
#: alternations (conflict, then an accepted frame) that make a second transmitter, within MEMORY_PERIODS
#: periods of each other (a controller in FAULT sends only every 10 ms: the rogue's pattern is slower then)
ALTERNATIONS = 2
MEMORY_PERIODS = 25


@dataclass
class _Sequence:
    counter: int | None = None
    data: bytes = b""
    t_conflict: float | None = None  # a conflicting frame waiting for the accepted frame after it
    alternations: int = 0
    t_alternation: float = float("-inf")
    t_ok: float = float("-inf")  # arrival of the last accepted frame
    early: bool = False  # the last accepted frame came early (EARLY_PERIODS) after the one before it


@dataclass
class IntrusionMonitor:
    """Second-transmitter detection for the messages one node receives, and for its own IDs."""

    periods_s: dict[str, float] = field(default_factory=dict)  # each watched message's cycle time
    hold_s: float = HOLD_S
    frames: dict[str, int] = field(default_factory=dict)  # conflicting frames per message (or own-ID name)
    findings: list[tuple[float, str]] = field(default_factory=list)  # (time, text) of each new intrusion
    _seq: dict[str, _Sequence] = field(default_factory=dict)
    _t_last_finding: float = float("-inf")

    def on_checked(self, name: str, state: E2EState, counter: int | None, data: bytes,
                   t: float, stamp: float | None = None) -> str | None:
        """Judge a frame of ``name`` after its E2E verdict ``state`` at node time ``t``; returns the
        finding's text (a new intrusion) or None. Call for every frame of the messages the node receives.
        ``stamp``: the time to report a finding at (scenario time), if not ``t``."""
        seq = self._seq.setdefault(name, _Sequence())
        period = self.periods_s.get(name, WINDOW_S / WINDOW_PERIODS)
        window = WINDOW_PERIODS * period
        if state is E2EState.OK:
            found = None
            if seq.t_conflict is not None and t - seq.t_conflict <= window:
                if t - seq.t_alternation > MEMORY_PERIODS * window / WINDOW_PERIODS:
                    seq.alternations = 0
                seq.alternations += 1
                seq.t_alternation = t
                if seq.alternations >= ALTERNATIONS:
                    found = self._found(name, t, f"accepted frames alternate with conflicting ones "
                                                 f"(counter {counter})", stamp)
            seq.counter, seq.data, seq.t_conflict = counter, bytes(data), None
            seq.early, seq.t_ok = t - seq.t_ok < EARLY_PERIODS * period, t
            return found
        if counter is None or seq.counter is None:
            return None
        behind = (seq.counter - counter) % COUNTER_MODULO
        repeated = state is E2EState.REPEATED and bytes(data) != seq.data
        back = state is E2EState.WRONG_SEQUENCE and 1 <= behind <= MAX_DELTA_COUNTER
        if not (repeated or back):
            return None
        seq.t_conflict = t
        if repeated and (seq.early or t - seq.t_ok < EARLY_PERIODS * period):
            seq.early = False
            return self._found(name, t, f"a frame repeats counter {counter} with other data within half a "
                                        "period of another frame", stamp)
        if self.active(t):  # a known intruder: every conflicting frame is counted
            self.frames[name] = self.frames.get(name, 0) + 1
        return None

    def on_own_id(self, name: str, t: float, stamp: float | None = None) -> str | None:
        """A frame with one of this node's own IDs arrived from the bus (someone else sends it)."""
        return self._found(name, t, "a frame with this node's own ID arrived from the bus", stamp)

    def _found(self, name: str, t: float, why: str, stamp: float | None = None) -> str | None:
        self.frames[name] = self.frames.get(name, 0) + 1
        new = t - self._t_last_finding > self.hold_s
        self._t_last_finding = t
        if not new:
            return None
        text = f"intrusion on {name}: {why} (a second transmitter)"
        self.findings.append((t if stamp is None else stamp, text))
        return text

    def active(self, t: float) -> bool:
        """Whether a finding is recent enough (``hold_s``) to keep the node in its safe reaction."""
        return t - self._t_last_finding <= self.hold_s

    def stats(self) -> dict[str, object]:
        return {"intrusion_frames": dict(self.frames),
                "intrusions": [{"t": t, "text": text} for t, text in self.findings]}
