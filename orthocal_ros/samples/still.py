"""Still-period samples: calibration samples taken while something else moves the robot.

A watching session (the calibrator's run_mode watch) publishes no target: whoever drives the
robot (a production program) moves it, and a sample is taken whenever it stands still and the
camera sees the board. The rule is a pure function of the joint_states and board_pose stamps,
as a calibration sample is (store.py), so `orthocal identify --bag` rebuilds the live samples
from the bag with `still_samples`:

  * still period: a run of joint readings all within settle_tolerance (every joint) of its
    first reading, its anchor: settle.settle_stamp's rule with the anchor in place of the
    commanded joints. A reading outside ends the period and anchors the next one.
  * settled at t_s: the first reading of a still period at least settle_time after its anchor.
  * sample: store.window_sample at t_s (the first samples_per_pose board poses after t_s,
    the joints interpolated at their stamps, averaged: exactly a calibration sample), kept
    only if every reading up to the first one at or after the window's last board stamp is
    still in the period; else no sample (counted in `moved_in_window`) and the next still
    period may give one.
  * at most one sample per still period: after a sample, the next one comes only from a
    still period anchored after the joints moved more than move_threshold (any joint) from
    the sample's mean joints.
  * clock cut at t_c (a writer's clock jumped: calibrator/refusals.py): the first reading
    after t_c ends the still period and any pending window (counted in `cut_in_window`), as
    a planned run's sample in progress ends, so no window mixes two clocks; the cuts are on
    the status (`watch.clock_cuts`) for `still_samples` to apply offline.
A sample's index counts the samples; its t_target is its still period's anchor stamp and its
target_base the board position it saw, in base coordinates through the configuration's
a-priori camera frame (there was no target). Each topic is assumed to arrive in stamp order
(one publisher each, as sources.py checks).
"""
import numpy as np

from ..noise import configurations
from ..errors import InvalidInputError
from .store import window_sample
from .streams import NS


class StillSampler:
    """The still-period rule over growing joints / boards Streams: `update` looks only at the
    readings new since its last call and decides only what later messages cannot change, so
    live calls at any moments give the samples one call on the whole recording gives."""

    def __init__(self, settings, move_threshold):
        if not (np.isfinite(move_threshold) and move_threshold > 0):
            raise InvalidInputError(f"move_threshold must be a positive length in m, not "
                                    f"{move_threshold!r}")
        self.settings = settings
        self.settle_ns = int(round(settings.settle_time * NS))
        self.tolerance = float(settings.settle_tolerance)
        self.move_threshold = float(move_threshold)
        cfg, _ = configurations.context(settings.configuration, settings.chains, settings.mechanism)
        self._to_base = cfg.model.camera_to_base
        self.samples = []
        self.moved_in_window = 0         # still periods that ended inside their board window
        # indices count every reading the joints Stream had, those it forgot too (dropped)
        self._i = 0                      # the next joint reading to look at
        self._anchor = None              # index of the current still period's first reading
        self._anchor_t = self._anchor_q = None    # its stamp and joints (kept: it may go)
        self._armed_from = 0             # periods anchored at or after it may give a sample
        self._settled = None             # t_s of the sample whose window is pending
        self.cuts = []                   # clock cuts [ns], in order (module doc)
        self.cut_in_window = 0           # pending windows a clock cut ended
        self._next_cut = 0               # index in cuts of the first not yet applied

    @property
    def pending(self):
        """Whether a settled still period waits for its board window."""
        return self._settled is not None

    def update(self, joints, boards):
        """The samples the streams decide now (a list, in order; also appended to .samples)."""
        jt, jq, bt = joints.t, joints.v, boards.t
        off = getattr(joints, "dropped", 0)
        n_board = self.settings.samples_per_pose
        new = []
        while self._i - off < len(jt):
            i = self._i
            t, q = int(jt[i - off]), jq[i - off]
            self._apply_cuts(t)
            still = (self._anchor is not None
                     and np.max(np.abs(q - self._anchor_q)) <= self.tolerance)
            if self._settled is not None and still:
                got = int(np.searchsorted(bt, t, side="right")
                          - np.searchsorted(bt, self._settled, side="right"))
                if got >= n_board:       # reading i is the first at or after the window's end
                    new.append(self._take(joints, boards))
                elif len(bt) == 0 or bt[-1] < t:
                    break                # the camera has not said yet what came before t
                self._i += 1
                continue
            if self._settled is not None:                   # moved before the window ended
                self.moved_in_window += 1
                self._settled = None
            if self._armed_from is None and np.max(np.abs(q - self.samples[-1].q)) > \
                    self.move_threshold:
                self._armed_from = i
            if not still:
                self._anchor, self._anchor_t, self._anchor_q = i, t, q.copy()
            if (self._armed_from is not None and self._anchor >= self._armed_from
                    and t - self._anchor_t >= self.settle_ns):
                self._settled = t
            self._i += 1
        return new

    def cut(self, t_ns):
        """End the still period and any pending window at the first reading after t_ns."""
        t_ns = int(t_ns)
        if self.cuts and t_ns < self.cuts[-1]:
            raise InvalidInputError(f"clock cut at {t_ns} ns before the previous one")
        self.cuts.append(t_ns)

    def _apply_cuts(self, t):
        hit = False
        while self._next_cut < len(self.cuts) and t > self.cuts[self._next_cut]:
            self._next_cut, hit = self._next_cut + 1, True
        if hit:
            if self._settled is not None:
                self.cut_in_window += 1
            self._settled = self._anchor = None

    def keep_from(self, joints):
        """The stamp before which no reading of either stream can serve a later sample (the
        pending window's settle stamp, else the last joint reading looked at), or None."""
        if self._settled is not None:
            return self._settled
        seen = self._i - joints.dropped
        return int(joints.t[seen - 1]) if seen >= 1 else None

    def _take(self, joints, boards):
        s = window_sample(len(self.samples), self._anchor_t, np.zeros(3), self._settled, joints,
                          boards, self.settings)
        s.target_base = np.asarray(self._to_base(s.X_cam), float).reshape(3)
        self.samples.append(s)
        self._settled, self._armed_from = None, None
        return s


def still_samples(joints, boards, settings, move_threshold, cuts=()):
    """Offline: every sample the recorded streams decide (the live rule, on the whole bag,
    with the live session's clock cuts)."""
    sampler = StillSampler(settings, move_threshold)
    for t in cuts:
        sampler.cut(t)
    return sampler.update(joints, boards)
