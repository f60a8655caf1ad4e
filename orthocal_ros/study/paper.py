"""The paper's simulation study (sec. 4, Table 1, Fig. 2-3) and experiment (sec. 5, Table 2).

Everything a criterion sees is the same for C2 and C3: candidate grid, extremal scaling,
noise models, confidence factor. Only the criterion being optimized differs.

Any mechanism (StudySettings.mechanism, model.load_mechanism): the Orthoglide's study is the
paper's; another family gets the same study on its own configurations (noise.configurations),
its own minimal set size (minimal_poses) and a plane through its own workspace box.
"""
from dataclasses import dataclass
from functools import partial

import numpy as np

from ..errors import InvalidInputError
from ..model.delta import Delta
from ..model.geometry import DEFAULT as DEFAULT_MECHANISM
from ..noise.configurations import configuration_1, configuration_2
from ..design.criteria import pose_data, per_chain_report, report
from ..design.detmax import closest_subset
from ..design.search import optimize
from ..estimate.identify import BatchIdentificationProblem, solve_batch
from ..model.perturbation import perturbed_model
from ..progress import Progress
from ..model.scaling import extremal_scaling
from ..design.spread import spread_poses
from .flatness import PLANE_NORMAL_BASE, flatness, joint_readings, workspace_plane
from .montecarlo import scaled_error_runs
from .paired_stats import paired, t_half

TRUTH_SEED = 2024          # the simulated robot's geometry error (model/perturbation.py)
CHAIN_X = 0                # Table 1's chain: the Orthoglide's x chain (sec. 4.1); a Delta's arm_1
SECTION5_POSES = 18        # sec. 5.1: one eighteen-pose set for the three chains


def minimal_poses(model):
    """Table 1's set size: p + 1 poses for the p parameters of a chain.

    Sec. 4.1 optimizes seven poses for the Orthoglide's six parameters "to identify the six
    kinematic parameters and ensure the solution uniqueness": one pose more than the rank
    needs. The same rule gives 9 for a rotary Delta's 8 (model/delta.py) and keeps the
    Orthoglide's 7. (Each pose gives one equation per chain, eq. 2.)"""
    return len(model.param_names) + 1


def joint_unit(model):
    """The unit of E and C3 (x 1e3 of the joint's): the scaled parameters eta = s * xi are
    joint effects (extremal scaling), mm for linear actuators, mrad for a Delta's revolute."""
    return "mrad" if isinstance(model, Delta) else "mm"


@dataclass
class StudySettings:
    restarts: int = 20            # DETMAX random restarts per optimization
    rounds: int = 400             # iterated-local-search rounds from the best (search.optimize)
    n_seeds: int = 3              # independent optimizations per criterion; the best is kept
    n_sim: int = 1000             # Monte Carlo simulations per pose set (paper: 1000)
    config2_spacing: float = 0.025
    pool_size: int = 50           # sec. 5.2: fifty equally spaced measured poses
    n_random_sets: int = 100      # sec. 5.2: 100 random eighteen-pose sets
    n_campaigns: int = 20         # independent simulated measurement campaigns of the 50 poses
    seed: int = 1
    mechanism: str = DEFAULT_MECHANISM   # a shipped name or a mechanism file
    chain: int = CHAIN_X          # Table 1's chain (the paper's: x)

    @classmethod
    def quick(cls, **kw):
        return cls(**{**dict(restarts=6, rounds=20, n_seeds=1, n_sim=200, config2_spacing=0.04,
                             n_random_sets=20, n_campaigns=3), **kw})


def configurations(settings, names=("1", "2")):
    """The measurement configurations (sec. 4.2: '1', 4.3: '2') of the settings' mechanism."""
    make = {"1": lambda: configuration_1(mechanism=settings.mechanism),
            "2": lambda: configuration_2(spacing=settings.config2_spacing,
                                         mechanism=settings.mechanism)}
    return {name: make[name]() for name in names}


