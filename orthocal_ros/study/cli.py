"""`orthocal study`: run the paper reproduction and write report.md, study.json and the PNGs.

`--mechanism NAME` runs the same study on another mechanism (a shipped name or a mechanism
file); the comparison through the vision pipeline is the Orthoglide's only. A mechanism measured
in 6-D (the hexapod) runs its own study instead (study/hexapod.py)."""
import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..records.html_page import markdown_page
from .. import files
from ..errors import InvalidInputError
from ..model.geometry import load_mechanism
from ..model.workspace import measurement_dim
from . import hexapod, vision_compare
from .figures import flatness_figure, pose_sets_figure, qualification_figure
from .paper import DEFAULT_MECHANISM, StudySettings, section5, table1
from .pool import runner
from .report import write_report


def _public(obj):
    """Drop private entries (leading underscore) and make numpy values JSON-able."""
    if isinstance(obj, dict):
        return {k: _public(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_public(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


_WORDS = {7: "seven", 9: "nine"}


def default_out(mechanism):
    """study_out for the Orthoglide (as before), study_out_<name> for another mechanism."""
    name = Path(str(mechanism)).stem
    return "study_out" if str(mechanism) == DEFAULT_MECHANISM else f"study_out_{name}"


def _vision(vision_seeds, vision_runs, vision_first_seed, vision_variants, progress, map_fn):
    """The comparison through the camera pipeline (None without campaigns)."""
    if vision_seeds <= 0:
        return None

    def said(r):
        if progress:
            print("vision campaign " + vision_compare.progress_line(r), flush=True)
    first = int(vision_first_seed)
    return vision_compare.run(range(first, first + int(vision_seeds)), int(vision_runs),
                              vision_variants or vision_compare.DEFAULT_VARIANTS,
                              progress=said, map_fn=map_fn)


def run(out_dir, settings, progress=True, vision_seeds=0, vision_runs=1000, vision_first_seed=0,
        vision_variants=None, jobs=1, scheduler=None):
    """Run the whole study into out_dir; returns the study.json content.

    vision_seeds > 0 adds the comparison of the criteria through the simulated camera over that
    many independent campaigns (seeds vision_first_seed.. ; study/vision_compare), with
    `vision_runs` simulated calibrations per set, for `vision_variants` (default: all of
    vision_compare.DEFAULT_VARIANTS). jobs / scheduler: where the optimizer seeds, their Monte
    Carlo batches and the campaigns run (study/pool.runner: local processes or a Dask scheduler;
    the results are the serial run's).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with runner(jobs, scheduler) as map_fn:
        t1 = table1(settings, progress, map_fn=map_fn)
        s5 = section5(settings, progress)
        vision = _vision(vision_seeds, vision_runs, vision_first_seed, vision_variants, progress,
                         map_fn)
    elapsed = time.perf_counter() - t0

    figs = {}
    for name, rec in t1.items():
        cfg = rec["_cfg"]
        fname = f"fig{1 + int(name)}_configuration{name}.png"
        n = rec["n_poses"]
        chain = "" if settings.mechanism == DEFAULT_MECHANISM else f" ({rec['chain']})"
        pose_sets_figure(
            out / fname,
            f"Configuration {name}: {_WORDS.get(n, n)}-pose sets optimized with C2 and C3{chain}",
            {"C2": rec["C2"]["poses_base_mm"], "C3": rec["C3"]["poses_base_mm"]},
            cfg.model.camera_centre * 1e3,
            candidates_mm=cfg.candidates_base * 1e3,
            cube_mm=tuple(v * 1e3 for v in cfg.model.workspace_box))
        figs[name] = fname
    flatness_figure(out / "flatness.png", s5["_flat_mm"][:, 1:], s5["optimized_mm"],
                    s5["apriori_mm"])
    figs["flatness"] = "flatness.png"
    if vision is not None:
        qualification_figure(out / "vision_sigma.png", vision["qualification"])
        figs["vision_sigma"] = "vision_sigma.png"

    study = {
        "settings": asdict(settings),
        "configurations": {k: {kk: vv for kk, vv in v.items()} for k, v in t1.items()},
        "flatness": s5,
        "figures": figs,
        "elapsed_s": elapsed,
    }
    if vision is not None:
        study["vision"] = vision
    public = _public(study)
    (out / "study.json").write_text(json.dumps(public, indent=2))
    extra = []
    if vision is not None:
        extra = vision_compare.markdown(vision) + [
            "Measured camera accuracy vs distance (campaign 0's qualification): "
            "![sigma](vision_sigma.png)", ""]
    write_report(out / "report.md", public, extra)
    (out / "report.html").write_text(markdown_page((out / "report.md").read_text(), out,
                                                   "orthocal study"), encoding="utf8")
    return public


def main(argv=None):
    ap = argparse.ArgumentParser(prog="orthocal study", description=__doc__)
    ap.add_argument("--out", default=None,
                    help="output folder (default: study_out, study_out_NAME for another "
                         "mechanism)")
    ap.add_argument("--mechanism", default=DEFAULT_MECHANISM,
                    help="a shipped mechanism (orthoglide, delta, linear_delta, hexapod) or a "
                         "mechanism file (default: orthoglide, the paper's)")
    ap.add_argument("--chain", type=int, default=None,
                    help="Table 1's chain, 0-2 (default 0: the Orthoglide's x, a Delta's arm_1)")
    ap.add_argument("--n-seeds", type=int, default=None,
                    help="independent optimizations per criterion (E is reported over them)")
    ap.add_argument("--quick", action="store_true", help="a smaller version (tests, demo)")
    ap.add_argument("--seed", type=int, default=None, help="design and noise seed")
    ap.add_argument("--restarts", type=int, default=None, help="DETMAX restarts per optimization")
    ap.add_argument("--n-sim", type=int, default=None, help="Monte Carlo simulations per set")
    ap.add_argument("--vision-seeds", type=int, default=None,
                    help="independent campaigns (seeds K..K+N-1, K = --vision-first-seed) of "
                         "the comparison through the camera pipeline, ~45 s each (default 20, "
                         "as docs/results.md's claim; 0 with --quick)")
    ap.add_argument("--vision-runs", type=int, default=1000,
                    help="simulated calibrations per pose set in that comparison (default 1000)")
    ap.add_argument("--vision-first-seed", type=int, default=0,
                    help="seed of the first campaign (default 0)")
    ap.add_argument("--vision-variants", nargs="+", default=None, metavar="VARIANT",
                    help="criteria variants to compare (default: "
                         "C2 C3_assumed C3_rep C3_rep_avg C3_sys C3_sys_true C3_los_ell)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="local processes for the optimizer seeds, Monte Carlo batches and "
                         "campaigns (default 1: this process; the results do not change)")
    ap.add_argument("--scheduler", default=None, metavar="ADDR",
                    help="a Dask scheduler (tcp://HOST:PORT) to run them on instead; its workers "
                         "need the same orthocal_ros installed")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error("--jobs must be at least 1")
    settings = StudySettings.quick() if args.quick else StudySettings()
    settings.mechanism = args.mechanism
    for field, value in (("seed", args.seed), ("restarts", args.restarts), ("n_sim", args.n_sim),
                         ("chain", args.chain), ("n_seeds", args.n_seeds)):
        if value is not None:
            setattr(settings, field, value)
    if settings.chain not in (0, 1, 2) or settings.n_seeds < 1:
        ap.error("--chain must be 0, 1 or 2 and --n-seeds at least 1")
    paper = args.mechanism == DEFAULT_MECHANISM
    vision_seeds = (args.vision_seeds if args.vision_seeds is not None
                    else (0 if args.quick or not paper else 20))
    if vision_seeds < 0 or args.vision_runs < 2:
        ap.error("--vision-seeds must be >= 0 and --vision-runs >= 2")
    if vision_seeds > 0 and not paper:
        ap.error("the comparison through the vision pipeline is the Orthoglide's: use "
                 "--vision-seeds 0 with --mechanism")
    out = args.out or default_out(args.mechanism)
    if args.vision_variants:
        known = vision_compare.VARIANTS
        bad = [v for v in args.vision_variants if v not in known]
        if bad:
            ap.error(f"unknown --vision-variants {' '.join(bad)}: use some of {' '.join(known)}")
    try:                                       # before minutes of work, not after them
        files.output_folder(out, "--out")
    except files.PathArgumentError as err:
        print(f"orthocal study: {err}", file=sys.stderr)
        return 1
    if measurement_dim(load_mechanism(args.mechanism)) == 6:   # board poses: study/hexapod.py
        return hexapod.run(out, settings)
    try:
        study = run(out, settings, vision_seeds=vision_seeds, vision_runs=args.vision_runs,
                    vision_first_seed=args.vision_first_seed,
                    vision_variants=args.vision_variants, jobs=args.jobs,
                    scheduler=args.scheduler)
    except InvalidInputError as err:          # no scheduler at the address
        print(f"orthocal study: {err}", file=sys.stderr)
        return 1
    c = study["configurations"]
    for name in ("1", "2"):
        r = c[name]
        u = r["unit"]
        print(f"configuration {name}: C3 set vs C2 set: C3 {r['C3']['C3']:.1f} vs "
              f"{r['C2']['C3']:.1f} {u}, E {r['C3']['E']:.2f} vs {r['C2']['E']:.2f} {u} "
              f"(E {100 * r['E_reduction']:+.0f} % lower with C3)")
        p = r["seed_stats"]["C3-C2"]
        if p["n"] > 1:
            print(f"  over {p['n']} optimizer seeds: E(C3)/E(C2) - 1 = {100 * p['rel_mean']:+.1f} "
                  f"% (95 % t {100 * p['rel_low']:+.1f} .. {100 * p['rel_high']:+.1f} %), C3 "
                  f"lower in {p['wins']}")
    f = study["flatness"]
    print(f"flatness: a priori {f['apriori_mm']:.3f} mm -> optimized set "
          f"{f['optimized_mm']:.3f} mm; random 18-sets {f['random_mean_mm']:.3f} +/- "
          f"{f['random_std_mm']:.3f} mm")
    print(f"report: {Path(out) / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
