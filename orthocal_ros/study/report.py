"""report.md of the study: our numbers beside the paper's, and what differs and why.

The paper's numbers are the Orthoglide's: another mechanism's report has no paper columns and
says only what its own numbers show."""

# paper Table 1: (C2 value, C3 value, E mm) of the set optimized with each criterion
PAPER_TABLE1 = {
    "1": {"C2": (172, 192, 3.6), "C3": (172, 192, 3.6)},
    "2": {"C2": (15.9, 110, 2.2), "C3": (16, 77, 1.3)},
}
PAPER_DISTANCE_CONFIG2 = {"C2": 570, "C3": 526}
PAPER_TABLE2 = {"x_axis": 312, "y_axis": 286, "z_axis": 366}
PAPER_FLATNESS = {"apriori": 0.23, "optimized": 0.08, "random_mean": 0.10, "random_std": 0.02}


def _verdicts(c):
    v1, v2 = c["1"], c["2"]
    lines = []
    e1 = abs(v1["C3"]["E"] - v1["C2"]["E"]) / max(v1["C2"]["E"], v1["C3"]["E"])
    lines.append(
        f"- Configuration 1: the C2- and C3-optimized sets are "
        f"{'identical' if v1['same_sets'] else 'different'}; their E differ by {100 * e1:.1f} % "
        f"({'<' if e1 < 0.15 else '>='} 15 %). Paper: identical sets, equal E.")
    closer = v2["C3"]["mean_camera_distance_mm"] < v2["C2"]["mean_camera_distance_mm"]
    lines.append(
        f"- Configuration 2: the C3-optimized set has a {100 * v2['C3_reduction']:.0f} % lower C3 "
        f"(paper: 30 %), a {100 * v2['E_reduction']:.0f} % lower E (paper: 41 %), and lies "
        f"{'closer to' if closer else 'farther from'}"
        f" the camera: {v2['C3']['mean_camera_distance_mm']:.0f} mm vs "
        f"{v2['C2']['mean_camera_distance_mm']:.0f} mm (paper: 526 vs 570 mm).")
    return lines


def _interval(x, digits=2, scale=1.0, unit=""):
    return (f"{scale * x['mean']:+.{digits}f}{unit} [{scale * x['low']:+.{digits}f}, "
            f"{scale * x['high']:+.{digits}f}]")


def seed_lines(c, u="mm"):
    """E over the independent optimizations (95 % t intervals) and the paired C3-C2 test."""
    L = ["## E over the independent optimizations (optimizer seeds)", "",
         f"| configuration | criterion | E mean ({u}) | 95 % t interval | min-max | seeds |",
         "|---|---|---|---|---|---|"]
    for name in ("1", "2"):
        st = c[name]["seed_stats"]
        for crit in ("C2", "C3"):
            e = st[crit]
            L.append(f"| {name} | {crit} | {e['E_mean']:.2f} | {e['E_low']:.2f}-{e['E_high']:.2f} "
                     f"| {e['E_min']:.2f}-{e['E_max']:.2f} | {e['n']} |")
    L += ["", "| configuration | E(C3 set) / E(C2 set) - 1, mean [95 % t] | C3 lower in | "
          "per seed significantly lower / higher (z, p < 0.05) | same set |",
          "|---|---|---|---|---|"]
    for name in ("1", "2"):
        p = c[name]["seed_stats"]["C3-C2"]
        rel = {"mean": p["rel_mean"], "low": p["rel_low"], "high": p["rel_high"]}
        L.append(f"| {name} | {_interval(rel, 1, 100, ' %')} | {p['wins']} of {p['n']} | "
                 f"{p['significant_lower']} / {p['significant_higher']} | {p['same_set']} |")
    L += ["", "Seed k's C3 set is paired with seed k's C2 set; every set is simulated on the same "
          "noise draws (common random numbers), so the per-seed z test is on the run-by-run "
          "differences (study/paired_stats.py).", ""]
    return L


