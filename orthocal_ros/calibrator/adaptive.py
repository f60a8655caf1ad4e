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
from ..model.plausible import check_plausible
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
# a result of the samples so far: a run cancelled, or whose bag ended early, has samples worth
# going on from; one that ended in error has not (its error may be in them: a second robot's
# joint_states, a lost stream)
SAMPLE_STATES = ("done", "cancelled", "partial")


def samples_of(path, configuration, mechanism=configurations.DEFAULT_MECHANISM):
    """(X_cam (n, 3), q (n, 3), identified model, samples_per_pose, targets base (n, 3)) of a
    calibration result YAML (checked whole: results.check_result with SAMPLE_STATES, finite
    samples) or a run bag folder (identified offline) of `configuration` and `mechanism`, the
    model checked plausible (model.plausible); else InvalidInputError, one line."""
    path, nominal = Path(path), configurations.nominal(mechanism)
    if path.is_dir():
        store, settings, *_ = samples_from_bag(path)
        for field, have, want in (("mechanism", str(settings.mechanism), str(mechanism)),
                                  ("configuration", int(settings.configuration),
                                   int(configuration))):
            if have != want:
                raise InvalidInputError(f"{path} is a run of the {field} {have!r}, the "
                                        f"planner's is {want!r}")
        params = results.identify_samples(store, settings).params
        X, q, n = store.X_cam, store.q, settings.samples_per_pose
        P = np.array([s.target_base for s in store.samples], float).reshape(-1, 3)
    else:
        res = results.read_result(path)
        params = results.check_result(res, mechanism, path, SAMPLE_STATES, configuration)
        X, q, P, n = _result_samples(res, path)
    try:
        return X, q, check_plausible(nominal.with_params(params), nominal), n, P
    except (OrthocalError, ValueError) as err:
        raise InvalidInputError(f"{path}: {' '.join(str(err).split())}") from None


def _result_samples(res, path):
    """(X_cam, q, targets base, samples_per_pose) of a result dict: every sample's three
    vectors of 3 finite numbers, samples_per_pose an integer >= 1."""
    try:
        smp = res["pose_set"]["samples"]
        X, q, P = (np.array([s[k] for s in smp], float).reshape(len(smp), 3)
                   for k in ("X_cam", "q", "target_base"))
        n = res["settings"]["samples_per_pose"]
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise InvalidInputError(f"{path}: pose_set.samples lacks X_cam, q or target_base "
                                f"(3 numbers each) or settings.samples_per_pose ({err!r})"
                                ) from None
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(q)) and np.all(np.isfinite(P))):
        raise InvalidInputError(f"{path}: a sample of pose_set.samples is not finite")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InvalidInputError(f"{path}: settings.samples_per_pose is {n!r}, not an integer "
                                ">= 1")
    return X, q, P, n


def next_pose_query(path, configuration, criterion=online.ACCURACY,
                    mechanism=configurations.DEFAULT_MECHANISM):
    """The next best pose after the samples of `path` (a result YAML or a run bag): a dict with
    the pose (base, m), its candidate index, the predicted accuracy now (Accuracy) and the
    criterion with it, the choice's CPU time. The candidates already measured are excluded.
    The same inputs as an adaptive run (`inputs`), so the same choice."""
    X, q, est, n, P = samples_of(path, configuration, mechanism)
    model, cand, W, cam, enc, s = inputs(configuration, n, mechanism)
    if len(X) <= model.n_params:
        raise InvalidInputError(f"{path} has {len(X)} samples; the accuracy needs at least "
                                f"{model.n_params + 1}")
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
