"""A calibration run without ROS (planned poses, or received targets followed), returning actions.
Samples stay a pure function of the recorded stamps (samples.store.try_extract), so `orthocal
identify --bag` rebuilds exactly what a live run collected."""
from pathlib import Path

import numpy as np

from ..errors import OrthocalError
from ..estimate.identifiability import identifiability
from ..estimate.result import joint_text, residual_rms_of
from ..noise import configurations
from ..records import results
from ..samples.settle import SettleScan
from ..samples.store import SampleStore, try_extract
from ..samples.streams import BOARD_WIDTH, NS, Stream
from .actions import (CANCELLED, ERROR, OK, WARN, Finish, Log, Status, Target,
                      WriteFile, estimate_of)
from .loss import LossLedger
from .motion import TOPIC
from .readings import STREAM_SOURCES, append_reading
from .refusals import Refusals, refuse_actions
from .run_io import io_error_actions
from .rederive import forget_before, prove_sample, rederive_refusal


class CalibrationRun:
    """One calibration run over planned poses (live) or over received targets (follow).

    Live, pose by pose: publish target k; wait until store.try_extract decides sample k
    (settle test on the joints, then samples_per_pose time-aligned board/joint samples
    averaged); store it; once the samples identify every chain (identifiability: p + 1
    poses, full rank) publish the running estimate. A pose not settled within move_timeout
    is skipped (WARN; the robot refused or cannot reach it). Follow: poses are decided in
    target order from the stamps alone, as offline does (`_follow`). No joint reading or
    board pose for topic_timeout ends the run with ERROR and the reason; the bag keeps what
    was collected."""
    identifies = True       # a done run's identified frame goes on /tf_static (a monitor: no)
    uses_plan = True        # its bag records the planned poses (adaptive, monitor: no)

    def __init__(self, name, settings, planned, now, follow=False, move_timeout=15.0,
                 topic_timeout=3.0, bag="", result_path="", topics=None, q_cmd_of=None,
                 info=None):
        self.name, self.settings, self.follow = name, settings, bool(follow)
        # the model in use's inverse (the joints each pose is commanded and judged settled at)
        self.q_cmd_of = q_cmd_of or (lambda P: configurations.commanded_joints(
            settings.configuration, P, settings.mechanism))
        self.refusals = Refusals()       # refused messages, by topic and reason (intake.py)
        self.info = dict(info or {})     # str values the status carries (frames, joint names)
        self.planned = None if planned is None else np.array(planned, float).reshape(-1, 3)
        self.move_timeout, self.topic_timeout = float(move_timeout), float(topic_timeout)
        self.bag, self.result_path = str(bag), result_path
        self.topics = {t: t for t in STREAM_SOURCES} if topics is None else dict(topics)
        self.store = SampleStore()
        self.joints, self.boards = Stream(3), Stream(BOARD_WIDTH)
        self.k = -1                      # current pose index
        self.targets, self.skipped = [], []      # (t_ns, index, P); skipped pose indices
        self.state, self.level, self.reason = "starting", OK, ""
        self.t_pose = None               # monotonic time the current pose began
        self.q_cmd = None                # joints the current pose waits for; None: none pending
        self.last_rx = {t: now for t in STREAM_SOURCES}
        self.ident, self.last_sample, self.active = None, None, True
        self.pending = []                # follow mode: received targets not begun yet (t_ns, P)
        self.wrote_result = self.result_on_disk = self.bag_lost = False   # written, ours, failed
        self.lost = LossLedger(STREAM_SOURCES)   # messages sent to us and never processed
        self._scan, self._scan_key = None, None   # the pending pose's SettleScan
        self.motion = TOPIC              # the controller's word on the pose (motion.GoalGate)
        self.unproven = []               # rederive.prove_sample: samples offline would not give

    @property
    def n_planned(self):
        return len(self.planned) if self.planned is not None else 0

    # -- inputs ---------------------------------------------------------------------------
    def start(self, now, stamp_ns):
        if not self.active:              # failed before it began (its bag could not be written)
            return []
        self.state = "moving"
        out = [self.status()]
        if not self.follow:
            out += self._next_pose(now, stamp_ns)
        return out

    def set_plan(self, planned):
        """A plan received during a follow-mode run that began without one."""
        if self.active and self.planned is None:
            self.planned = np.asarray(planned, float).reshape(-1, 3).copy()

    def joint_reading(self, stamp_ns, q, now):
        return self._receive("joint_states", self.joints, stamp_ns, q, now)

    def board_pose(self, stamp_ns, X_cam, now, cov=None):
        """A board position and its covariance's (3, 3) position block (None: not given)."""
        return self._receive("board_pose", self.boards, stamp_ns, X_cam, now, cov)

    def target(self, stamp_ns, P, now):
        """follow mode: a target someone else (a bag replay) published."""
        if not self.active:
            return []
        self.pending.append((int(stamp_ns), np.asarray(P, float)))
        return self._follow(now)

    def tick(self, now, stamp_ns):
        if not self.active:
            return []
        for topic in STREAM_SOURCES:
            quiet = now - self.last_rx[topic]
            if quiet > self.topic_timeout:
                decided = len(self.store) + len(self.skipped)
                if self.follow and self.k >= 0 and decided >= self.n_planned:
                    if self.planned is None and self.q_cmd is None and not self.pending:
                        return self._finish()    # a replay of a bag with no plan (adaptive,
                    break                # monitor) has ended; else nothing more to wait for
                why = (self.refusals.quiet_reason(topic)
                       or f"; is the {STREAM_SOURCES[topic]} running?")
                return self.fail(f"no {self.topics[topic]} message for {quiet:.1f} s "
                                 f"(topic_timeout {self.topic_timeout:g} s){why}")
        out = []
        if self.follow:
            out += self._follow(now)
            # wall-clock move_timeout only for the last received pose (no later stamp decides it)
            if self.active and self.q_cmd is not None and not self.pending and self._timed_out(now):
                out += self._skip_timed_out()
            if (self.active and self.q_cmd is None and not self.pending and self.planned is not None
                    and self.k + 1 >= len(self.planned)):
                out += self._finish()
        elif self.q_cmd is not None:     # reached: the goal's result (if any), then settled
            reached, why = self.motion.verdict(self.targets[-1][0])
            got = self._try_sample() if reached else None
            if got is not None:
                out += got + self._next_pose(now, stamp_ns)
            elif why or self._timed_out(now):
                out += ((self._skip(why) if why else self._skip_timed_out())
                        + self._next_pose(now, stamp_ns))
        elif self.k < self.n_planned and self.state == "moving":
            out += self._next_pose(now, stamp_ns)      # the last pose had no inverse model
        return out

    def identify(self):
        """(IdentificationResult, None) once the samples identify every chain, else (None, why)."""
        st = self.settings
        cfg, s = configurations.context(st.configuration, st.chains, st.mechanism)
        why = identifiability(cfg.model, self.store.X_cam, st.chains, s)
        if why is not None:
            return None, why
        try:
            return results.identify_samples(self.store, self.settings), None
        except OrthocalError as err:
            return None, str(err)

    def identify_request(self):
        """The `identify` service: (success, message, actions)."""
        if len(self.store) == 0:
            return False, "refused: no samples yet; call calibrate", []
        ident, why = self.identify()
        if ident is None:
            return False, f"refused: {why}", []
        est = self.estimate(ident, final=not self.active and self.state == "done")
        return True, (f"identified from {ident.n_poses} samples: residual RMS "
                      f"{joint_text(*residual_rms_of(est.values))}, converged "
                      f"{ident.success}"), [est]

    def messages_lost(self, gap, now):
        """Messages of `gap.topic` sent and never processed (loss.Gap): counted on the status
        (WARN, the count in the text); a loss inside a sample's window fails the run at its
        end (see `_loss_refusal`)."""
        if not self.active or not gap.count:
            return []
        say = self.lost.add(gap, now)
        self.level = max(self.level, WARN)
        if not say:
            return []
        return [Log("warn", f"run {self.name}: {self.lost.text()} (sent by the publisher, "
                            "never processed: is this machine overloaded?)", throttle_s=1.0),
                self.status()]

    def _loss_refusal(self):
        """Why the samples cannot be trusted (messages lost inside a sample's span), or None."""
        return self.lost.samples_refusal(self.store.samples, self.settings.settle_time)

    refuse = refuse_actions      # a refused message: counted, ends a clock jump's sample

    def cancel(self):
        """The `cancel` service: end now, state cancelled; the samples stay (identify works on
        them) and the bag is closed with what was collected."""
        if not self.active:
            return []
        self.state, self.level, self.reason = CANCELLED, WARN, "cancelled on request"
        return [Log("warn", f"run {self.name} cancelled")] + self._close(CANCELLED)

    def fail(self, reason):
        """End the run with ERROR and `reason`; the bag keeps what was collected."""
        self.state, self.level, self.reason = "error", ERROR, reason
        return [Log("error", f"run {self.name}: {reason}")] + self._close("error")

    io_error = io_error_actions   # what an OSError while carrying out an action does

    # -- outputs --------------------------------------------------------------------------
    def status(self):
        vals = {"state": self.state, "run": self.name, "bag": self.bag,
                "result": str(self.result_path) if self.wrote_result else "",
                "samples_collected": len(self.store), "samples_planned": self.n_planned,
                "pose_index": self.k, "skipped": ",".join(map(str, self.skipped)),
                "reason": self.reason, **self.lost.values(), **self.refusals.values()}
        vals.update(self.settings.to_strings())
        vals.update(self.info)
        if self.last_sample is not None:
            vals.update(self.last_sample.window_strings())
        text = (f"{self.state}: {len(self.store)}/{self.n_planned} samples"
                + (f", {len(self.skipped)} skipped" if self.skipped else "")
                + (f" ({self.reason})" if self.reason else "")
                + (f"; {self.lost.text()}" if self.lost else "")
                + (f"; {self.refusals.text()}" if self.refusals else ""))
        return Status(self.level, text, vals, self.name)

    def estimate(self, ident, final):
        return estimate_of(self.name, ident, final)

    # -- the poses ------------------------------------------------------------------------
    def _receive(self, topic, stream, stamp_ns, value, now, cov=None):
        if not self.active:
            return []
        bad = append_reading(topic, stream, stamp_ns, value, cov)
        if bad:
            return bad
        self.last_rx[topic] = now
        self.refusals.taken(topic)
        return []

    def _timed_out(self, now):
        return now - self.t_pose > self.move_timeout

    def _skip_timed_out(self):
        return self._skip(f"not settled within move_timeout {self.move_timeout:g} s "
                          "(target refused or unreachable?)")

    def _begin_pose(self, k, P, t_ns, now):
        self.k = k
        self.targets.append((int(t_ns), k, np.asarray(P, float)))
        forget_before(self, t_ns)        # every sample before is decided and proven
        self.t_pose = now
        try:
            self.q_cmd = np.asarray(self.q_cmd_of(P), float)
        except OrthocalError as err:
            self.q_cmd = None
            return self._skip(f"pose {k} has no inverse in the model in use: {err}")
        self.state = "moving"
        return [self.status()]

    def _next_pose(self, now, stamp_ns):
        k = self.k + 1
        if k >= self.n_planned:
            return self._finish()
        P = self.planned[k]
        begun = self._begin_pose(k, P, stamp_ns, now)
        q = None if self.q_cmd is None else self.q_cmd.copy()
        return [Target(int(stamp_ns), P.copy(), q)] + begun

    def _skip(self, why):
        self.skipped.append(self.k)
        self.q_cmd = None
        self.level = WARN
        self.reason = f"pose {self.k} skipped: {why}"
        return [Log("warn", self.reason), self.status()]

    skip_pose = _skip      # public: refusals.refuse_actions ends a pose a clock jump is in

    def _try_sample(self):
        """The actions of a newly decided sample, or None while the pose is pending."""
        t_ns, k, P = self.targets[-1]
        if self._scan is None or self._scan_key != (k, t_ns):
            self._scan_key = (k, t_ns)
            self._scan = SettleScan(t_ns, self.q_cmd, int(round(self.settings.settle_time * NS)),
                                    self.settings.settle_tolerance)
        s = try_extract(k, t_ns, P, self.q_cmd, self.joints, self.boards, self.settings,
                        self._scan)
        if s is None:
            return None
        prove_sample(self, s, t_ns, P)
        self.store.add(s)
        self.last_sample = s
        self.q_cmd = None
        return [self.status()] + self._on_sample()

    def _on_sample(self):
        ident, _ = self.identify()
        if ident is None:
            return []
        self.ident = ident
        return [self.estimate(ident, final=False)]             # online estimate

    def _follow(self, now):
        """follow mode: decide the poses in target order from the stamps alone, as offline does.

        A replayed target is its own topic: under load it overtakes the joint/board backlog
        of the pose before it, so its arrival decides nothing. Pose k is given up only once
        both streams have a message stamped at or after target k+1: the live calibrator
        published target k+1 after deciding pose k from messages stamped before it, so every
        message live used is here by then (each topic arrives in order)."""
        out = []
        while self.active:
            if self.q_cmd is not None:
                got = self._try_sample()
                if got is not None:
                    out += got
                    continue
                if not self.pending:
                    return out
                t_next = self.pending[0][0]
                if all((st.last_stamp() or -1) >= t_next for st in (self.joints, self.boards)):
                    out += self._skip("not settled before the next target's stamp")
                    continue
                return out
            if not self.pending:
                return out
            t_ns, P = self.pending.pop(0)
            out += self._begin_pose(self.k + 1, P, t_ns, now)
        return out

    def _finish(self):
        ident, why = self.identify()
        if ident is None:
            return self.fail(f"identification impossible: {why}")
        lossy = self._loss_refusal() or rederive_refusal(self)
        if lossy:
            return self.fail(lossy)
        self.ident = ident
        self.state = "done"
        return self._close("done")

    def _close(self, state):
        """Write the result (when identifiable), publish the end, close the bag."""
        self.active = False
        self.q_cmd = None
        ident = self.ident if state == "done" else self.identify()[0]
        out = []
        if ident is not None:
            self.ident, self.wrote_result = ident, state in ("done", CANCELLED)
            self.result_on_disk = True
            out += [WriteFile(Path(self.result_path), self.result_doc(state),
                              results.write_result),
                    self.estimate(ident, final=(state == "done"))]
        return out + self.finish_actions()

    def result_doc(self, state):
        """The result document (results.build_result) of the identification, in `state`."""
        if self.ident is None:
            return None
        planned = self.planned if self.planned is not None else [P for _, _, P in self.targets]
        return dict(results.build_result(self.ident, self.store, self.settings, planned,
                                         name=self.name, state=state, reason=self.reason,
                                         bag=self.bag, skipped=self.skipped),
                    refused=self.refusals.as_dict())

    def finish_actions(self):
        done = self.state == "done" and not self.bag_lost
        frame = (self.ident.params if done and self.identifies and self.ident is not None
                 else None)
        return [Finish(self.status(), frame),
                Log("info", f"run {self.name} {self.state}: {len(self.store)} samples, bag "
                            f"{self.bag}" + (f", result {self.result_path}" if done else ""))]
