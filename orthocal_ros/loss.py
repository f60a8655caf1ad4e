"""Messages a publisher sent that the calibrator never processed, from DDS sequence numbers.

Every DDS writer numbers its samples 1, 2, 3, ... (rmw_fastrtps hands the number to rclpy as
MessageInfo `publication_sequence_number`). A subscriber whose history overflows (reliable
KEEP_LAST replaces the oldest unread sample, silently: no QoS event fires), a publisher whose
own history overflows, or a best-effort network drop all leave a gap in the numbers the
subscriber takes. `SequenceGaps` counts those gaps for one topic; `loss_touches` says whether
a gap fell inside a sample's window. Limits: a loss is seen only when a later message from
the same publisher arrives (the last messages before a publisher stops are not counted), and
rclpy does not give the publisher's GID, so with several publishers on a topic their number
sequences are told apart by continuity (each number extends the sequence it follows).
"""
from __future__ import annotations

from dataclasses import dataclass, field

UNSUPPORTED = (None, 0, 2**64 - 1)   # rmw: RMW_MESSAGE_INFO_SEQUENCE_NUMBER_UNSUPPORTED, unset


@dataclass
class SequenceGaps:
    """Lost-message count of one topic from the publication sequence numbers it receives.

    observe(seq, publishers) returns how many messages the gap before `seq` lost (0 when
    `seq` follows on). One sequence is kept per publisher (at most `publishers`, the count
    matched now): a number that continues none starts a new sequence while fewer are known
    (a publisher heard for the first time: what it sent before we matched is not ours to
    count), else extends the nearest one below it (the gap is lost messages) or, if every
    known sequence is ahead of it, replaces the one silent longest (a restarted publisher).
    """
    lost: int = 0
    supported: bool = True
    _last: list = field(default_factory=list)     # per known publisher: [last seq, last use]
    _n: int = 0

    def observe(self, seq, publishers=1) -> int:
        if seq in UNSUPPORTED:
            self.supported = False
            return 0
        seq, self._n = int(seq), self._n + 1
        publishers = max(1, int(publishers))
        for s in self._last:                       # the common case: it follows on
            if s[0] == seq - 1:
                s[0], s[1] = seq, self._n
                return 0
        if len(self._last) > publishers:           # publishers left: forget the silent ones
            self._last.sort(key=lambda s: s[1])
            del self._last[:len(self._last) - publishers]
        below = [s for s in self._last if s[0] < seq]
        if len(self._last) < publishers or not self._last:
            self._last.append([seq, self._n])
            return 0
        if not below:                              # behind every sequence: a restart
            stale = min(self._last, key=lambda s: s[1])
            stale[0], stale[1] = seq, self._n
            return 0
        s = max(below, key=lambda s: s[0])
        gap = seq - s[0] - 1
        s[0], s[1] = seq, self._n
        self.lost += gap
        return gap


@dataclass(frozen=True)
class Gap:
    """`count` messages of `topic` lost between the messages stamped `after_ns` and
    `before_ns` (None: the stamp of the message before the gap is not known)."""
    topic: str
    count: int
    after_ns: int | None
    before_ns: int


def loss_touches(gap, t_from_ns, t_to_ns) -> bool:
    """Whether messages lost in `gap` may be stamped in [t_from_ns, t_to_ns] (a sample's
    span: from its settle test's first reading to its last board pose)."""
    after = -1 if gap.after_ns is None else gap.after_ns
    return after < t_to_ns and gap.before_ns > t_from_ns


def lost_text(counts) -> str:
    """'120 joint_states, 3 board_pose messages lost' of {topic: count} (nonzero only)."""
    parts = [f"{n} {t}" for t, n in counts.items() if n]
    return f"{', '.join(parts)} messages lost" if parts else ""


class LossLedger:
    """What one run lost, per topic: counts for the status, gaps for the sample windows.

    `add` says whether a status should go out now: at the first loss, then at most once per
    `every_s` seconds (losses can be found at every poll; the count is cumulative)."""

    def __init__(self, topics, every_s=1.0):
        self.counts = {t: 0 for t in topics}
        self.gaps = []
        self.every_s = float(every_s)
        self._said = None

    def __bool__(self):
        return any(self.counts.values())

    def add(self, gap, now) -> bool:
        self.counts[gap.topic] = self.counts.get(gap.topic, 0) + int(gap.count)
        self.gaps.append(gap)
        if self._said is None or now - self._said >= self.every_s:
            self._said = now
            return True
        return False

    def values(self):
        return {f"messages_lost.{t}": n for t, n in self.counts.items()}

    def text(self):
        return lost_text(self.counts)

    def in_spans(self, spans):
        """{span key: messages lost that may lie in it} for {key: (t_from_ns, t_to_ns)}."""
        out = {}
        for key, (a, b) in spans.items():
            n = sum(g.count for g in self.gaps if loss_touches(g, a, b))
            if n:
                out[key] = n
        return out
