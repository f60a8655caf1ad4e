"""Messages a publisher sent that the calibrator never processed, from DDS sequence numbers.

Every DDS writer numbers its samples 1, 2, 3, ... (rmw_fastrtps hands the number to rclpy as
MessageInfo `publication_sequence_number`). A subscriber whose history overflows (reliable
KEEP_LAST replaces the oldest unread sample, silently: no QoS event fires), a publisher whose
own history overflows, or a best-effort network drop all leave a gap in the numbers the
subscriber takes. sources.SourceTracker, which tells the writers of a topic apart by those
numbers, counts the gaps; this module says what a run lost: `loss_touches` whether a gap
fell inside a sample's window, `LossLedger` the counts and gaps of one run. Limits: a loss is
seen only when a later message from the same publisher arrives (the last messages before a
publisher stops are not counted), and rclpy does not give the publisher's GID, so with
several publishers on a topic their number sequences are told apart by continuity.
The ledger is bounded (`max_gaps`): past it the closest gaps in time are merged into one
spanning both, so a window that touched a gap still touches it (never a loss hidden), at the
price of a window lying between two merged gaps reading as touched.
"""
from __future__ import annotations

from dataclasses import dataclass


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


def _merged(a, b):
    """One gap covering both `a` and `b` (an unknown start stays unknown: open)."""
    after = None if a.after_ns is None or b.after_ns is None else min(a.after_ns, b.after_ns)
    topic = a.topic if a.topic == b.topic else f"{a.topic}+{b.topic}"
    return Gap(topic, a.count + b.count, after, max(a.before_ns, b.before_ns))


def merge_closest(gaps, n_merges):
    """`gaps` sorted in time with up to `n_merges` disjoint neighbour pairs merged, the pairs
    whose merged span is shortest first: memory stays bounded at O(log n) time per gap added,
    and coarsening goes where the gaps are dense (an overload's burst), not to old gaps."""
    gaps = sorted(gaps, key=lambda g: g.before_ns)
    width = [(gaps[i + 1].before_ns - (-1 if gaps[i].after_ns is None else gaps[i].after_ns), i)
             for i in range(len(gaps) - 1)]
    taken, merged_at = set(), set()
    for _, i in sorted(width):
        if len(merged_at) >= n_merges:
            break
        if i in taken or i + 1 in taken:
            continue
        taken.update((i, i + 1))
        merged_at.add(i)
    out, i = [], 0
    while i < len(gaps):
        if i in merged_at:
            out.append(_merged(gaps[i], gaps[i + 1]))
            i += 2
        else:
            out.append(gaps[i])
            i += 1
    return out


class LossLedger:
    """What one run lost, per topic: counts for the status, gaps for the sample windows.

    `add` says whether a status should go out now: at the first loss, then at most once per
    `every_s` seconds (losses can be found at every poll; the count is cumulative)."""

    def __init__(self, topics, every_s=1.0, max_gaps=4096):
        self.counts = {t: 0 for t in topics}
        self.gaps = []
        self.every_s = float(every_s)
        self.max_gaps = max(2, int(max_gaps))
        self._said = None

    def __bool__(self):
        return any(self.counts.values())

    def add(self, gap, now) -> bool:
        self.counts[gap.topic] = self.counts.get(gap.topic, 0) + int(gap.count)
        self.gaps.append(gap)
        if len(self.gaps) > self.max_gaps:
            self.gaps = merge_closest(self.gaps, self.max_gaps // 2)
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

    def samples_refusal(self, samples, settle_time):
        """Why `samples` cannot be trusted (messages lost inside a sample's span: from the
        first reading of its settle test, `settle_time` [s] before it settled, to its last
        board pose), or None."""
        if not self:
            return None
        settle_ns = int(round(settle_time * 1e9))
        hit = self.in_spans({s.index: (s.t_settle - settle_ns, s.t_last) for s in samples})
        if not hit:
            return None
        return (f"{sum(hit.values())} lost message(s) fall inside the windows of samples "
                f"{', '.join(map(str, sorted(hit)))} ({self.text()}): those samples were "
                "taken from incomplete readings")
