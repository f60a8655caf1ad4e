"""ROS-free pose planning: candidates -> pose_data -> the search (DETMAX of paper sec. 3.3,
the exchange polish, parallel tempering; design/search.py) -> the pose set.

`plan_poses` works for any mechanism (model/mechanism.py) and candidate set; `plan` is what the
planner node serves: the same for one of the measurement configurations (configurations.py),
with its reachable candidates, its scaling and its noise model, or a qualified camera noise
model from a file (`load_camera_noise`) for C3's eq. 14 term.
"""
from functools import lru_cache
import hashlib

import numpy as np

from .bound import lower_bound
from .criteria import pose_data, report
from .detmax import detmax
from .search import optimize
from ..errors import InvalidInputError, OrthocalError
from ..files import data_root, inside
from ..noise.configurations import DEFAULT_MECHANISM, context, reachable_candidates
from ..noise.qualify import load_noise_model


def load_camera_noise(path):
    """The qualified noise model of a file (raises OrthocalError with the reason)."""
    return load_noise_model(path)


# The planner's search (node PARAMS take their defaults from here): DETMAX restarts and the
# exchange polish, then two tempering walks, one process each, until a 2 s wall budget. 7-pose
# x-chain C3 over 5 seeds (scripts/bench_planner_defaults.py, a loaded 2-core machine): median
# +4.4 % above the best known set in configuration 1 and +8.2 % in configuration 2, where the
# former defaults (the restarts and the polish alone, 0.3-0.9 s) ended +13.8 % and +50.0 % above.
SEARCH_DEFAULTS = dict(restarts=10, seed=0, polish=True, rounds=0, tempering_steps=0,
                       tempering_walks=2, time_budget=2.0)


# The certified lower bound (design/bound.py) the planner reports the set's distance from: on
# by default, with 2 slices of the noise and lam_max ranges (7 poses x chain: 0.4-1.5 s in
# configuration 1, 0.3-4 s in configuration 2 on a loaded 2-core machine; docs/benchmarks.md).
# It depends on the candidates and noise only, not the seed: computed once per pose data.
BOUND_DEFAULTS = dict(certify=True, bound_slices=2)
BOUNDED = ("C2", "C3")
_BOUNDS = {}


def certified_bound(data, n_poses, slices):
    """bound.lower_bound of the pose data, remembered per (data, n_poses, slices) (16 kept)."""
    digest = hashlib.sha1(data.rows.tobytes() + data.noise.tobytes()).hexdigest()
    key = (digest, int(n_poses), int(slices))
    if key not in _BOUNDS:
        if len(_BOUNDS) >= 16:
            _BOUNDS.pop(next(iter(_BOUNDS)))
        _BOUNDS[key] = lower_bound(data, int(n_poses), bins=int(slices))
    return _BOUNDS[key]


def bound_summary(rep, criterion):
    """'C3 = v, at most g % above the optimum (...)' for a report with a bound, or why not."""
    if "bound_error" in rep:
        return f"no certified bound: {rep['bound_error']}"
    if "bound" not in rep:
        return (f"no certified bound for {criterion} (C2 and C3 only)" if criterion not in
                BOUNDED else "certified bound off")
    return (f"{criterion} = {rep[criterion]:.6g}, at most {rep['gap_pct']:.1f} % above the "
            f"optimum (certified lower bound {rep['bound']:.6g}, {rep['bound_slices']} slices, "
            f"{rep['bound_s']:.2f} s)")


def search(data, n_poses, criterion="C3", restarts=10, seed=0, polish=True, rounds=0,
           tempering_steps=0, tempering_walks=1, time_budget=None):
    """The DesignResult of the planner's search over pose data: design.search.optimize (DETMAX
    restarts, Fedorov-exchange polish, `rounds` iterated local-search rounds, tempering walks:
    `tempering_steps` steps each, or until `time_budget` when 0; `tempering_walks` 0, 1 or 2,
    one process each), or with polish=False plain DETMAX restarts; time_budget (wall s, None:
    none) bounds the whole search."""
    if polish:
        return optimize(data, int(n_poses), criterion, restarts=int(restarts), seed=int(seed),
                        rounds=int(rounds), tempering_steps=int(tempering_steps),
                        tempering_walks=int(tempering_walks), time_budget=time_budget)
    return detmax(data, int(n_poses), criterion, restarts=int(restarts), seed=int(seed),
                  time_limit=time_budget)


def search_summary(res, restarts, polish=True, rounds=0, tempering_steps=0, tempering_walks=1,
                   time_budget=None):
    """What the search did and how long it took, for the planner's response, e.g. "10 DETMAX
    restarts + polish + 2 tempering walks, 2.01 s of a 2 s budget, status 3: wall-time budget
    reached"."""
    run = len(res.restart_costs)
    parts = [f"{run} DETMAX restart{'s' * (run != 1)}"
             + (f" of {int(restarts)}" if run < int(restarts) else "")]
    if polish:
        parts.append("polish")
        if "(+iterated)" in res.method:
            parts.append(f"{int(rounds)} rounds")
        walks, steps = int(tempering_walks), int(tempering_steps)
        if "(+tempering)" in res.method:
            parts.append(f"{steps} tempering steps x {walks} walks" if steps else
                         f"{walks} tempering walk{'s' * (walks != 1)}")
    budget = "" if time_budget is None else f" of a {float(time_budget):g} s budget"
    return (" + ".join(parts) + f", {res.time:.2f} s{budget}, status {res.status}: "
            f"{res.message}")


