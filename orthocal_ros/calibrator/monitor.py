"""The drift-monitoring run modes without ROS: monitor (commanded poses) and watch (passive).

run_mode monitor: MonitorRun, with a calibrated model in use (`model_file`), visit seeded
random workspace poses and test every sample against the model (drift.DriftMonitor, a windowed
chi-square); a drift raises WARN with the suspected parameters and the recommendation to
recalibrate. run_mode watch: WatchRun, the same test, passively: no target, no joint command;
whenever the robot (driven by something else, e.g. a production program) stands still and the
camera sees the board, one sample (still.py: the still-period rule, at most one per still
period) goes to the same DriftMonitor. Both are CalibrationRuns (their bags hold no
planned_poses), with adaptive.py's inputs.
"""
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InvalidInputError, OrthocalError
from ..estimate import drift, online
from ..noise import configurations
from ..noise.measurement import averaged
from ..records import results
from ..samples import still
from .actions import WARN, Log, Target, WriteFile
from .adaptive import inputs, workspace_space
from .planned import CalibrationRun
from .settings import ALL_CHAINS

MONITOR_SCHEMA = "orthocal.monitoring/1"


def calibration_covariance(result, model):
    """Covariance (c p, c p) of a calibration result's parameters predicted from its own poses
    and sample averaging under the configuration's noise model (online.parameter_covariance),
    at `model` (the result's)."""
    try:
        X = np.array([s["X_cam"] for s in result["pose_set"]["samples"]], float).reshape(-1, 3)
        n = int(result["settings"]["samples_per_pose"])
        cfg, _ = configurations.context(int(result["configuration"]), ALL_CHAINS,
                                        results.result_mechanism(result))
    except (KeyError, TypeError, ValueError) as err:
        raise InvalidInputError(f"the result lacks its samples or settings ({err!r})") from None
    cam, enc = averaged(cfg.camera_noise, cfg.encoder_noise, n)
    return online.parameter_covariance(model, X, cam, enc)