def _pose_set_record(cfg, data, idx, nominal, truth, scaling, settings, seed):
    rep = report(data, idx)
    X_base = data.X_base[idx]
    mc, _ = scaled_error_runs(nominal, truth, X_base, settings.chain, scaling, cfg.camera_noise,
                              cfg.encoder_noise, settings.n_sim, seed)
    return {
        "C1": rep["C1"], "C2": rep["C2"], "C3": rep["C3"] * 1e3,   # C3 in mm (eq. 14 in mm)
        "D": rep["D"], "noise_bound_mm": rep["noise_bound"] * 1e3,
        "E": mc["E"] * 1e3, "E_std": mc["E_std"] * 1e3, "E_median": mc["E_median"] * 1e3,
        "n_sim": mc["n_sim"], "n_converged": mc["n_converged"],
        "mean_camera_distance_mm": float(np.mean(cfg.camera_distances(X_base))) * 1e3,
        "poses_base_mm": np.round(X_base * 1e3, 3).tolist(),
        "indices": [int(i) for i in idx],
    }


def seed_record(cfg, data, run, nominal, truth, scaling, settings):
    """One optimization's set: its cost, E on the study's common random numbers, and the
    per-simulation errors (private) for the paired comparison."""
    mc, err = scaled_error_runs(nominal, truth, data.X_base[run.indices], settings.chain,
                                scaling, cfg.camera_noise, cfg.encoder_noise, settings.n_sim,
                                settings.seed + 100)
    n = int(np.isfinite(err).sum())
    return {"cost": float(run.cost), "indices": [int(i) for i in run.indices],
            "E": mc["E"] * 1e3, "E_se": mc["E_std"] * 1e3 / np.sqrt(max(n, 1)), "_err": err * 1e3}


def seed_statistics(seeds):
    """E over the independent optimizations of each criterion (mean, 95 % t interval) and the
    paired C3-C2 comparison, seed k's C3 set against seed k's C2 set (paired_stats.paired:
    the mean relative difference with its t interval, wins, per-seed z tests on the common
    random numbers)."""
    out = {}
    for crit in ("C2", "C3"):
        e = np.array([r["E"] for r in seeds[crit]])
        h = t_half(e)
        out[crit] = {"E_mean": float(e.mean()), "E_low": float(e.mean() - h),
                     "E_high": float(e.mean() + h), "E_min": float(e.min()),
                     "E_max": float(e.max()), "n": int(len(e))}
    results = [{"sets": {"C2": a, "C3": b}} for a, b in zip(seeds["C2"], seeds["C3"])]
    out["C3-C2"] = paired(results, "C3", "C2")
    return out


def optimize_seed(seed, data, n_poses, criterion, restarts, rounds):
    """One optimizer seed's DETMAX + iterated-local-search run (a piece study/pool maps)."""
    return optimize(data, n_poses, criterion, restarts=restarts, seed=seed, rounds=rounds)


def _optimize_seeds(data, n_poses, criterion, settings, label, progress, map_fn=map):
    """settings.n_seeds independent DETMAX + iterated-local-search optimizations."""
    runs = []
    job = partial(optimize_seed, data=data, n_poses=n_poses, criterion=criterion,
                  restarts=settings.restarts, rounds=settings.rounds)
    with Progress(settings.n_seeds * (settings.restarts + 1), f"{label} DETMAX",
                  enabled=None if progress else False) as bar:
        for run in map_fn(job, [settings.seed + k for k in range(settings.n_seeds)]):
            runs.append(run)
            bar.update(settings.restarts + 1)
    return runs


