"""The adaptive run mode without ROS, and the planner's `next_pose` query.

run_mode adaptive: AdaptiveCalibrationRun, the fewest poses that identify every chain
(DETMAX, C3, a-priori model), then after every sample the candidate that most lowers the
predicted workspace RMS positioning error (online.AdaptiveRun at the calibrator's own
identification), until online.StoppingRule certifies `target_accuracy` or `max_poses` samples
are taken (then WARN: not reached). It is a CalibrationRun: the same commands, settle test,
sample windows, skips, timeouts, statuses and bag, so `orthocal identify --bag` rebuilds its
samples (its bag holds no planned_poses: the targets are the poses). The noise model is the
configuration's, for the mean of samples_per_pose measurements (measurement.averaged).
`next_pose_query` is the planner's `next_pose` service: the same choice from a result file or
a run bag.
"""
import time
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError, OrthocalError
from ..estimate import online
from ..noise import configurations
from ..noise.measurement import averaged
from ..records import results
from ..records.offline import samples_from_bag
from .actions import WARN, Target
from .planned import CalibrationRun
from .settings import ALL_CHAINS

WORKSPACE_POINTS = 300           # workspace sample the accuracy is predicted over
INITIAL_RESTARTS = 10            # DETMAX restarts of the initial set


# ------------------------------------------------------------------------ shared inputs
@lru_cache(maxsize=None)
def workspace_space(configuration, mechanism=configurations.DEFAULT_MECHANISM):
    """(reachable candidates (M, 3) base, workspace sample (W, 3) camera frame): the poses a
    run may visit and the points its accuracy is predicted over (seeded, a-priori model)."""
    cfg, _ = configurations.context(configuration, ALL_CHAINS, mechanism)
    cand = cfg.candidates_base[configurations.reachable_candidates(cfg)]
    rng = np.random.default_rng([int(configuration), 9])
    W = cand[rng.choice(len(cand), min(WORKSPACE_POINTS, len(cand)), replace=False)]
    return cand, cfg.model.base_to_camera(W)


def inputs(configuration, samples_per_pose, mechanism=configurations.DEFAULT_MECHANISM):
    """(a-priori model, candidates base, workspace camera frame, camera noise, encoder noise,
    scaling) of the online modes: the calibrator and the planner's query share them, so both
    choose the same pose from the same samples."""
    cfg, s = configurations.context(configuration, ALL_CHAINS, mechanism)
    cand, W = workspace_space(int(configuration), str(mechanism))
    cam, enc = averaged(cfg.camera_noise, cfg.encoder_noise, samples_per_pose)
    return cfg.model, cand, W, cam, enc, s


def _accuracy_values(prefix, acc):
    return {} if acc is None else {f"{prefix}.predicted_rms_m": acc.rms,
                                   f"{prefix}.predicted_bound_m": acc.bound,
                                   f"{prefix}.level": acc.level}


# ------------------------------------------------------------------------- adaptive run
class AdaptiveCalibrationRun(CalibrationRun):
    """`calibrate` with run_mode adaptive (module doc). Pose k is candidate `visits[k]`; a pose
    skipped (no inverse, not settled) is never chosen again and the next best is taken."""

    uses_plan = False

    def __init__(self, name, settings, now, target, max_poses, seed=0, **kw):
        super().__init__(name, settings, None, now, **kw)
        model, cand, W, cam, enc, s = inputs(settings.configuration, settings.samples_per_pose,
                                             settings.mechanism)
        self.rule = online.StoppingRule(float(target), int(max_poses))
        self.online = online.AdaptiveRun(model, cand, cam, enc, s, self.rule, W, seed=seed,
                                         initial_restarts=INITIAL_RESTARTS)
        self.queue = [int(i) for i in self.online.initial()]
        self.visits = []                 # candidate index of pose k
        self.stop_reason, self.reached = "", False

    @property
    def n_planned(self):
        return self.rule.max_poses

    @property
    def plan_text(self):
        return (f"adaptive, at most {self.rule.max_poses} poses to a predicted "
                f"{100 * self.rule.level:g} % workspace RMS of {self.rule.target * 1e3:.4g} mm")

    def start(self, now, stamp_ns):
        self.last_rx = {t: now for t in self.last_rx}    # choosing the initial set took time
        return super().start(now, stamp_ns)

    def _choose(self):
        """The initial set first, then the next best at the current estimate; before an
        estimate exists (a skipped initial pose) the candidate farthest from every pose tried."""
        tried = set(self.visits)
        while self.queue:
            m = self.queue.pop(0)
            if m not in tried:
                return m
        if self.online.accuracy is not None:
            try:
                return self.online.next()
            except (OrthocalError, np.linalg.LinAlgError):
                pass
        cand = self.online.candidates
        free = np.setdiff1d(np.arange(len(cand)), list(tried))
        if free.size == 0:
            return None
        d = np.min(np.linalg.norm(cand[free, None] - cand[list(tried)][None], axis=2), axis=1)
        return int(free[np.argmax(d)])

    def _next_pose(self, now, stamp_ns):
        if self.stop_reason:
            return self._finish()
        m = None if len(self.targets) >= 2 * self.rule.max_poses else self._choose()
        if m is None:
            self.stop_reason = "no candidate pose left to try"
            return self._finish()
        self.visits.append(m)
        P = self.online.candidates[m]
        begun = self._begin_pose(self.k + 1, P, stamp_ns, now)
        q = None if self.q_cmd is None else self.q_cmd.copy()
        return [Target(int(stamp_ns), P.copy(), q)] + begun

    def _skip(self, why):
        out = super()._skip(why)
        self.online.fail(self.visits[self.k])
        return out

    def _on_sample(self):
        s = self.last_sample
        self.online.record(self.visits[s.index], s.X_cam, s.q)
        ident, _ = self.identify()
        out, stop, why = [], False, ""
        if ident is not None:
            self.ident = ident
            out.append(self.estimate(ident, final=False))
            try:
                stop, why, acc = self.online.adopt(ident.params)
                self.reached = acc.bound <= self.rule.target
            except (OrthocalError, np.linalg.LinAlgError):
                ident = None
        if ident is None:
            stop, why = self.rule.check(None, len(self.store))
        if stop:
            self.stop_reason = why
        return out + [self.status()]

    def _finish(self):
        acc = self.online.accuracy
        if self.reached:
            self.reason = self.stop_reason
        else:
            self.level = WARN
            self.reason = (f"target accuracy {self.rule.target * 1e3:.4g} mm not reached: "
                           f"{self.stop_reason}" + ("" if acc is None else
                           f"; predicted {100 * acc.level:g} % workspace RMS "
                           f"{acc.bound * 1e3:.4g} mm after {len(self.store)} samples"))
        return super()._finish()

    def status(self):
        st = super().status()
        vals = dict(st.values, kind="adaptive", **{
            "adaptive.target_m": self.rule.target, "adaptive.max_poses": self.rule.max_poses,
            "adaptive.poses_used": len(self.store), "adaptive.poses_tried": len(self.visits),
            "adaptive.reached": self.reached, "adaptive.stop_reason": self.stop_reason})
        acc = self.online.accuracy
        vals.update(_accuracy_values("adaptive", acc))
        nb = self.online.last_choice
        if nb is not None:
            vals["adaptive.choice_cpu_s"] = nb.cpu
        text = st.text
        if acc is not None:
            text += (f"; predicted {100 * acc.level:g} % workspace RMS {acc.bound * 1e3:.4g} mm"
                     f" (target {self.rule.target * 1e3:.4g} mm)")
        return type(st)(st.level, text, vals, st.hardware_id)



