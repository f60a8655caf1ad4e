"""The calibrator's service decisions without ROS (nodes/calibrator carries out their actions).

Which run is active (a calibration, a validation or a noise qualification: one at a time),
what each service refuses and why, the model in use (model_in_use.py), the one factory of
every run mode (`new_run`) and the actions a start, a plan, a target or a stream message asks
of the node. The node keeps the ROS side: the graph, bags, topics, QoS and frames of messages.
"""
import time
from dataclasses import dataclass, field

import numpy as np

from .. import files
from ..errors import BridgeError, InvalidInputError, OrthocalError
from ..estimate.validation import held_out_poses
from ..noise import configurations
from . import intake, model_in_use
from .actions import OK, WARN, Log, Record, RecordPlan, Status, Then
from .adaptive import AdaptiveCalibrationRun
from .loss import Gap
from .monitor import MonitorRun, WatchRun, calibration_covariance
from .planned import CalibrationRun
from .qualification import QualificationRun, qualification_poses
from .readings import Prebuffer, feed
from .settings import (ALL_CHAINS, QUALIFY_FIXED, RUN_FIXED, VALIDATE_MIN_DISTANCE, check_params,
                       frame_refusal, resolve_paths, run_mode_refusal, settings_from, unique_name)
from .sources import refusal
from .validation_run import ValidationRun

RUN_KINDS = ("planned", "adaptive", "monitor", "watch", "validation", "qualification")


def _active(r):
    return r is not None and r.active


@dataclass(frozen=True)
class NodeView:
    """What a service needs from the node that asks: the sources' conflicts now
    (sources.suite_conflicts, asked only when a start needs them), topic names, the clock,
    and the run bag's opening."""
    conflicts: object = field(default=lambda: [], repr=False)      # () -> reasons
    plan_topic: str = "planned_poses"
    status_topic: str = "calibration_status"
    # () -> {stream: topic name} the run names in its reasons (the node matches QoS first)
    streams: object = field(default=lambda: None, repr=False)
    # (bag path, run name) -> [(topic, raw, t_ns)] latched messages the bag records first;
    # raises OSError, OrthocalError or ValueError when the bag cannot be opened
    open_bag: object = field(default=lambda path, name: [], repr=False)
    clock: object = field(default=lambda: (time.monotonic(), time.time_ns()), repr=False)
    default_name: str = "run"


@dataclass
class Answer:
    """A service's answer once `actions` (of `run`) are carried out: (ok, message), or what
    `late()` says then (a start: whether its run survived its bag's first writes)."""
    ok: bool
    message: str
    run: object = None
    actions: list = field(default_factory=list)
    late: object = field(default=None, repr=False)

    def outcome(self):
        return self.late() if self.late is not None else (self.ok, self.message)