def table1(settings, progress=True, names=("1", "2"), map_fn=map):
    """Both configurations (or those named): minimal sets (7 poses for the Orthoglide) of
    settings.chain optimized with C2 and with C3 (Table 1). map_fn: where the optimizer seeds
    and their Monte Carlo batches run (study/pool.runner; the results do not depend on it)."""
    out = {}
    chain = settings.chain
    for name, cfg in configurations(settings, names).items():
        nominal = cfg.model
        n_poses = minimal_poses(nominal)
        truth = perturbed_model(nominal, TRUTH_SEED)
        scaling = extremal_scaling(nominal, cfg.candidates_cam, (chain,))
        data = pose_data(nominal, cfg.candidates_base, cfg.camera_noise, cfg.encoder_noise,
                         (chain,), scaling)
        sxy = cfg.sigma_range_xy()
        rec = {"description": cfg.description, "n_candidates": int(data.size),
               "chain": nominal.chain_names[chain], "n_poses": n_poses,
               "unit": joint_unit(nominal),
               "sigma_xy_range_mm": [sxy[0] * 1e3, sxy[1] * 1e3],
               "camera_distance_range_mm": [float(cfg.camera_distances().min() * 1e3),
                                            float(cfg.camera_distances().max() * 1e3)],
               "noise_model": cfg.camera_noise.as_dict(),
               "scaling": scaling[0].tolist()}
        seeds = {}
        for crit in ("C2", "C3"):
            runs = _optimize_seeds(data, n_poses, crit, settings, f"config {name}: {crit}",
                                   progress, map_fn)
            best = min(runs, key=lambda r: r.cost)
            # the same noise draws for every set (common random numbers)
            rec[crit] = _pose_set_record(cfg, data, best.indices, nominal, truth, scaling,
                                         settings, seed=settings.seed + 100)
            rec[crit]["design_time_s"] = float(sum(r.time for r in runs))
            seeds[crit] = list(map_fn(partial(seed_record, cfg, data, nominal=nominal,
                                              truth=truth, scaling=scaling, settings=settings),
                                      runs))
            rec[crit]["seeds"] = seeds[crit]
        rec["seed_stats"] = seed_statistics(seeds)
        rec["same_sets"] = sorted(rec["C2"]["indices"]) == sorted(rec["C3"]["indices"])
        rec["C3_reduction"] = 1 - rec["C3"]["C3"] / rec["C2"]["C3"]
        rec["E_reduction"] = 1 - rec["C3"]["E"] / rec["C2"]["E"]
        rec["_cfg"], rec["_data"] = cfg, data
        out[name] = rec
    return out


def equally_spaced_pool(candidates_base, n, start=None):
    """n approximately equally spaced poses: farthest-point (maximin) sampling of the grid."""
    c = np.asarray(candidates_base, float)
    return c[spread_poses(c, n, start)]


def _identify_sets(nominal, X_meas, q_meas, sets, scaling):
    """Identify every chain for each pose subset (rows of `sets`) of one campaign."""
    params = np.repeat(nominal.params[None], len(sets), axis=0)
    ok = np.ones(len(sets), bool)
    for j in range(len(nominal.chain_names)):
        r = solve_batch(BatchIdentificationProblem(nominal, X_meas[sets], q_meas[sets][..., j],
                                                   scaling[j], j))
        params[:, j] = r.params
        ok &= r.success
    return params, ok