# ------------------------------------------------------------------- the planner's query
def samples_of(path):
    """(X_cam (n, 3), q (n, 3), identified params, configuration, samples_per_pose, targets
    base (n, 3), mechanism) of a calibration result YAML or a run bag folder (identified
    offline)."""
    path = Path(path)
    if path.is_dir():
        store, settings, *_ = samples_from_bag(path)
        params = results.identify_samples(store, settings).params
        targets = [s.target_base for s in store.samples]
        return (store.X_cam, store.q, params, settings.configuration,
                settings.samples_per_pose, np.array(targets).reshape(-1, 3), settings.mechanism)
    try:
        res = results.load_result(path)
        smp = res["pose_set"]["samples"]
        X = np.array([s["X_cam"] for s in smp], float).reshape(-1, 3)
        q = np.array([s["q"] for s in smp], float).reshape(-1, 3)
        P = np.array([s["target_base"] for s in smp], float).reshape(-1, 3)
        return (X, q, results.parameters_array(res), int(res["configuration"]),
                int(res["settings"]["samples_per_pose"]), P, results.result_mechanism(res))
    except OSError as err:
        raise InvalidInputError(f"cannot read {path}: {err}") from None
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise InvalidInputError(f"{path} is not a calibration result or run bag ({err!r})"
                                ) from None


def next_pose_query(path, configuration, criterion=online.ACCURACY,
                    mechanism=configurations.DEFAULT_MECHANISM):
    """The next best pose after the samples of `path` (a result YAML or a run bag): a dict with
    the pose (base, m), its candidate index, the predicted accuracy now (Accuracy) and the
    criterion with it, the choice's CPU time. The candidates already measured are excluded.
    The same inputs as an adaptive run (`inputs`), so the same choice."""
    X, q, params, config, n, P, mech = samples_of(path)
    if int(config) != int(configuration):
        raise InvalidInputError(f"{path} is from configuration {config}, the planner's is "
                                f"{configuration}; set the planner's configuration")
    if mech != str(mechanism):
        raise InvalidInputError(f"{path} is of the mechanism {mech!r}, the planner's is "
                                f"{str(mechanism)!r}")
    model, cand, W, cam, enc, s = inputs(config, n, mech)
    if len(X) <= model.n_params:
        raise InvalidInputError(f"{path} has {len(X)} samples; the accuracy needs at least "
                                f"{model.n_params + 1}")
    est = model.with_params(np.asarray(params, float))
    d = np.linalg.norm(cand[:, None] - P[None], axis=2)
    measured = np.flatnonzero(d.min(axis=1) < 1e-9)
    c0 = time.process_time()
    nb = online.next_best(est, cand, X, cam, enc, s, criterion=criterion, exclude=measured,
                          workspace_cam=W)
    if nb.index is None:
        raise InvalidInputError("no candidate pose left: every one is measured or unreachable "
                                "for the estimate")
    C = online.parameter_covariance(est, X, cam, enc)
    return {"pose_base": cand[nb.index].copy(), "index": int(nb.index), "cost": nb.cost,
            "accuracy": online.predicted_accuracy(est, C, W), "n_samples": len(X),
            "cpu_s": time.process_time() - c0, "criterion": criterion}
