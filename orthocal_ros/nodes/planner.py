"""planner: optimal pose selection (DETMAX, paper sec. 3.3, and parallel tempering) as a service.

Service `plan_poses` (std_srvs/Trigger): select `num_poses` poses of the configuration's
candidate set minimizing `criterion` for `chains` and publish them on `planned_poses`
(PoseArray, frame base, transient local). The default search (design/planning.py
SEARCH_DEFAULTS) is the best one measured for a 2-core machine: 10 seeded DETMAX restarts, the
Fedorov-exchange polish, then two parallel-tempering walks, one process each, until the wall
budget `time_budget` (2 s) ends; a user who calls plan_poses without tuning gets a set near the
optimum (7 poses, x chain, 12 seeds on a quiet 2-core machine: median C3 +1.3 % / +1.1 % above
the best known set in configuration 1 / 2, at most +3.6 %, where the restarts and the polish
alone end +11.7 % / +50 % above it; farther on a loaded machine: docs/benchmarks.md). The
response lists every criterion value of the selected set (criteria.report) and what the search did
and how long it took, e.g. "C3 7 poses, chains 0, configuration 2: C1=... C2=... C3=... D=...
noise_bound=... (noise model configuration 2, seed 0; 10 DETMAX restarts + polish + 2 tempering
walks, 2.01 s of a 2 s budget, status 3: wall-time budget reached)"; the status and its message come
from design/result.py's termination table.

Parameters (rejected at set time when invalid): criterion (C1, C2, C3, D), num_poses (>= 7),
chains (integer array, distinct among 0 1 2), configuration (1 or 2: the candidate workspace and
the noise model of eq. 14), time_budget (wall seconds of the whole search, > 0, default 2.0:
restarts and rounds stop starting and tempering walks stop at it; raise it for a counted search
that must run in full), restarts (>= 1), seed (>= 0), polish (bool: Fedorov-exchange polish
of DETMAX's best set, design.search.optimize; random-restart DETMAX alone stalls on C3 in
configuration 2; without it plain DETMAX restarts), rounds (iterated-local-search rounds after
the polish), tempering_steps (parallel-tempering steps per walk after them; 0, the default: the
walks run until time_budget; used only with polish), tempering_walks (0, 1 or 2 walks, one
process each; default 2; 0: no tempering, the former default search), noise_model_file (path of a
camera noise-model YAML, noise.qualify format, e.g. written by the calibrator's `qualify_noise`;
when set, C3's noise term (eq. 14) uses that qualified per-axis model instead of the configuration's
assumed one; a file that does not load is rejected at set time; empty: the configuration's model; it
must resolve inside data_root, read-only, default the working directory at start: a path outside
gets one answer whether or not it exists), samples_per_pose (board poses the calibrator averages per
pose, as its own parameter; used only when the noise model has a systematic part: eq. 14's random
camera bound over sqrt(samples_per_pose) plus the unaveraged systematic bound), certify (bool,
default true: for C2 and C3 the response also says "C3 = v, at most g % above the optimum
(certified lower bound b, k slices, t s)", design/bound.py's proven bound over every
num_poses-subset, computed once per candidate set: 0.7-6 s at the default bound_slices 2 on a
loaded 2-core machine, then reused), bound_slices (0-24: tighter and slower with more).

plan_poses is refused while another planner serves the same service (both would answer one
call and publish their plans: second_planner).

Service `next_pose` (std_srvs/Trigger): the next best pose after the samples of
`next_pose_from` (a calibration result YAML or a run bag folder inside data_root;
adaptive.next_pose_query, the adaptive run's own choice: `next_pose_criterion` over the
reachable candidates at the samples' identification, measured candidates excluded), published
on `next_pose` (PointStamped, base, transient local) and given in the response with the
predicted accuracy, e.g. "next pose [0.0412, -0.1002, 0.0188] m (candidate 733 of 1331, 9
samples): predicted workspace RMS 0.231 mm, 95 % bound 0.318 mm; with it 0.214 mm (accuracy,
12 ms)". For a client that moves the robot itself (a cell program between production moves,
or more poses after a planned run), without starting a calibrator run.
"""
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray
from rclpy.node import Node