def section5(settings, progress=True):
    """Sec. 5: 18-pose 3-chain set (Table 2), 50 measured poses, closest 18 vs random 18,
    flatness. Configuration 1 of the settings' mechanism, a plane through its workspace box."""
    cfg = configuration_1(mechanism=settings.mechanism)
    nominal = cfg.model
    n = SECTION5_POSES
    if n < minimal_poses(nominal):    # each pose is one equation per chain (eq. 2)
        raise InvalidInputError(f"{n} poses cannot identify the {len(nominal.param_names)} "
                                "parameters of a chain uniquely")
    truth = perturbed_model(nominal, TRUTH_SEED)
    scaling = extremal_scaling(nominal, cfg.candidates_cam, (0, 1, 2))
    data = pose_data(nominal, cfg.candidates_base, cfg.camera_noise, cfg.encoder_noise,
                     (0, 1, 2), scaling)
    res = min(_optimize_seeds(data, n, "C3", settings, f"sec. 5: C3, {n} poses", progress),
              key=lambda r: r.cost)
    optimum = data.X_base[res.indices]

    pool = equally_spaced_pool(cfg.candidates_base, settings.pool_size)
    pool_data = pose_data(nominal, pool, cfg.camera_noise, cfg.encoder_noise, (0, 1, 2), scaling)
    closest = np.asarray(closest_subset(pool, optimum))
    rng = np.random.default_rng(settings.seed + 5)
    random_sets = np.array([rng.choice(len(pool), n, replace=False)
                            for _ in range(settings.n_random_sets)])

    plane = workspace_plane(nominal)
    q_plane = joint_readings(truth, plane, cfg.encoder_noise,
                             np.random.default_rng(settings.seed + 6))
    flat_apriori = flatness(nominal, q_plane)
    flat_true = flatness(truth, q_plane)

    sets = np.vstack([closest[None], random_sets])
    flat = np.full((settings.n_campaigns, len(sets)), np.nan)
    X_true = truth.base_to_camera(pool)
    q_true = truth.inverse(X_true)
    with Progress(settings.n_campaigns, "sec. 5: campaigns",
                  enabled=None if progress else False) as bar:
        for k in range(settings.n_campaigns):
            crng = np.random.default_rng(settings.seed + 1000 + k)
            X_meas = cfg.camera_noise.sample(X_true, crng)
            q_meas = cfg.encoder_noise.sample(q_true, crng)
            params, ok = _identify_sets(nominal, X_meas, q_meas, sets, scaling)
            for s in np.flatnonzero(ok):
                flat[k, s] = flatness(nominal.with_params(params[s]), q_plane)
            bar.update()
    flat_mm = flat * 1e3
    c3_closest = per_chain_report(pool_data, closest, "C3")
    c3_random = np.array([[v for v in per_chain_report(pool_data, s, "C3").values()]
                          for s in random_sets]) * 1e3
    CHAINS = nominal.chain_names
    return {
        "n_poses": n, "chains": list(CHAINS), "unit": joint_unit(nominal),
        "table2_C3_mm": {CHAINS[c]: v * 1e3
                         for c, v in per_chain_report(data, res.indices, "C3").items()},
        "table2_C3_closest_mm": {CHAINS[c]: v * 1e3 for c, v in c3_closest.items()},
        "random_sets_C3_mm_mean": dict(zip(CHAINS, c3_random.mean(0).tolist())),
        "optimized_poses_base_mm": np.round(optimum * 1e3, 3).tolist(),
        "pool_poses_base_mm": np.round(pool * 1e3, 3).tolist(),
        "closest_indices": closest.tolist(),
        "plane_normal_base": PLANE_NORMAL_BASE.tolist(),
        "n_plane_points": int(len(plane)),
        "apriori_mm": flat_apriori * 1e3,
        "true_model_mm": flat_true * 1e3,
        "optimized_mm": float(np.nanmean(flat_mm[:, 0])),
        "optimized_std_mm": (float(np.nanstd(flat_mm[:, 0], ddof=1)) if settings.n_campaigns > 1
                             else 0.0),
        "optimized_first_campaign_mm": float(flat_mm[0, 0]),
        "random_mean_mm": float(np.nanmean(flat_mm[:, 1:])),
        "random_std_mm": float(np.nanmean(np.nanstd(flat_mm[:, 1:], axis=1, ddof=1))),
        "random_first_campaign_mm": [float(np.nanmean(flat_mm[0, 1:])),
                                     float(np.nanstd(flat_mm[0, 1:], ddof=1))],
        "optimized_better_than_random_fraction": float(np.nanmean(flat_mm[:, 1:] > flat_mm[:, :1])),
        "n_random_sets": int(settings.n_random_sets),
        "n_campaigns": int(settings.n_campaigns),
        "_flat_mm": flat_mm,
    }