def plan_poses(model, candidates_base, camera_noise, encoder_noise, chains, n_poses,
               criterion="C3", scaling=None, restarts=10, seed=0, polish=True, rounds=0,
               tempering_steps=0, frames=1, tempering_walks=1, time_budget=None):
    """(positions (N, 3) base, candidate indices (N,), criteria report) of the best N-pose set.

    frames: board poses averaged per pose (criteria.pose_data: the camera's random bound over
    sqrt(frames), its systematic part not averaged). The search: `search` (its defaults here
    have no budget and no tempering; the planner node's are SEARCH_DEFAULTS). scaling None:
    extremal scaling over the candidates (scaling.py).
    """
    cand = np.atleast_2d(np.asarray(candidates_base, float))
    if int(n_poses) > len(cand):
        raise InvalidInputError(f"num_poses {n_poses} exceeds the {len(cand)} candidates")
    data = pose_data(model, cand, camera_noise, encoder_noise, tuple(chains), scaling=scaling,
                     frames=frames)
    res = search(data, n_poses, criterion, restarts, seed, polish, rounds, tempering_steps,
                 tempering_walks, time_budget)
    idx = np.asarray(res.indices, int)
    return cand[idx], idx, report(data, idx)


@lru_cache(maxsize=None)
def _reachable(configuration, mechanism=DEFAULT_MECHANISM):
    """Indices of a configuration's candidates the robot reaches from home (cached: pure)."""
    return reachable_candidates(context(configuration, (0, 1, 2), mechanism)[0])


def _checked_inputs(p):
    """(why or None, reachable candidate indices, camera noise model of eq. 14) for planner
    parameters p: more poses than reachable candidates, a noise_model_file outside the data root
    (p["data_root"], empty: the working directory; files.inside), or a camera noise model whose
    sigma is not a positive finite length over the candidate workspace, cannot give a plan."""
    cfg, _ = context(p["configuration"], (0, 1, 2), p.get("mechanism", DEFAULT_MECHANISM))
    keep = _reachable(int(p["configuration"]), p.get("mechanism", DEFAULT_MECHANISM))
    if p["num_poses"] > len(keep):
        return (f"num_poses {p['num_poses']} exceeds the {len(keep)} candidates of "
                f"configuration {p['configuration']} the robot reaches"), keep, None
    path = p.get("noise_model_file", "")
    if not path:
        return None, keep, cfg.camera_noise
    try:
        resolved, why = inside(data_root(p.get("data_root", "")), "noise_model_file", path)
    except OrthocalError as err:
        return str(err), keep, None
    if why:                                   # one answer, whether or not the file exists
        return why, keep, None
    try:
        model = load_camera_noise(resolved)
    except OrthocalError as err:
        return f"noise_model_file does not load: {err}", keep, None
    try:
        sigma = model.sigma(cfg.candidates_cam[keep])
        ok = bool(np.all(np.isfinite(sigma) & (sigma > 0)))
    except OrthocalError:                     # the model refuses its own non-positive sigma
        ok = False
    if not ok:
        return (f"noise_model_file {path} gives a sigma that is not a positive length "
                f"somewhere in configuration {p['configuration']}'s workspace; re-run "
                "qualify_noise or fix the model"), keep, None
    return None, keep, model


def plan_refusal(p):
    """None, or why planner parameters p cannot give a plan, decided before planning (so a
    parameter is refused when it is set)."""
    return _checked_inputs(p)[0]


def frames_for(noise, p):
    """Board poses per pose that C3's noise term averages over: the planner's samples_per_pose
    when the camera model has a systematic part (the random part then averages down against a
    part that does not), else 1 -- without one, averaging scales eq. 14's camera term alike at
    every pose, and C3 keeps the paper's single-measurement values."""
    if getattr(noise, "systematic", None) is None:
        return 1
    return int(p.get("samples_per_pose", 1))


def plan(p):
    """(positions (N, 3) base, criteria report dict, DesignResult) for planner parameters p (node
    PARAMS; a search parameter p lacks takes its SEARCH_DEFAULTS value). With `certify` (C2,
    C3) the report and the result carry the certified bound and the set's gap to it [%]."""
    why, keep, noise = _checked_inputs(p)        # noise: eq. 14's b_X_sup
    if why:
        raise InvalidInputError(why)
    chains = tuple(int(c) for c in p["chains"])
    cfg, s = context(p["configuration"], chains, p.get("mechanism", DEFAULT_MECHANISM))
    cand = cfg.candidates_base[keep]
    if int(p["num_poses"]) > len(cand):
        raise InvalidInputError(f"num_poses {p['num_poses']} exceeds the {len(cand)} candidates")
    data = pose_data(cfg.model, cand, noise, cfg.encoder_noise, chains, scaling=s,
                     frames=frames_for(noise, p))
    res = search(data, int(p["num_poses"]), p["criterion"],
                 **{k: p.get(k, v) for k, v in SEARCH_DEFAULTS.items()})
    idx = np.asarray(res.indices, int)
    rep = report(data, idx)
    opts = {k: p.get(k, v) for k, v in BOUND_DEFAULTS.items()}
    if opts["certify"] and p["criterion"] in BOUNDED:
        try:
            b = certified_bound(data, int(p["num_poses"]), opts["bound_slices"])
        except OrthocalError as err:         # no solver certified: the plan still stands
            rep["bound_error"] = str(err)
            return cand[idx], rep, res
        res.bound, res.bound_gap = b.value(p["criterion"]), b.gap(p["criterion"], res.cost)
        rep.update(bound=res.bound, gap_pct=res.bound_gap, bound_s=b.time,
                   bound_slices=int(opts["bound_slices"]))
    return cand[idx], rep, res