def _generic_verdicts(c):
    lines, u = [], c["1"].get("unit", "mm")
    for name in ("1", "2"):
        p = c[name]["seed_stats"]["C3-C2"]
        if p["n"] < 2:
            verdict = "one seed: no interval"
        elif p["rel_high"] < 0:
            verdict = "C3 beats C2"
        elif p["rel_low"] > 0:
            verdict = "C2 beats C3"
        else:
            verdict = "no difference shown"
        r = c[name]
        lines.append(
            f"- Configuration {name}: E of the C3-optimized sets "
            f"{100 * p['rel_mean']:+.0f} % relative to the C2 ones (95 % t interval "
            f"{100 * p['rel_low']:+.0f} .. {100 * p['rel_high']:+.0f} %, {p['n']} seeds, lower in "
            f"{p['wins']}): {verdict}. Best sets: C3 {r['C3']['C3']:.1f} vs "
            f"{r['C2']['C3']:.1f} {u}, "
            f"E {r['C3']['E']:.2f} vs {r['C2']['E']:.2f} {u}, mean camera distance "
            f"{r['C3']['mean_camera_distance_mm']:.0f} vs {r['C2']['mean_camera_distance_mm']:.0f}"
            " mm.")
    return lines


def _paper_differences(c):
    return [
        "## Where the numbers differ from the paper, and why", "",
        "- Absolute C2 and C3 values depend on the parameter scaling and on the units of "
        "eq. 14; the paper does not give its scaling factors, so only the ratios between "
        "criteria and sets are comparable. Ours: extremal scaling s_k = max over the "
        "configuration's candidate grid of |dq/dxi_k| at the nominal model.",
        "- Configuration 2's noise range: keeping the 5x distance slope and starting at "
        f"0.18 mm, sigma_xy reaches {c['2']['sigma_xy_range_mm'][1]:.2f} mm at the farthest "
        "candidate, not the paper's 0.40 mm: the paper's figure cannot hold over a "
        "singularity-bounded volume, which spans far more than 150 mm of camera distance.",
        "- The workspace of configuration 2 keeps a margin to the serial singularities "
        "(leg/actuator angle at most 75 deg) and leaves out the parallel singularities on the "
        "(-,-,-) diagonal; the paper does not state its margin.",
        "- The simulated robot's geometry error (2 mm, 1 deg, seeded) is ours; the a-priori "
        "flatness therefore differs from the prototype's 0.23 mm.",
        "- E is a Monte Carlo mean, so it carries a standard error of about "
        "E_sd / sqrt(n_sim); the sets are compared on common random numbers (the same noise "
        "draws).", ""]


