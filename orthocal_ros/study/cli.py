"""`orthocal study`: run the paper reproduction and write report.md, study.json and the PNGs."""
import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .figures import flatness_figure, pose_sets_figure, qualification_figure
from .paper import StudySettings, section5, table1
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


def run(out_dir, settings, progress=True, vision_runs=0):
    """Run the whole study into out_dir; returns the study.json content.

    vision_runs > 0 adds issue 4's comparison through the simulated camera (study/vision_compare).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    t1 = table1(settings, progress)
    s5 = section5(settings, progress)
    vision = None
    if vision_runs > 0:
        from . import vision_compare
        vision = vision_compare.run(n_runs=vision_runs, seed=settings.seed)
    elapsed = time.perf_counter() - t0

    figs = {}
    for name, rec in t1.items():
        cfg = rec["_cfg"]
        fname = f"fig{1 + int(name)}_configuration{name}.png"
        pose_sets_figure(
            out / fname,
            f"Configuration {name}: seven-pose sets optimized with C2 and C3",
            {"C2": rec["C2"]["poses_base_mm"], "C3": rec["C3"]["poses_base_mm"]},
            cfg.model.camera_centre * 1e3,
            candidates_mm=cfg.candidates_base * 1e3,
            cube_mm=tuple(v * 1e3 for v in cfg.model.workspace_box))
        figs[name] = fname
    flatness_figure(out / "flatness.png", s5["_flat_mm"][:, 1:], s5["optimized_mm"], s5["apriori_mm"])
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
        from .vision_compare import markdown
        extra = markdown(vision) + [
            "Measured camera accuracy vs distance (qualification): ![sigma](vision_sigma.png)", ""]
    write_report(out / "report.md", public, extra)
    return public


def main(argv=None):
    ap = argparse.ArgumentParser(prog="orthocal study", description=__doc__)
    ap.add_argument("--out", default="study_out", help="output folder (default: study_out)")
    ap.add_argument("--quick", action="store_true", help="a smaller version (tests, demo)")
    ap.add_argument("--seed", type=int, default=None, help="design and noise seed")
    ap.add_argument("--restarts", type=int, default=None, help="DETMAX restarts per optimization")
    ap.add_argument("--n-sim", type=int, default=None, help="Monte Carlo simulations per set")
    ap.add_argument("--vision-runs", type=int, default=None,
                    help="simulated calibrations through the camera pipeline for the vision "
                         "comparison (default 200, 0 with --quick)")
    args = ap.parse_args(argv)
    settings = StudySettings.quick() if args.quick else StudySettings()
    for field, value in (("seed", args.seed), ("restarts", args.restarts), ("n_sim", args.n_sim)):
        if value is not None:
            setattr(settings, field, value)
    vision_runs = args.vision_runs if args.vision_runs is not None else (0 if args.quick else 200)
    study = run(args.out, settings, vision_runs=vision_runs)
    c = study["configurations"]
    for name in ("1", "2"):
        r = c[name]
        print(f"configuration {name}: C3 set vs C2 set: C3 {r['C3']['C3']:.1f} vs {r['C2']['C3']:.1f} mm, "
              f"E {r['C3']['E']:.2f} vs {r['C2']['E']:.2f} mm "
              f"(E {100 * r['E_reduction']:+.0f} % lower with C3)")
    f = study["flatness"]
    print(f"flatness: a priori {f['apriori_mm']:.3f} mm -> optimized set {f['optimized_mm']:.3f} mm; "
          f"random 18-sets {f['random_mean_mm']:.3f} +/- {f['random_std_mm']:.3f} mm")
    print(f"report: {Path(args.out) / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