from msg_bridge import diagnostics, poses
from ..design.criteria import PLANNER_CRITERIA as CRITERIA
from ..errors import BridgeError, OrthocalError
from ..files import data_root, inside
from ..estimate.online import ACCURACY
from ..calibrator.adaptive import next_pose_query, samples_of
from ..calibrator.settings import frame_name
from ..parameters import chain_list, check_values, choice, flag, integer, real, text
from ..design.planning import SEARCH_DEFAULTS as SEARCH  # ROS-free planning
from ..design.planning import BOUND_DEFAULTS as BOUND
from ..design.planning import bound_summary, plan, plan_refusal, search_summary
from ..design.bound import warm_up as bound_warm_up
from ..design.portfolio import warm_up
from ..estimate.identifiability import MIN_SAMPLES_ONLINE, min_samples_online
from ..model.geometry import MECHANISM_PARAM
from ..noise.configurations import nominal

from .common import (NAMESPACE, TOPICS, declare_for_mechanism, merged, run, trigger_service,
                     validating_callback)

# calibration_status states in which a run, validation or qualification is going on
CALIBRATOR_BUSY = ("starting", "moving", "qualifying")
PARAMS = {
    "mechanism": MECHANISM_PARAM,
    "criterion": choice("C3", "pose-selection criterion: C1, C2, C3 (eq. 9, 10, 13-14) or D",
                        CRITERIA),
    "num_poses": integer(18, "number of poses to select (at least the mechanism's parameters per "
                             f"chain plus one redundant pose: {MIN_SAMPLES_ONLINE} for the "
                             "Orthoglide, 9 for the rotary Delta)", low=MIN_SAMPLES_ONLINE),
    "chains": chain_list([0, 1, 2], "chains the poses must identify (0 x_axis, 1 y_axis, "
                                    "2 z_axis)"),
    "configuration": choice(1, "candidate workspace and noise model: 1 (cube) or 2 "
                               "(singularity-bounded)", (1, 2)),
    "time_budget": real(SEARCH["time_budget"], "wall seconds of the whole search (> 0); the "
                        "default search (restarts, polish, two tempering walks until the "
                        "budget) ends near the optimum in 2 s", low=0, open_low=True),
    "restarts": integer(SEARCH["restarts"], "DETMAX random restarts (stop at time_budget)",
                        low=1),
    "seed": integer(SEARCH["seed"], "seed of the DETMAX restarts and tempering walks", low=0),
    "polish": flag(SEARCH["polish"], "polish DETMAX's best set with Fedorov exchange, then "
                                     "rounds and tempering (design.search.optimize); false: plain "
                                     "DETMAX restarts"),
    "rounds": integer(SEARCH["rounds"], "iterated-local-search rounds after the polish "
                                        "(design.search.optimize; 0 = none)", low=0),
    "tempering_steps": integer(SEARCH["tempering_steps"], "parallel-tempering steps per walk "
                                                          "after the polish and rounds (0 = the "
                                                          "walks run until time_budget)", low=0),
    "tempering_walks": integer(SEARCH["tempering_walks"], "independent tempering walks, one "
                                                          "process each (2 on a 2-core machine: "
                                                          "the better of two walks is much "
                                                          "nearer the optimum in the same wall "
                                                          "time; 0 = no tempering)",
                               low=0, high=2),
    "base_frame": text("base", "frame of planned_poses and next_pose (a cell's prefix as in "
                               "cell1/base: bringup --namespace sets it)", frame_name,
                       read_only=True),
    "certify": flag(BOUND["certify"], "compute the certified lower bound on the optimum C2 / C3 "
                                      "(design/bound.py, once per candidate set) and report the "
                                      "set's gap to it"),
    "bound_slices": integer(BOUND["bound_slices"], "slices of the noise and lam_max ranges of "
                                                   "the bound (one SDP each: tighter, slower)",
                            low=0, high=24),
    "samples_per_pose": integer(10, "board poses the calibrator averages per pose (its "
                                    "samples_per_pose): with a noise model that has a "
                                    "systematic part, C3's random camera bound is divided by "
                                    "sqrt of it, the systematic part is not", low=1),
    "noise_model_file": text("", "camera noise-model YAML (qualify_noise output) for C3, "
                                 "inside data_root; empty: the configuration's assumed model"),
    "data_root": text("", "folder noise_model_file and next_pose_from must resolve inside "
                          "(relative paths are relative to it); empty: the working directory "
                          "at start", read_only=True),
    "next_pose_from": text("", "next_pose: the samples so far, a calibration result YAML or a "
                               "run bag folder, inside data_root"),
    "next_pose_criterion": choice(ACCURACY, "next_pose: accuracy (the predicted workspace RMS "
                                            "positioning error) or C1, C2, C3, D",
                                  (ACCURACY,) + tuple(CRITERIA)),
}


