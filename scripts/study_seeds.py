"""C3 against C2 over independent optimizer seeds, for one mechanism, chain and configuration.

Runs study/paper.table1 (full optimizer settings unless told) for `--n-seeds` independent
optimizations per criterion starting at `--seed`, and prints, per seed, E of the C3 set
relative to the C2 set (common random numbers), their mean with its 95 % t interval, and the
probability that a test averaging `--test-seeds` such seeds sees a mean at or above
`--threshold`: by resampling the measured per-seed differences (bootstrap) and by the normal
approximation. That probability is the false-failure probability a test of the claim states.

    python scripts/study_seeds.py --mechanism delta --config 1 --n-seeds 8 --seed 1
"""
import argparse
import json
import time

import numpy as np
from scipy import stats

from orthocal_ros.study.paper import StudySettings, table1


def failure_probability(rel, n, threshold, draws=200_000, seed=0):
    """(bootstrap, normal) probability that the mean of n per-seed values is >= threshold."""
    rel = np.asarray(rel, float)
    rng = np.random.default_rng(seed)
    means = rng.choice(rel, (draws, n)).mean(axis=1)
    se = rel.std(ddof=1) / np.sqrt(n)
    return float(np.mean(means >= threshold)), float(stats.norm.sf((threshold - rel.mean()) / se))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mechanism", default="delta")
    ap.add_argument("--chain", type=int, default=0)
    ap.add_argument("--config", default="1", choices=("1", "2"))
    ap.add_argument("--n-seeds", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--restarts", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=400)
    ap.add_argument("--n-sim", type=int, default=1000)
    ap.add_argument("--test-seeds", type=int, default=4)
    ap.add_argument("--threshold", type=float, default=0.0)
    ap.add_argument("--json", default=None, help="also write the per-seed numbers here")
    a = ap.parse_args(argv)
    st = StudySettings(mechanism=a.mechanism, chain=a.chain, n_seeds=a.n_seeds, seed=a.seed,
                       restarts=a.restarts, rounds=a.rounds, n_sim=a.n_sim)
    t0 = time.perf_counter()
    rec = table1(st, progress=False, names=(a.config,))[a.config]
    p = rec["seed_stats"]["C3-C2"]
    rel = [t["rel"] for t in p["per_seed"]]
    boot, normal = failure_probability(rel, a.test_seeds, a.threshold)
    out = {"mechanism": a.mechanism, "chain": rec["chain"], "config": a.config,
           "seeds": list(range(a.seed, a.seed + a.n_seeds)), "rel": rel,
           "E_C2": [r["E"] for r in rec["C2"]["seeds"]],
           "E_C3": [r["E"] for r in rec["C3"]["seeds"]],
           "rel_mean": p["rel_mean"], "rel_low": p["rel_low"], "rel_high": p["rel_high"],
           "wins": p["wins"], "test_seeds": a.test_seeds, "threshold": a.threshold,
           "failure_bootstrap": boot, "failure_normal": normal,
           "elapsed_s": time.perf_counter() - t0}
    print(f"{a.mechanism} {rec['chain']} configuration {a.config}, seeds {a.seed}.."
          f"{a.seed + a.n_seeds - 1}: E(C3)/E(C2) - 1 per seed "
          + " ".join(f"{100 * r:+.1f}" for r in rel) + " %")
    print(f"mean {100 * p['rel_mean']:+.1f} % (95 % t {100 * p['rel_low']:+.1f} .. "
          f"{100 * p['rel_high']:+.1f} %), C3 lower in {p['wins']} of {p['n']}; "
          f"P(mean of {a.test_seeds} >= {a.threshold:+.2f}): bootstrap {boot:.4f}, "
          f"normal {normal:.4f}; {out['elapsed_s']:.0f} s")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()
