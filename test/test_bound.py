"""The certified lower bound (design/bound.py) against brute force: on small candidate sets of
both configurations, one and three chains, every N-subset's C2 and C3 is at least the bound;
and the best sets the search finds on the full candidate sets are never below it. No ROS."""
from itertools import combinations

import numpy as np
import pytest

from orthocal_ros.design import bound, criteria, search
from orthocal_ros.errors import InvalidInputError
from orthocal_ros.noise.configurations import configuration_1, configuration_2

CONFIGS = {1: configuration_1, 2: configuration_2}


def data_of(config, chains):
    cfg = CONFIGS[config]()
    return criteria.pose_data(cfg.model, cfg.candidates_base, cfg.camera_noise,
                              cfg.encoder_noise, chains=chains)


def brute_force(data, n):
    """(min C2, min C3) over every n-subset of data's candidates, exactly (criteria.py)."""
    idx = np.array(list(combinations(range(data.size), n)))
    lam = np.linalg.eigvalsh(criteria.gram(data.rows[idx]))
    nsq = np.sum(data.noise[idx] ** 2, axis=(1, 2))
    rows = n * len(data.chains)
    return (criteria.costs_from_spectrum(lam, nsq, rows, "C2").min(),
            criteria.costs_from_spectrum(lam, nsq, rows, "C3").min())


@pytest.mark.parametrize("config,chains,n,size,seed", [
    (1, (0,), 7, 14, 0), (1, (0,), 6, 13, 1), (2, (0,), 7, 14, 2), (2, (0,), 8, 14, 3),
    (1, (0, 1, 2), 7, 13, 4), (2, (0, 1, 2), 7, 13, 5)])
@pytest.mark.parametrize("bins", [0, 3])
def test_the_bound_is_below_every_subset_by_brute_force(config, chains, n, size, seed, bins):
    full = data_of(config, chains)
    rng = np.random.default_rng(seed)
    data = full.subset(np.sort(rng.choice(full.size, size, replace=False)))
    best_c2, best_c3 = brute_force(data, n)
    b = bound.lower_bound(data, n, bins=bins)
    assert np.isfinite(best_c3) and b.C3 > 0 and b.C2 > 0
    assert b.C2 <= best_c2 and b.C3 <= best_c3
    assert b.gap("C3", best_c3) >= 0


def test_the_certificate_holds_for_any_matrices_not_only_the_solvers():
    """lam_min_upper / lam_max_lower are proofs for arbitrary Z, Y, W, mu (random ones here)."""
    full = data_of(1, (0,))
    data = full.subset(np.arange(0, full.size, 97)[:13])
    blocks = criteria.gram(data.rows[:, None])
    nu = np.sum(data.noise ** 2, -1)
    idx = np.array(list(combinations(range(data.size), 7)))
    lam = np.linalg.eigvalsh(criteria.gram(data.rows[idx]))
    nus = nu[idx].sum(1)
    rng = np.random.default_rng(7)
    for _ in range(20):
        Z, Y, W = (rng.standard_normal((1, 6, 6)) for _ in range(3))
        tau, beta, mu = np.quantile(nus, 0.5), np.quantile(lam.max(-1).max(-1), 0.5), rng.random()
        keep = (nus <= tau) & (lam.max(-1).max(-1) <= beta)
        A = bound.lam_min_upper(blocks, nu, 7, Z, W, mu, tau=tau, beta=beta)
        assert lam.min(-1).min(-1)[keep].max() <= A
        assert lam.max(-1).max(-1).min() >= bound.lam_max_lower(blocks, 7, Y)


@pytest.mark.slow
@pytest.mark.parametrize("config", [1, 2])
def test_the_best_found_sets_are_never_below_the_bound(config):
    data = data_of(config, (0,))
    b = bound.lower_bound(data, 7, bins=2)
    for criterion in ("C2", "C3"):
        res = search.optimize(data, 7, criterion, restarts=10, seed=0, tempering_walks=1,
                              time_budget=2.0)
        assert b.value(criterion) <= res.cost


@pytest.mark.parametrize("n", [5, 2000])
def test_a_bound_for_too_few_or_too_many_poses_is_refused(n):
    data = data_of(1, (0,)).subset(np.arange(20))
    with pytest.raises(InvalidInputError, match="num_poses"):
        bound.lower_bound(data, n)
    with pytest.raises(InvalidInputError, match="C2 and C3"):
        bound.Bound(1, 1, 1, 1, 1, 7, "x", 0).value("D")