def second_planner(servers, service):
    """Why not to plan when `servers` serve plan_poses: a call reaches every planner, each
    publishes its plan, and the calibrator would take whichever arrives last."""
    if servers <= 1:
        return None
    return (f"refused: {servers} servers of {service}: a second planner (a second suite?) in "
            "this domain; a restarted planner's old entry leaves the graph within the DDS "
            "lease (5 s)")


# the parameters whose change re-checks next_pose_from's file (a bag is identified to check it)
SAMPLES_CHECKED = {"next_pose_from", "configuration"}


def check_plan_params(p, changed=None):
    """None, or why these planner parameters cannot work; `changed` (names) limits the check
    of next_pose_from's file to the changes that touch it (None: at start)."""
    why = check_values(PARAMS, p)
    if why:
        return why
    n_params = nominal(p["mechanism"]).n_params
    if p["num_poses"] < min_samples_online(n_params):
        return (f"num_poses must be at least {min_samples_online(n_params)} for the mechanism "
                f"{p['mechanism']} ({n_params} parameters per chain plus one redundant pose), "
                f"not {p['num_poses']}")
    if p.get("next_pose_from"):
        path, why = inside(data_root(p["data_root"]), "next_pose_from", p["next_pose_from"])
        if why:
            return why
        if changed is None or set(changed) & SAMPLES_CHECKED:
            try:                 # checked whole when set (and again at each next_pose call)
                samples_of(path, p["configuration"], p["mechanism"])
            except (OrthocalError, BridgeError, OSError, ValueError) as err:
                return f"next_pose_from: {' '.join(str(err).split())}"
    return plan_refusal(p)


