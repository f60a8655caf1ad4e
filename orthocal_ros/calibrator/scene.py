"""What the live markers show, gathered without ROS from the topics that already flow.

The visualizer (nodes/visualizer) feeds a Scene the plan (planned_poses), the targets and every
calibration_status; the Scene keeps the latest calibration-type run and the latest validation:
their samples (each status carries its run's latest sample: samples/store.Sample.window_strings),
skipped poses, state and model in use (the `model_params` a run's status carries). Everything is
in the base frame. A visualizer started mid-run shows that run's samples from then on (a status
carries one sample, and only the latest status is latched).
"""
from dataclasses import dataclass, field

import numpy as np

from ..errors import OrthocalError
from ..noise import configurations
from .settings import ALL_CHAINS

ACTIVE = ("starting", "moving", "watching")      # states in which a target is being visited
VISITED, PENDING, FAILED = "visited", "pending", "failed"
ENDED_BADLY = ("error", "cancelled")


def floats(text):
    """A status value "1.0,2.0,..." as a float array (None when absent or not numbers)."""
    try:
        return np.array([float(v) for v in str(text).split(",")], float) if text else None
    except ValueError:
        return None


@dataclass
class RunView:
    """One run as its statuses told it: {index: (target_base, X_cam, q)} and the rest."""
    name: str
    kind: str = ""                   # "" (planned or following), adaptive, monitor, validation
    state: str = ""
    pose_index: int = -1
    skipped: tuple = ()
    samples: dict = field(default_factory=dict)
    model_params: np.ndarray = None  # flat; None: the status did not say
    values: dict = field(default_factory=dict)   # its latest status values

    def update(self, values):
        self.values = dict(values)
        self.kind, self.state = values.get("kind", ""), values.get("state", "")
        try:
            self.pose_index = int(values.get("pose_index", -1))
        except ValueError:
            pass
        self.skipped = tuple(int(v) for v in values.get("skipped", "").split(",") if v.isdigit())
        params = floats(values.get("model_params") or values.get("validate.model_params"))
        if params is not None:
            self.model_params = params
        for key in values:
            head, _, rest = key.partition(".")
            if head == "sample" and rest.endswith(".X_cam"):
                k = rest[:-len(".X_cam")]
                got = [floats(values.get(f"sample.{k}.{n}")) for n in ("target_base", "X_cam",
                                                                        "q")]
                if k.isdigit() and all(v is not None and len(v) == 3 for v in got):
                    self.samples[int(k)] = tuple(got)

    @property
    def active(self):
        return self.state in ACTIVE


class Scene:
    """The mechanism's candidate workspace, the plan, the current target, and the runs."""

    def __init__(self, mechanism, configuration, workspace_points):
        self.mechanism = str(mechanism)
        self.set_configuration(configuration, workspace_points)
        self.plan = None                 # (N, 3) base
        self.target = None               # (3,) base, the latest target received
        self.run = self.validation = None    # RunView
        self.plan_run = None             # name of the run that visits the current plan
        self.last_run_name = None        # a plan received after it is another run's
        self.predicted = {}              # (run, index) -> the model's prediction (camera)

    def set_configuration(self, configuration, workspace_points):
        """The a-priori model and the reachable candidates, at most `workspace_points` of them
        (every n-th, so the decimated set still spans the workspace)."""
        cfg, _ = configurations.context(int(configuration), ALL_CHAINS, self.mechanism)
        cand = cfg.candidates_base[configurations.reachable_candidates(cfg)]
        step = max(1, int(np.ceil(len(cand) / max(1, int(workspace_points)))))
        self.a_priori, self.workspace = cfg.model, cand[::step]
        self.low, self.high = cand.min(0), cand.max(0)
        self.size = float(np.linalg.norm(self.high - self.low))    # its diagonal [m]

    # -- inputs ---------------------------------------------------------------------------
    def plan_received(self, P):
        """A plan: its states come from the next planned run, unless it is the first plan
        heard and the run already heard planned as many poses (both latched: a visualizer
        started after them gets them in either order)."""
        first, self.plan = self.plan is None, np.asarray(P, float).reshape(-1, 3)
        r = self.run
        if not (first and r is not None and r.name == self.plan_run
                and r.values.get("samples_planned") == str(len(self.plan))):
            self.plan_run = None

    def target_received(self, P):
        self.target = np.asarray(P, float).reshape(3)

    def status_received(self, values):
        """A calibration_status's values; returns whether they were a run's."""
        name = values.get("run")
        if not name or values.get("state") in ("idle", "qualifying", "qualified"):
            return False
        kind = values.get("kind", "")
        slot = "validation" if kind == "validation" else "run"
        view = getattr(self, slot)
        if view is None or view.name != name:
            view = RunView(name)
            setattr(self, slot, view)
            if slot == "run":
                self.predicted = {}      # the previous run's predictions
        view.update(values)
        if slot == "run" and not kind and name != self.last_run_name and self.plan_run is None:
            self.plan_run = name         # a planned run that began after the plan came
        if slot == "run":
            self.last_run_name = name
        return True

    # -- what is drawn --------------------------------------------------------------------
    def current_target(self):
        """The target being visited now (None between runs)."""
        live = [v for v in (self.run, self.validation) if v is not None and v.active]
        return self.target if live and self.target is not None else None

    def pose_states(self):
        """One of VISITED, PENDING, FAILED per planned pose (all pending until a planned run
        visits this plan)."""
        n = 0 if self.plan is None else len(self.plan)
        states = [PENDING] * n
        r = self.run
        if r is None or r.name != self.plan_run:
            return states
        for k in range(n):
            if k in r.samples:
                states[k] = VISITED
            elif k in r.skipped or (k == r.pose_index and r.state in ENDED_BADLY):
                states[k] = FAILED
        return states

    def model_of(self, view):
        """The run's model in use (the a-priori model with its parameters), or None."""
        p = view.model_params
        if p is None or p.size != self.a_priori.params.size:
            return None
        return self.a_priori.with_params(p.reshape(self.a_priori.params.shape))

    def sample_errors(self):
        """[(index, predicted (3,), measured (3,))] base frame, of the latest run's samples:
        where the model in use puts the board from the joints (its direct model, started at
        the measurement) and where the camera saw it; a sample with no direct solution is
        left out. None: no run, or it did not say its model."""
        r = self.run
        model = None if r is None else self.model_of(r)
        if model is None:
            return None
        out = []
        for k, (_, X_cam, q) in sorted(r.samples.items()):
            if (r.name, k) not in self.predicted:
                try:
                    self.predicted[r.name, k] = model.direct(q, X0_cam=X_cam)
                except OrthocalError:
                    self.predicted[r.name, k] = None
            pred = self.predicted[r.name, k]
            if pred is not None and np.all(np.isfinite(pred)):
                out.append((k, model.camera_to_base(pred), model.camera_to_base(X_cam)))
        return out

    def validation_errors(self):
        """[(index, target (3,), measured (3,))] base frame of the latest validation: the
        held-out pose and where the camera saw the board through the model in use (the
        positioning error of estimate.validation.positioning_report)."""
        v = self.validation
        model = None if v is None else self.model_of(v)
        if model is None:
            return []
        return [(k, P, model.camera_to_base(X_cam))
                for k, (P, X_cam, _) in sorted(v.samples.items())]

    def drift(self):
        """The latest monitor or watch run's status values, or None."""
        r = self.run
        return r.values if r is not None and r.kind == "monitor" else None