class MonitorRun(CalibrationRun):
    """`calibrate` with run_mode monitor (module doc): each sample, commanded with the model in
    use, goes to a DriftMonitor whose prior is the model's covariance (calibration_covariance).
    Ends at `poses_limit` visits (0: on cancel) and writes the monitoring report (schema
    orthocal.monitoring/1) to result_path; identifies nothing live (`identify` and
    `orthocal identify --bag` re-identify its samples on request)."""

    uses_plan = False
    identifies = False               # no identified frame on /tf_static: the model in use stays

    def __init__(self, name, settings, now, model, model_label, covariance, window, alpha,
                 poses_limit=0, seed=0, **kw):
        super().__init__(name, settings, None, now, **kw)
        _, cand, W, cam, enc, _ = inputs(settings.configuration, settings.samples_per_pose,
                                         settings.mechanism)
        self.model, self.model_label = model, str(model_label)
        self.monitor = drift.DriftMonitor(model, covariance, cam, enc, window=int(window),
                                          alpha=float(alpha), workspace_cam=W)
        self.candidates, self.limit = cand, int(poses_limit)
        self.rng = np.random.default_rng([int(seed), 11])
        self.drift = None                # the latest window's DriftStatus
        self.first_alarm = None          # samples monitored when the first alarm came
        self.monitored = 0

    @property
    def n_planned(self):
        return self.limit if self.limit else self.k + 2     # no limit: always a next pose

    @property
    def plan_text(self):
        return (f"monitoring, {self.limit or 'until cancel'} poses, windows of "
                f"{self.monitor.window} samples at {self.monitor.alpha:g} false alarms each")

    def _next_pose(self, now, stamp_ns):
        if self.limit and self.k + 1 >= self.limit:
            self.state = "done"
            return self._close("done")
        P = self.candidates[self.rng.integers(len(self.candidates))]
        begun = self._begin_pose(self.k + 1, P, stamp_ns, now)
        q = None if self.q_cmd is None else self.q_cmd.copy()
        return [Target(int(stamp_ns), P.copy(), q)] + begun

    def _on_sample(self):
        s = self.last_sample
        try:
            st = self.monitor.observe(s.X_cam, s.q)
        except OrthocalError as err:
            return [Log("warn", f"pose {s.index} not monitored: {err}")]
        self.monitored += 1
        if st is None:
            return []
        self.drift, out = st, []
        if st.drifting:
            self.level = WARN
            self.reason = st.message
            if self.first_alarm is None:
                self.first_alarm = self.monitored
                out.append(Log("warn", f"run {self.name}: {st.message}"))
        return out + [self.status()]

    def predicted_delay(self, delta_params, quantile=0.99, draws=20, cycle_cam=None):
        """Samples from a drift `delta_params` (c, p) to its alarm, at `quantile`, for windows
        of this run's random poses (drift.predicted_delay on the median per-window power over
        `draws` seeded windows; the current prior, so conservative before it has learned).
        cycle_cam (L, 3): the poses of a repeated cycle instead (a production program's, as a
        watch session sees them), with the weakest window over every phase of the cycle."""
        win = self.monitor.window
        if cycle_cam is None:
            rng = np.random.default_rng(0)
            power = np.median([self.monitor.predicted_power(
                delta_params, self.model.base_to_camera(
                    self.candidates[rng.integers(len(self.candidates), size=win)]))[0]
                for _ in range(draws)])
        else:
            X = np.asarray(cycle_cam, float).reshape(-1, 3)
            power = min(self.monitor.predicted_power(
                delta_params, X[(k + np.arange(win)) % len(X)])[0] for k in range(len(X)))
        return drift.predicted_delay(float(power), win, quantile)

    def recommendation(self):
        if self.drift is None or not self.drift.drifting:
            return ""
        names = ", ".join(n for n, _, _ in self.drift.suspects[:2])
        return (f"recalibrate: the model in use no longer fits (most likely {names}); call "
                "calibrate with run_mode adaptive, then load the result as model_file")

    def status(self):
        st = super().status()
        m = self.monitor
        vals = dict(st.values, kind="monitor", samples_planned=self.limit, **{
            "monitor.window": m.window, "monitor.alpha": m.alpha,
            "monitor.observations": self.monitored, "monitor.windows": len(m.history),
            "monitor.drifting": m.drifting, "monitor.recommendation": self.recommendation()})
        d = self.drift
        if d is not None:
            vals.update({"monitor.alarm": d.alarm, "monitor.statistic": d.statistic,
                         "monitor.threshold": d.threshold, "monitor.dof": d.dof,
                         "monitor.suspects": ",".join(n for n, _, _ in d.suspects),
                         "monitor.suspect_sizes": ",".join(repr(v) for _, v, _ in d.suspects),
                         "monitor.suspect_z": ",".join(repr(z) for _, _, z in d.suspects)})
            if np.isfinite(d.size_m):
                vals["monitor.size_m"] = d.size_m
        if self.first_alarm is not None:
            vals["monitor.first_alarm_observation"] = self.first_alarm
        text = st.text + (f"; {d.message}" if d is not None and not d.drifting else "")
        if self.recommendation():
            text += f"; {self.recommendation()}"
        return type(st)(st.level, text, vals, st.hardware_id)

    def report(self, state):
        """The monitoring report (schema orthocal.monitoring/1, SI)."""
        m = self.monitor
        return {
            "schema": MONITOR_SCHEMA,
            "run": {"name": self.name, "state": state, "reason": self.reason, "bag": self.bag},
            "configuration": int(self.settings.configuration),
            "settings": self.settings.as_dict(),
            "model_in_use": {"file": self.model_label,
                             "parameters": np.asarray(self.model.params).tolist()},
            "test": {"window": m.window, "alpha_per_window": m.alpha,
                     "baseline_windows": m.baseline_windows},
            "drifting": bool(m.drifting), "first_alarm_observation": self.first_alarm,
            "recommendation": self.recommendation(),
            "windows": [{"alarm": bool(w.alarm), "statistic": w.statistic,
                         "threshold": w.threshold, "dof": w.dof, "n_obs": w.n_obs,
                         "suspects": [[n, v, z] for n, v, z in w.suspects],
                         **({"size_m": w.size_m} if np.isfinite(w.size_m) else {})}
                        for w in m.history],
            "samples": self.store.as_list(), "skipped": [int(i) for i in self.skipped],
        }

    def _finish(self):
        self.state = "done"
        return self._close("done")

    def _close(self, state):
        self.active, self.q_cmd = False, None
        self.wrote_result = True
        doc = dict(self.report(state), refused=self.refusals.as_dict())
        return [WriteFile(Path(self.result_path), doc, results.write_result)
                ] + self.finish_actions()


@lru_cache(maxsize=None)
def workspace_tree(configuration, mechanism=configurations.DEFAULT_MECHANISM):
    """(KD-tree of the reachable candidates (base), their grid step [m]): a point farther than
    one grid step from every candidate lies outside the workspace the calibration and the
    monitor's predictions are about."""
    cand, _ = workspace_space(int(configuration), mechanism)
    tree = cKDTree(cand)
    return tree, float(np.median(tree.query(cand, 2)[0][:, 1]))