class Planner(Node):
    def __init__(self, **kw):
        super().__init__("planner", namespace=kw.pop("namespace", NAMESPACE), **kw)
        p, _ = declare_for_mechanism(self, PARAMS)
        self.root = data_root(p["data_root"])      # "" = the working directory at start
        why = check_plan_params(self._params())
        if why:
            raise ValueError(why)
        self.pub = self.create_publisher(PoseArray, "planned_poses", TOPICS["planned_poses"][1])
        self.pub_next = self.create_publisher(PointStamped, "next_pose", TOPICS["next_pose"][1])
        self.calibrator_state = {}        # the calibrator's latest status values (latched topic)
        self.create_subscription(DiagnosticStatus, "calibration_status", self._on_status,
                                 TOPICS["calibration_status"][1])
        trigger_service(self, "plan_poses", self._on_plan)
        trigger_service(self, "next_pose", self._on_next_pose)
        validating_callback(self, lambda new: check_plan_params(self._params(new), new))
        if p["tempering_walks"] == 2:
            warm_up()                     # the walks' worker server imports while the node waits
        if p["certify"]:
            bound_warm_up()               # cvxpy's ~2 s import now, not in the first plan

    def _params(self, new=None):
        """The parameters with `new` on top, data_root as the absolute root in use."""
        return dict(merged(self, PARAMS, new or {}), data_root=str(self.root.given))

    def _on_status(self, msg):
        self.calibrator_state = diagnostics.diagnostic_status_from_msg(msg).values

    def _on_plan(self, request, response):
        service = f"{self.get_namespace().rstrip('/')}/plan_poses"
        why = second_planner(self.count_services(service), service)
        if why:
            response.success, response.message = False, why
            self.get_logger().error(why)
            return response
        state = self.calibrator_state.get("state", "")
        if state in CALIBRATOR_BUSY:
            response.success = False
            response.message = (f"refused: the calibrator is {state} "
                                f"({self.calibrator_state.get('run', '')}); a new plan would "
                                "change a running calibration's poses: plan after it ends or "
                                "call cancel")
            self.get_logger().warning(response.message)
            return response
        p = self._params()
        try:
            X, rep, res = plan(p)
        except (OrthocalError, OSError, ValueError) as err:     # a noise model file gone bad
            response.success, response.message = False, f"planning failed: {err}"
            self.get_logger().error(response.message)
            return response
        msg = poses.pose_array_to_msg(X, self.get_clock().now().nanoseconds, p["base_frame"])
        self.pub.publish(msg)
        vals = " ".join(f"{k}={rep[k]:.6g}" for k in ("C1", "C2", "C3", "D", "noise_bound"))
        response.success = True
        response.message = (f"{p['criterion']} {len(X)} poses, chains "
                            f"{','.join(map(str, p['chains']))}, "
                            f"configuration {p['configuration']}: {vals}; "
                            f"{bound_summary(rep, p['criterion'])} (noise model "
                            f"{p['noise_model_file'] or 'configuration ' + str(p['configuration'])}"
                            f", seed {p['seed']}; " + search_summary(
                                res, p["restarts"], p["polish"], p["rounds"], p["tempering_steps"],
                                p["tempering_walks"], p["time_budget"]) + ")")
        self.get_logger().info(response.message)
        return response

    def _on_next_pose(self, request, response):
        p = self._params()
        response.success = False
        if not p["next_pose_from"]:
            response.message = ("refused: set next_pose_from to a calibration result YAML or a "
                                "run bag folder (the samples so far)")
            return response
        source, why = inside(self.root, "next_pose_from", p["next_pose_from"])
        if why:                          # checked again: a symlink may have changed since
            response.message = f"refused: {why}"
            return response
        try:
            a = next_pose_query(str(source), p["configuration"], p["next_pose_criterion"],
                                p["mechanism"])
        except (OrthocalError, BridgeError, OSError, ValueError) as err:    # a file gone bad
            response.message = f"next_pose failed: {' '.join(str(err).split())}"
            self.get_logger().error(response.message)
            return response
        P, acc = a["pose_base"], a["accuracy"]
        self.pub_next.publish(poses.point_stamped_to_msg(
            self.get_clock().now().nanoseconds, P, p["base_frame"]))
        cost = (f"with it {a['cost'] * 1e3:.4g} mm" if a["criterion"] == ACCURACY else
                f"{a['criterion']} with it {a['cost']:.6g}")
        response.success = True
        response.message = (f"next pose {[round(float(v), 6) for v in P]} m (candidate "
                            f"{a['index']}, {a['n_samples']} samples): predicted workspace RMS "
                            f"{acc.rms * 1e3:.4g} mm, {100 * acc.level:g} % bound "
                            f"{acc.bound * 1e3:.4g} mm; {cost} ({a['criterion']}, "
                            f"{a['cpu_s'] * 1e3:.0f} ms CPU)")
        self.get_logger().info(response.message)
        return response


def main(argv=None):
    return run(Planner, argv)


if __name__ == "__main__":
    raise SystemExit(main())