class CalibratorServices:
    """The plan, the runs and the model in use; each service returns an Answer."""

    def __init__(self, p):
        self.plan = None                     # (N, 3) base
        self.plan_raw = None                 # (raw, t_ns) of the plan's message
        self.run = self.val = self.qual = None    # the current (or last) of each kind
        self.load_model(p)
        self.prebuffer = Prebuffer()         # follow mode: recent streams before a run
        self.last_stamp = {}                 # stream -> header stamp of its latest message
        self.suite_reasons = []              # why a second suite or calibrator is suspected
        self.warned = None                   # "idle": the idle status says so; "run": a run's
        #                                      final status does (then it stays latched)

    # -- the model in use --------------------------------------------------------------
    def load_model(self, p, mu=None, why=None):
        """The model in use from the parameters (model_in_use.load: the file checked whole),
        or `mu` with `why` it is not model_file's (starts are refused meanwhile)."""
        self.mu, self.model_why = mu or model_in_use.load(p), why
        self.a_priori, self.model, self.model_label, self.model_path = (
            self.mu.a_priori, self.mu.model, self.mu.label, self.mu.path)

    def camera_frame(self, params=None):
        """(camera_centre (3,), R_bc (3, 3)) of the base -> camera transform /tf_static carries:
        where the actuators of the model in use (or of `params`, an identification) put the
        base frame (Mechanism.base_frame)."""
        model = self.model if params is None else self.model.with_params(params)
        return model.base_frame(self.a_priori)

    def q_cmd_of(self, P):
        """The joints the model in use commands for P (base): its inverse model."""
        return self.model.inverse(self.model.base_to_camera(np.asarray(P, float)))

    def apply(self, p, names):
        """Parameters that act at once: the running timeouts and settle test, the model (a
        file that no longer loads keeps the previous one: [Log] why, and starts are refused)."""
        for r in (self.run, self.val):
            if r is not None:
                r.move_timeout, r.topic_timeout = p["move_timeout"], p["topic_timeout"]
        if self.qual is not None:
            q = self.qual
            q.move_timeout, q.settle_time, q.settle_tolerance = (
                p["move_timeout"], p["settle_time"], p["settle_tolerance"])
        if set(names) & {"model_file", "configuration"}:
            self.load_model(p, *model_in_use.reload(self.mu, p))
            return [Log("error", self.model_why)] if self.model_why else []
        return []

    # -- which run -----------------------------------------------------------------------
    def active(self):
        """The run the streams go to, or None."""
        for r in (self.qual, self.val, self.run):
            if _active(r):
                return r
        return None

    def busy(self):
        """Why no other run may start now, or None."""
        if _active(self.qual):
            return (f"a noise qualification is in progress (pose {self.qual.k + 1}/"
                    f"{len(self.qual.poses)}); wait for it to end or call cancel")
        for r, kind in ((self.val, "validation"), (self.run, "run")):
            if _active(r):
                return (f"{kind} {r.name} is in progress (pose {r.k + 1}/{r.n_planned}, "
                        f"{len(r.store)} samples); wait for it to end or call cancel")
        return None

    def parameter_refusal(self, new, merged):
        """None, or why the parameter change `new` (merged: every value after it) is refused."""
        if _active(self.qual) and set(new) & QUALIFY_FIXED:
            return "a noise qualification is in progress; change its settings after it ends"
        if (_active(self.run) or _active(self.val)) and set(new) & RUN_FIXED:
            return "a run is in progress; change the run settings after it ends"
        return check_params(merged, new)

    # -- a second suite in the domain -----------------------------------------------------
    def start_refusal(self, reasons):
        """The answer of calibrate / validate / qualify_noise while sources are mixed, or None."""
        self.suite_reasons = list(reasons)
        return refusal(reasons) if reasons else None

    def sources_changed(self, reasons):
        """The sources were checked (sources.suite_conflicts gave `reasons`): (run, actions).

        An active run, validation or qualification ends with ERROR and the reasons (its bag
        keeps every message, the second source's too; that final status stays latched); when
        idle, the status says a second suite is present (WARN), and idle again (OK) once it
        is gone."""
        self.suite_reasons = list(reasons)
        r = self.active()
        if reasons and r is not None:
            self.warned = "run"              # its final status says it; it stays latched
            return r, r.fail("stopped: " + "; ".join(reasons))
        if r is not None or bool(reasons) == bool(self.warned):
            return None, []
        if reasons:
            self.warned = "idle"
            return None, [Status(WARN, "idle: " + "; ".join(reasons),
                                 {"state": "idle", "reason": "; ".join(reasons)})]
        was, self.warned = self.warned, None
        return None, [Status(OK, "idle", {"state": "idle", "reason": ""})] if was == "idle" else []

    # -- the runs --------------------------------------------------------------------------
    def run_info(self, p):
        """What the run's status records besides the settings (offline reads it back)."""
        return {"base_frame": p["base_frame"], "camera_frame": p["camera_frame"],
                "joint_names": ",".join(p["joint_names"]), "model_file": self.model_label,
                "model_params": ",".join(repr(float(v)) for v in np.ravel(self.model.params))}

    def new_run(self, p, kind, name="", bag="", now=0.0, topics=None, poses=None):
        """The run of `kind` (RUN_KINDS) with parameters p, now the current one of its kind:
        every run's settings, paths (resolved inside the data root) and model in use come from
        here. `poses`: a validation's held-out poses. Raises OrthocalError (an unusable model
        in use, a path outside the data root) or OSError."""
        paths = resolve_paths(p, model=False)          # the model in use is loaded
        model_in_use.unchanged(self.mu, p["mechanism"], self.model_why)    # and still its file
        if kind == "qualification":
            self.qual = QualificationRun(
                qualification_poses(p["configuration"], p["qualify_count"], p["mechanism"]),
                p["qualify_samples"], paths["noise_model_file"], p["configuration"],
                p["settle_time"], p["settle_tolerance"], p["move_timeout"],
                q_cmd_of=self.q_cmd_of)
            return self.qual
        settings = settings_from(p)
        kw = dict(move_timeout=p["move_timeout"], topic_timeout=p["topic_timeout"], bag=bag,
                  result_path=paths["output_dir"] / f"{name}.yaml", topics=topics,
                  q_cmd_of=self.q_cmd_of, info=self.run_info(p))
        if kind == "validation":
            self.val = ValidationRun(name, settings, poses, now, self.model, self.model_label,
                                     **kw)
            return self.val
        if kind == "planned":
            r = CalibrationRun(name, settings, self.plan, now, follow=p["follow_targets"], **kw)
        elif kind == "adaptive":
            r = AdaptiveCalibrationRun(name, settings, now, p["target_accuracy"],
                                       p["max_poses"], **kw)
        else:
            C = calibration_covariance(self.mu.result, self.model)
            args = (name, settings, now, self.model, self.model_label, C, p["monitor_window"],
                    p["monitor_alpha"])
            r = (WatchRun(*args, p["watch_move_threshold"], p["monitor_poses"], **kw)
                 if kind == "watch" else MonitorRun(*args, p["monitor_poses"],
                                                    p["monitor_seed"], **kw))
        self.run = r
        return r

    def calibrate_refusal(self, follow, plan_topic, p=None, reasons=()):
        why = self.busy() or (p is not None and run_mode_refusal(p, self.model_label))
        if why:
            return f"refused: {why}"
        if reasons:
            return self.start_refusal(reasons)
        planned = p is None or p["run_mode"] == "planned"
        if (self.plan is None or len(self.plan) == 0) and not follow and planned:
            return f"refused: no planned poses received on {plan_topic}; call plan_poses first"
        return None

    def validate_poses(self, p):
        """validate_count held-out poses of the configuration's reachable candidates, drawn
        with validate_seed, none within VALIDATE_MIN_DISTANCE of a planned pose."""
        cfg, _ = configurations.context(p["configuration"], ALL_CHAINS, p["mechanism"])
        cand = cfg.candidates_base[configurations.reachable_candidates(cfg)]
        plan = () if self.plan is None else self.plan
        return held_out_poses(cand, p["validate_count"], p["validate_seed"], plan,
                              VALIDATE_MIN_DISTANCE)

    def prepare(self, p, validation, default_name):
        """(name, bag path, poses) of the next run or validation (raises OrthocalError,
        OSError); the folders exist afterwards (inside the data root: checked again now, a
        symlink may have changed since the parameter was set)."""
        poses = self.validate_poses(p) if validation else None
        paths = resolve_paths(p, model=False)
        name = unique_name(paths, p["run_name"] or default_name,
                           "_validation" if validation else "")
        bag_path = paths["bag_dir"] / name
        bag_path.parent.mkdir(parents=True, exist_ok=True)
        paths["output_dir"].mkdir(parents=True, exist_ok=True)
        return name, bag_path, poses

    def started(self, r, status_topic):
        """The answer of a service that started run `r`."""
        if r is self.qual:
            return (f"started noise qualification: {len(r.poses)} static poses x {r.samples} "
                    f"board_pose samples, model file {r.path}; progress on {status_topic}")
        kind = "validation" if r is self.val else "run"
        return (f"started {kind} {r.name}: {getattr(r, 'plan_text', f'{r.n_planned} poses')}, "
                f"model in use "
                f"{self.model_label or 'a-priori'}, bag {r.bag}; progress on {status_topic}")

    def _start(self, p, view, validation):
        """Open the bag and begin a calibration run (run_mode's, or following) or a
        validation. The bag first records what the run uses (the calibration's plan as it
        came; a validation's held-out poses stamped now), the latched messages and, in follow
        mode, the prebuffered streams the run is then fed; then the run starts."""
        now, kind = view.clock()[0], "validation" if validation else "run"
        streams, prev = view.streams(), (self.run, self.val)
        try:
            name, bag_path, poses = self.prepare(p, validation, view.default_name)
            mode = ("validation" if validation else
                    "planned" if p["follow_targets"] else p["run_mode"])
            r = self.new_run(p, mode, name, bag_path, now, streams, poses)
            latched = view.open_bag(bag_path, name)
        except (OrthocalError, OSError, ValueError) as err:
            self.run, self.val = prev          # nothing started
            msg = f"refused: cannot start a {kind}: {err}"
            return Answer(False, msg, None, [Log("error", msg)])
        out = ([RecordPlan(r.planned, view.clock()[1])] if validation else
               [Record("planned_poses", *self.plan_raw)]
               if self.plan_raw is not None and r.uses_plan else [])
        out += [Record(*m) for m in latched]
        for topic, stamp, value, (raw, t_ns) in self.prebuffer.drain():   # follow mode
            out += [Record(topic, raw, t_ns),
                    Then(lambda t=topic, s=stamp, v=value: feed(r, t, s, v, now))]
        msg = self.started(r, view.status_topic)
        out.append(Then(lambda: r.start(*view.clock()) + ([Log("info", msg)] if r.active
                                                          else [])))
        return Answer(True, msg, r, out, late=lambda: (True, msg) if r.active else (
            False, f"run {name} failed at its start: {r.reason}"))

    # -- services ------------------------------------------------------------------------
    def calibrate(self, p, view):
        """The `calibrate` service: a refusal, or the start of run_mode's run."""
        why = self.calibrate_refusal(p["follow_targets"], view.plan_topic, p, view.conflicts())
        return Answer(False, why) if why else self._start(p, view, False)

    def validate(self, p, view):
        """The `validate` service: held-out poses measured with the model in use."""
        why = self.busy()
        why = f"refused: {why}" if why else self.start_refusal(view.conflicts())
        return Answer(False, why) if why else self._start(p, view, True)

    def qualify_noise(self, p, view):
        """The `qualify_noise` service: a refusal, or the started qualification."""
        why, reasons = self.busy(), view.conflicts()
        if why or reasons:
            return Answer(False, f"refused: {why}" if why else self.start_refusal(reasons))
        try:
            path = resolve_paths(p, model=False)["noise_model_file"]
            why = files.overwrite_refusal(path, files.NOISE_MODEL_MARKER)
            if why:
                raise InvalidInputError(f"noise_model_file: {why}")
            path.parent.mkdir(parents=True, exist_ok=True)
            qu = self.new_run(p, "qualification")
        except (OrthocalError, OSError) as err:
            return Answer(False, f"refused: {err}")
        msg = self.started(qu, view.status_topic)
        return Answer(True, msg, qu, qu.start(*view.clock()) + [Log("info", msg)])

    def identify(self):
        """The `identify` service: the calibration run's identification."""
        if self.run is None:
            return Answer(False, "refused: no samples yet; call calibrate")
        ok, message, actions = self.run.identify_request()
        return Answer(ok, message, self.run, actions)

    def cancel(self):
        """The `cancel` service: the active run ends cancelled, its samples kept."""
        r = self.active()
        if r is None:
            return Answer(False, "refused: nothing to cancel (no run, validation or "
                                 "qualification in progress)")
        actions = r.cancel()
        what = ("noise qualification" if r is self.qual else
                f"validation {r.name}" if r is self.val else f"run {r.name}")
        n = len(r.measured) if r is self.qual else len(r.store)
        tail = "" if r is self.qual else f"; bag {r.bag}" + (
            "; identify works on them" if r is self.run else "")
        return Answer(True, f"cancelled {what}: {n} samples kept{tail}", r, actions)

    def plan_received(self, p, frame_id, plan, raw, t_ns):
        """A planned_poses message: its frame, its poses (N, 3) base (or the error that stopped
        its decoding) and its raw CDR received at t_ns. The plan in use; a follow-mode run
        that began without one takes it and records it. (run, actions)."""
        why = frame_refusal("planned_poses", frame_id, "base_frame", p)
        if why or isinstance(plan, (OrthocalError, BridgeError)):
            return None, [Log("error", f"ignoring a planned_poses message: {why or plan}",
                              throttle_s=1.0 if why else 0.0)]
        self.plan, self.plan_raw = plan, (raw, t_ns)
        r = self.run
        if not _active(r):
            return None, []
        r.set_plan(plan)
        return r, [Record("planned_poses", raw, t_ns)]

    def stream(self, p, m, gap, now):
        """A joint_states / board_pose message (readings.Message), `gap` messages of its
        writer lost just before it (the active run counts them: loss.Gap). A message intake.py
        refuses (bad values, another frame, stamps) goes to the run's count; the others go to
        the active run, recorded in its bag first (a qualification records nothing), or with
        no run (follow mode) to the prebuffer. (run, actions)."""
        after, self.last_stamp[m.name] = self.last_stamp.get(m.name), m.header_ns
        r = self.active()
        out = ([] if not gap or r is None else
               r.messages_lost(Gap(m.name, gap, after, m.header_ns), now))
        why = intake.refusal(m, p, r)
        if why:
            return r, out + (r.refuse(m.name, why) if r is not None
                             else [Log("error", f"ignoring a {m.name} message: {why.text}", 1.0)])
        if r is None:
            self.prebuffer.add(m.name, m.stamp, m.value, (m.raw, m.t_ns))
            return None, out
        fed = Then(lambda: feed(r, m.name, m.stamp, m.value, now))
        return r, out + ([fed] if r is self.qual else [Record(m.name, m.raw, m.t_ns), fed])

    def target_received(self, p, view, frame_id, stamp_ns, P, raw, t_ns):
        """follow_targets: a target someone else (a bag replay) published starts a run when
        none is active, then goes to it (unless in another frame). (run, actions)."""
        frame_why = frame_refusal("target", frame_id, "base_frame", p)
        r = self.run
        if not _active(r):                    # a replay starts a run
            why = self.start_refusal(view.conflicts())
            if why:
                return None, [Log("error", f"not following the received targets: {why}",
                                  throttle_s=1.0)]
            if self.busy():
                return None, []
            ans = self._start(p, view, False)
            if ans.run is None:
                return None, ans.actions
            r = ans.run
            return r, ans.actions + [Then(lambda: self._target(r, frame_why, stamp_ns, P, raw,
                                                                t_ns, view))]
        return r, self._target(r, frame_why, stamp_ns, P, raw, t_ns, view)

    def _target(self, r, frame_why, stamp_ns, P, raw, t_ns, view):
        if not r.active:
            return []
        if frame_why:
            return [Log("error", f"ignoring a target message: {frame_why}", throttle_s=1.0)]
        return [Record("target", raw, t_ns), Then(lambda: r.target(stamp_ns, P, view.clock()[0]))]

