"""`orthocal history`: a robot's calibrations, validations and monitoring sessions, from
data_root/orthocal.db (records/history.py), as a table or one quantity over time.

    orthocal history [--robot ID] [--db PATH] [--kind KIND]
    orthocal history --plot rms|residual|CHAIN.PARAM --out FILE.png [--robot ID] [--db PATH]

--plot rms: the validated positioning error RMS (mm) of each validation; residual: each
calibration's residual RMS; CHAIN.PARAM (x_axis.L, arm_1.La, ...): that identified parameter
of each done calibration (mm, or degrees for angles). A drift alarm of a monitoring session
is a red vertical line. Reads the database read-only: a running calibrator is never blocked.
"""
import argparse
import sys
from datetime import datetime

import numpy as np

from .. import files
from ..errors import OrthocalError
from ..model.mechanism import ANGLES
from . import history
from .history import HistoryError


def _numbers(r):
    """The row's key numbers, as text."""
    n = f"{r['n_samples']} samples" if r["n_samples"] is not None else ""
    if r["kind"] == "calibration" and r["residual_rms"] is not None:
        unit, f = ("mrad", 1e3) if r["residual_unit"] == "rad" else ("mm", 1e3)
        return f"residual RMS {r['residual_rms'] * f:.4f} {unit}, {n}"
    if r["kind"] == "validation" and r["validated_rms_m"] is not None:
        return (f"validated RMS {r['validated_rms_m'] * 1e3:.4f} mm, max "
                f"{r['validated_max_m'] * 1e3:.4f} mm, {r['n_samples']} poses")
    if r["kind"] == "monitoring":
        alarm = (f"DRIFT at sample {r['first_alarm']}" if r["drifting"] else "no drift")
        return f"{alarm}, {n}"
    return n


def _when(t):
    return datetime.fromtimestamp(t).strftime("%Y-%m-%d %H:%M:%S")


def table(rows):
    """The rows as aligned text lines (oldest first)."""
    head = ("id", "time", "robot", "kind", "run", "state", "numbers", "result")
    body = [(str(r["id"]), _when(r["time_s"]), r["robot_id"], r["kind"], r["run"], r["state"],
             _numbers(r), r["result_path"]) for r in rows]
    widths = [max(len(x[i]) for x in [head] + body) for i in range(len(head) - 1)]
    return ["  ".join(c.ljust(w) for c, w in zip(x, widths)) + "  " + x[-1]
            for x in [head] + body]


def _quantity(what):
    """(row test, row value in display units, axis label) of `what` (module doc)."""
    if what == "rms":
        return (lambda r: r["kind"] == "validation" and r["state"] == "validated"
                and r["validated_rms_m"] is not None,
                lambda r: r["validated_rms_m"] * 1e3, "validated RMS error (mm)")
    if what == "residual":
        return (lambda r: r["kind"] == "calibration" and r["residual_rms"] is not None,
                lambda r: r["residual_rms"] * 1e3, "residual RMS (mm; mrad: revolute joints)")
    chain, _, name = what.partition(".")
    f, unit = (np.degrees(1), "deg") if name in ANGLES else (1e3, "mm")

    def params(r):
        return (history.parameters_of(r) or {}).get(chain) or {}
    return (lambda r: r["kind"] == "calibration" and r["state"] == "done" and name in params(r),
            lambda r: params(r)[name] * f, f"{what} ({unit})")


def series(rows, what):
    """({robot: (times [s], values)}, label) of `what`; HistoryError when no row has it
    (naming what there is)."""
    test, value, label = _quantity(what)
    out = {}
    for r in rows:
        if test(r):
            t, v = out.setdefault(r["robot_id"], ([], []))
            t.append(r["time_s"])
            v.append(value(r))
    if not out:
        known = sorted({f"{c}.{n}" for r in rows if r["kind"] == "calibration"
                        for c, vals in (history.parameters_of(r) or {}).items() for n in vals})
        raise HistoryError(f"nothing to plot for {what!r}: plot rms, residual or one of "
                           f"{', '.join(known) or '(no calibration recorded)'}")
    return out, label


def plot(rows, what, out):
    """A PNG of `what` over time, one line per robot, drift alarms as red lines."""
    import matplotlib                              # only here: listing never loads it
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt                # after the backend is chosen
    data, label = series(rows, what)
    fig, ax = plt.subplots(figsize=(7.5, 4.0))
    for robot, (t, v) in data.items():
        ax.plot([datetime.fromtimestamp(x) for x in t], v, "o-", label=robot)
    alarms = [r for r in rows if r["kind"] == "monitoring" and r["drifting"]]
    for k, r in enumerate(alarms):
        ax.axvline(datetime.fromtimestamp(r["time_s"]), color="tab:red", ls="--", lw=1,
                   label="drift alarm" if k == 0 else None)
    ax.set_ylabel(label)
    ax.set_title(f"calibration history: {what}")
    ax.legend(fontsize=8)
    fig.autofmt_xdate()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return sum(len(t) for t, _ in data.values())


def main(argv=None):
    ap = argparse.ArgumentParser(prog="orthocal history", description=__doc__.splitlines()[0])
    ap.add_argument("--robot", help="only this robot_id (default: every robot)")
    ap.add_argument("--db", default=history.DB_NAME,
                    help="the history database (default: ./orthocal.db, the data root's)")
    ap.add_argument("--kind", choices=sorted(set(history.KINDS.values())))
    ap.add_argument("--plot", metavar="WHAT", help="rms, residual or CHAIN.PARAM over time")
    ap.add_argument("--out", metavar="FILE.png", help="the plot's file (with --plot)")
    a = ap.parse_args(argv)
    if bool(a.plot) != bool(a.out):
        print("orthocal history: --plot and --out go together", file=sys.stderr)
        return 2
    try:
        if a.plot:
            files.output_file(a.out, "--out")
        files.input_file(a.db, "--db", missing_ok=True)     # missing: history.rows says why
        rows = history.rows(a.db, a.robot, a.kind)
        if a.plot:
            n = plot(rows, a.plot, a.out)
            print(f"{a.out}: {a.plot} of {n} runs")
            return 0
    except (HistoryError, OrthocalError, OSError) as err:
        print(f"orthocal history: {err}", file=sys.stderr)
        return 1
    if not rows:
        print(f"no runs recorded{f' for robot {a.robot}' if a.robot else ''} in {a.db}")
        return 0
    print("\n".join(table(rows)))
    return 0