def write_report(path, s, extra_sections=()):
    c, f, st = s["configurations"], s["flatness"], s["settings"]
    paper = st.get("mechanism", "orthoglide") == "orthoglide"
    u = c["1"].get("unit", "mm")
    n7, n18 = c["1"].get("n_poses", 7), f.get("n_poses", 18)
    if paper:
        L = ["# orthocal study: reproduction of the pose-selection paper", ""]
    else:
        L = [f"# orthocal study, mechanism {st['mechanism']}: the pose-selection paper's study "
             f"(Table 1 on chain {c['1']['chain']}, {n7}-pose sets)", ""]
    L += [f"Settings: each criterion optimized {st['n_seeds']} times independently (seeds "
          f"{st['seed']}..{st['seed'] + st['n_seeds'] - 1}), each time {st['restarts']} DETMAX "
          f"restarts, a Fedorov-exchange polish and {st['rounds']} iterated-local-search rounds; "
          f"the best set is kept. {st['n_sim']} Monte Carlo simulations per pose set, "
          f"configuration-2 grid spacing {1e3 * st['config2_spacing']:.0f} mm. "
          f"Run time {s['elapsed_s']:.0f} s.", ""]
    said = (" (paper: 0.23 -> 0.08 mm; random 0.10 +/- 0.02 mm). " if paper else ". ")
    L += ["## Findings", ""] + (_verdicts(c) if paper else _generic_verdicts(c)) + [
        f"- Flatness (sec. 5.3): a-priori model {f['apriori_mm']:.3f} mm -> calibrated with the "
        f"{n18} "
        f"measured poses closest to the C3 optimum {f['optimized_mm']:.3f} +/- "
        f"{f['optimized_std_mm']:.3f} mm; with random {n18}-sets {f['random_mean_mm']:.3f} +/- "
        f"{f['random_std_mm']:.3f} mm{said}The "
        f"optimized set gives a better flatness than a random set in "
        f"{100 * f['optimized_better_than_random_fraction']:.0f} % of the (campaign, random set) "
        "pairs.", ""]

    L += ["## Table 1: pose optimization, criteria values", "",
          f"| configuration | optimized with | C1 | C2 | C3 ({u}) | E ({u}) | E sd ({u}) | "
          "mean camera distance (mm) |" + (" paper C2 / C3 / E |" if paper else ""),
          "|---|---|---|---|---|---|---|---|" + ("---|" if paper else "")]
    for name in ("1", "2"):
        for crit in ("C2", "C3"):
            r = c[name][crit]
            p = PAPER_TABLE1[name][crit]
            L.append(f"| {name} | {crit} | {r['C1']:.1f} | {r['C2']:.1f} | {r['C3']:.1f} | "
                     f"{r['E']:.2f} | {r['E_std']:.2f} | {r['mean_camera_distance_mm']:.0f} | "
                     + (f"{p[0]} / {p[1]} / {p[2]} |" if paper else ""))
    L += ["", "E = mean over the simulations of ||eta_identified - eta_true|| with the scaled "
          f"parameters eta = s * xi (extremal scaling, {u} of joint effect); C3 is in {u} "
          "because its noise bound ||d eps||_sup (eq. 14) is.", ""]
    L += seed_lines(c, u)
    for name in ("1", "2"):
        r = c[name]
        L += [f"### Configuration {name}", "",
              f"- {r['description']}; {r['n_candidates']} candidate poses; camera distance "
              f"{r['camera_distance_range_mm'][0]:.0f}-{r['camera_distance_range_mm'][1]:.0f} mm; "
              f"sigma_xy {r['sigma_xy_range_mm'][0]:.3f}-{r['sigma_xy_range_mm'][1]:.3f} mm "
              "(sigma_z twice that).",
              f"- C2-optimized poses (mm): {r['C2']['poses_base_mm']}",
              f"- C3-optimized poses (mm): {r['C3']['poses_base_mm']}",
              f"- Figure: ![configuration {name}]({s['figures'][name]})", ""]

    chains = f.get("chains", ["x_axis", "y_axis", "z_axis"])
    L += [f"## Table 2: {'eighteen' if n18 == 18 else n18}-pose set for the three chains "
          f"(C3, {u})", "",
          f"| chain | optimized on the grid | {n18} closest of the 50 measured | "
          f"mean of random {n18}-sets |" + (" paper |" if paper else ""),
          "|---|---|---|---|" + ("---|" if paper else "")]
    for ch in chains:
        L.append(f"| {ch} | {f['table2_C3_mm'][ch]:.1f} | {f['table2_C3_closest_mm'][ch]:.1f} | "
                 f"{f['random_sets_C3_mm_mean'][ch]:.1f} |"
                 + (f" {PAPER_TABLE2[ch]} |" if paper else ""))
    L += ["", f"Flatness over {f['n_campaigns']} simulated measurement campaigns of the "
          f"{len(f['pool_poses_base_mm'])} poses ({f['n_random_sets']} random {n18}-sets each), "
          f"{f['n_plane_points']} plane points: ![flatness]({s['figures']['flatness']})", ""]
    if paper:
        L += _paper_differences(c)
    L += list(extra_sections)
    path.write_text("\n".join(L) + "\n")