class WatchRun(MonitorRun):
    """`calibrate` with run_mode watch (module doc): publishes no target and no joint command.
    Every still-period sample of the streams it receives (still.StillSampler) goes to the
    store (what `orthocal identify --bag` rebuilds from the bag), and to the DriftMonitor when
    the model in use can judge it: a sample outside the workspace (farther than one candidate
    grid step from every reachable candidate) or with no inverse in the model in use is not
    monitored, counted by reason on the status. Ends at `samples_limit` samples (0: on
    cancel). A silent board_pose does not end it (the board may be out of view); silent
    joint_states end it with ERROR after topic_timeout."""

    REASONS = {"outside_workspace": "outside the workspace",
               "no_inverse": "no inverse in the model in use"}

    def __init__(self, name, settings, now, model, model_label, covariance, window, alpha,
                 move_threshold, samples_limit=0, **kw):
        super().__init__(name, settings, now, model, model_label, covariance, window, alpha,
                         samples_limit, **kw)
        self.sampler = still.StillSampler(settings, move_threshold)
        self.unmonitored = {r: [] for r in self.REASONS}      # reason -> sample indices
        self._tree, self._step = workspace_tree(settings.configuration, settings.mechanism)

    @property
    def n_planned(self):
        return self.limit

    @property
    def plan_text(self):
        return (f"watching, {self.limit or 'until cancel'} samples at the robot's still "
                f"periods, windows of {self.monitor.window} samples at "
                f"{self.monitor.alpha:g} false alarms each")

    def start(self, now, stamp_ns):
        if not self.active:
            return []
        self.state = "watching"
        self.last_rx = {t: now for t in self.last_rx}
        return [self.status()]

    def tick(self, now, stamp_ns):
        if not self.active:
            return []
        quiet = now - self.last_rx["joint_states"]
        if quiet > self.topic_timeout:
            why = (self.refusals.quiet_reason("joint_states")
                   or "; is the encoder_sim running?")
            return self.fail(f"no {self.topics['joint_states']} message for {quiet:.1f} s "
                             f"(topic_timeout {self.topic_timeout:g} s){why}")
        out = self._collect()
        if self.active and self.limit and len(self.store) >= self.limit:
            out += self._finish()
        return out

    def _collect(self):
        """The actions of the samples the streams decide now (at most `limit` in all)."""
        out = []
        for s in self.sampler.update(self.joints, self.boards):
            if self.limit and len(self.store) >= self.limit:
                break
            self.k = s.index
            self.store.add(s)
            self.last_sample = s
            out += self._on_sample() + [self.status()]
        cut = self.sampler.keep_from(self.joints)    # bounded memory: forget what serves
        if cut is not None:                          # no later sample (still.py)
            self.joints.drop_before(cut)
            self.boards.drop_before(cut)
        return out

    def cut_still_window(self, why):
        """A writer's clock jumped (refusals.refuse_actions): the still period and any pending
        window end at the last joint reading taken (still.py's clock cut), as a planned run's
        sample in progress ends."""
        t = self.joints.last_stamp()
        if t is None or (self.sampler.cuts and t <= self.sampler.cuts[-1]):
            return []
        pending = self.sampler.pending
        self.sampler.cut(t)
        return [Log("warn", f"run {self.name}: {why}: the still period ends there"
                            + (", its pending sample window dropped" if pending else ""))]

    def _unmonitorable(self, X_cam):
        """The REASONS key why a sample at X_cam cannot be tested, or None."""
        d, _ = self._tree.query(self.model.camera_to_base(X_cam))
        if d > self._step:
            return "outside_workspace"
        _, B, A = self.model.jacobians(np.atleast_2d(X_cam))
        return None if np.all(np.isfinite(B)) and np.all(np.isfinite(A)) else "no_inverse"

    def _on_sample(self):
        s = self.last_sample
        why = self._unmonitorable(s.X_cam)
        if why is None:
            return super()._on_sample()
        self.unmonitored[why].append(s.index)
        return [Log("info", f"run {self.name}: sample {s.index} not monitored: "
                            f"{self.REASONS[why]}", throttle_s=1.0)]

    def _close(self, state):
        out = self._collect() if self.active else []        # what the bag holds decides
        return out + super()._close(state)

    def _watch_values(self):
        return {"monitor.watching": True,
                "watch.move_threshold_m": self.sampler.move_threshold,
                "watch.moved_in_window": self.sampler.moved_in_window,
                "watch.clock_cuts": ",".join(map(str, self.sampler.cuts)),
                "watch.cut_in_window": self.sampler.cut_in_window,
                "watch.unmonitored": ",".join(map(str, sorted(
                    i for v in self.unmonitored.values() for i in v))),
                **{f"watch.unmonitored_{r}": len(v) for r, v in self.unmonitored.items()}}

    def status(self):
        st = super().status()
        n = len(self.store)
        text = st.text.replace(f"{n}/{self.limit} samples",
                               f"{n} samples" + (f" of {self.limit}" if self.limit else ""), 1)
        skipped = {r: len(v) for r, v in self.unmonitored.items() if v}
        if skipped:
            text += "; not monitored: " + ", ".join(f"{c} {self.REASONS[r]}"
                                                    for r, c in skipped.items())
        return type(st)(st.level, text, dict(st.values, **self._watch_values()),
                        st.hardware_id)

    def report(self, state):
        rep = super().report(state)
        rep["watch"] = {"move_threshold_m": self.sampler.move_threshold,
                        "moved_in_window": self.sampler.moved_in_window,
                        "clock_cuts": list(self.sampler.cuts),
                        "unmonitored": {r: list(v) for r, v in self.unmonitored.items()}}
        return rep

