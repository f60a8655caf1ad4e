"""`orthocal systematic --bag BAG --noise-model FILE`: the camera's systematic per-pose error
from recorded calibration runs (systematic.py), written into the noise model for the planner.

Each bag's samples are rebuilt by the calibrator's own code (offline.samples_from_bag); each
sample's in-situ repeatability is the sample covariance of the board poses it averaged (read
from the bag's board_pose stream over its window) divided by their number; the encoder's by
the joints' spread over the window, likewise. The chains of every run are identified from the
nominal model of its configuration, and the residuals in excess of that repeatability give the
ratio of the systematic error to the qualified single-frame sigma (the noise model's shape).

    orthocal systematic --bag BAG [--bag BAG ...] --noise-model noise_model.yaml
                        [--out FILE] [--groups shared|lateral_depth|per_axis]
                        [--trust-data-file]

--out defaults to rewriting --noise-model in place (it must be a noise-model file). A bag
whose metadata.yaml disagrees with its data file is refused (offline.open_bag), unless
--trust-data-file.
"""
import argparse
import sys

import numpy as np

from .. import files
from ..errors import BridgeError, InvalidInputError, OrthocalError
from ..estimate.systematic import GROUPS, estimate, in_situ_covariance
from ..noise.configurations import context
from ..noise.qualify import TOP_KEY, load_noise_model, save_noise_model
from .bag_args import TRUST_HELP, print_checked
from .offline import read_run, samples_from_bag


def bag_samples(bag_path, trust_data_file=False, checked=None):
    """(configuration, chains, X_cam (N, 3), q (N, 3), X_cov (N, 3, 3), encoder_var (N,),
    cov_dof (N,), mechanism) of one run's bag (trust_data_file, checked: offline.open_bag)."""
    store, settings, *_ = samples_from_bag(bag_path, None, trust_data_file=trust_data_file,
                                           checked=checked)
    if len(store) == 0:
        raise InvalidInputError(f"{bag_path}: no sample to estimate from")
    _, _, _, joints, boards, *_ = read_run(bag_path, trust_data_file=trust_data_file)
    bt, bv = boards.t, boards.v[:, :3]
    covs, dofs = [], []
    for s in store.samples:
        win = bv[(bt >= s.t_first) & (bt <= s.t_last)]
        if len(win) < 2:
            raise InvalidInputError(f"{bag_path}: pose {s.index} averaged {len(win)} board "
                                    "pose(s): its repeatability needs at least 2 "
                                    "(samples_per_pose >= 2)")
        c, dof = in_situ_covariance(win)
        covs.append(c)
        dofs.append(dof)
    ev = np.array([float(np.mean(s.q_std ** 2)) / max(s.n, 1) for s in store.samples])
    return (settings.configuration, tuple(settings.chains), store.X_cam, store.q,
            np.array(covs), ev, np.array(dofs), settings.mechanism)


def estimate_from_bags(bags, noise_model, groups="shared", trust_data_file=False,
                       checked=None):
    """SystematicEstimate from one or more runs of the same configuration and chains."""
    parts = [bag_samples(b, trust_data_file, checked) for b in bags]
    configs = {(p[7], p[0], p[1]) for p in parts}
    if len(configs) != 1:
        raise InvalidInputError("the bags are runs of different mechanisms, configurations or "
                                f"chains: {sorted(configs)}; estimate from one kind at a time")
    mechanism, configuration, chains = parts[0][7], parts[0][0], parts[0][1]
    X, q, C, ev, dof = (np.concatenate([p[i] for p in parts]) for i in range(2, 7))
    cfg, s = context(configuration, chains, mechanism)
    floor = cfg.encoder_noise.sigma ** 2 * 1e-6          # a joint spread of exactly 0
    return estimate(cfg.model, X, q, C, np.maximum(ev, floor), noise_model, chains=chains,
                    scaling=s, groups=groups, cov_dof=dof)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="orthocal systematic", description=__doc__.splitlines()[0])
    ap.add_argument("--bag", action="append", required=True, help="calibration run bag folder "
                    "(repeat for several runs of the same configuration)")
    ap.add_argument("--noise-model", required=True, help="qualified noise model (qualify_noise "
                    "output): the repeatability's shape; gets the systematic part")
    ap.add_argument("--out", help="noise-model file to write (default: --noise-model itself)")
    ap.add_argument("--groups", default="shared", choices=tuple(GROUPS),
                    help="which axes share one ratio (default: all)")
    ap.add_argument("--trust-data-file", action="store_true", help=TRUST_HELP)
    a = ap.parse_args(argv)
    checked = []
    try:
        model = load_noise_model(files.input_file(a.noise_model, "--noise-model"))
        files.output_file(a.out or a.noise_model, "--out" if a.out else
                          "--noise-model (rewritten: no --out)", kind=TOP_KEY)
        est = estimate_from_bags(a.bag, model, a.groups, a.trust_data_file, checked)
        part = est.part()
        part.estimate["bags"] = [str(b) for b in a.bag]
        trusted = [c.removeprefix("warning: ") for c in checked if c.startswith("warning: ")]
        if trusted:
            part.estimate["warnings"] = trusted
        out = save_noise_model(a.out or a.noise_model, model.with_(systematic=part))
    except (OrthocalError, BridgeError) as err:
        print_checked("orthocal systematic", checked)
        print(f"orthocal systematic: {err}", file=sys.stderr)
        return 1
    print_checked("orthocal systematic", checked)
    sd = np.sqrt(np.diag(est.theta_cov))
    print(f"{est.n_residuals} residuals ({est.dof} dof) from {len(a.bag)} run(s): RSS "
          f"{est.rss:.4g} m^2, {est.rss_random:.4g} expected from the repeatability "
          f"(excess z = {est.z_no_bias:.2f})")
    for g, t, s_ in zip(est.groups, est.theta, sd):
        axes = ",".join("xyz"[i] for i in g)
        print(f"  axes {axes}: systematic / sigma = {np.sqrt(max(t, 0.0)):.3f} "
              f"(ratio^2 {t:.4f} +- {s_:.4f})")
    print(f"noise model: {out}")
    return 0
