#!/usr/bin/env python3
"""Where seeded truths put home: the numbers behind model/plausible.MAX_HOME_OFFSET.

For each mechanism and perturbation scale, the distance from the nominal home to where a
seeded truth's direct model puts the nominal home joints (model.plausible.home_offset), over
`--seeds` seeds: median, 95th percentile and maximum [mm]. A calibrated model of such a robot
lands about as far (its identification error is microns), so the bound must clear them all.

    python scripts/home_offsets.py [--seeds 100] [--scales 1 3]
"""
import argparse

import numpy as np

from orthocal_ros.model.perturbation import perturbed_model
from orthocal_ros.model.plausible import MAX_HOME_OFFSET, home_offset
from orthocal_ros.noise.configurations import nominal


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 3.0])
    ap.add_argument("--mechanisms", nargs="+", default=["orthoglide", "delta", "linear_delta"])
    a = ap.parse_args(argv)
    print(f"home offset [mm] over {a.seeds} seeds (bound {MAX_HOME_OFFSET * 1e3:g} mm)")
    print(f"{'mechanism':14s} {'scale':>5s} {'median':>8s} {'p95':>8s} {'max':>8s}")
    for mech in a.mechanisms:
        n = nominal(mech)
        for scale in a.scales:
            d = np.array([home_offset(perturbed_model(n, s, scale), n)
                          for s in range(a.seeds)]) * 1e3
            print(f"{mech:14s} {scale:5g} {np.median(d):8.2f} {np.percentile(d, 95):8.2f} "
                  f"{d.max():8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
