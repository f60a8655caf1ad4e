"""The report's figures as PNG bytes (matplotlib's Agg backend: no display needed)."""
import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402,F401  (drift_figure's integer window axis)
import numpy as np  # noqa: E402


def _png(fig):
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def residuals_figure(residuals, unit_name, factor):
    """Residuals eps_i of eq. 1 at the solution, per pose (x) and chain (one bar group each).
    residuals: {chain: [N values, SI]}."""
    fig, ax = plt.subplots(figsize=(8, 3.6))
    names = list(residuals)
    width = 0.8 / max(len(names), 1)
    for k, c in enumerate(names):
        r = np.asarray(residuals[c], float) * factor
        ax.bar(np.arange(len(r)) + (k - (len(names) - 1) / 2) * width, r, width, label=c)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("pose (sample order)")
    ax.set_ylabel(f"residual ({unit_name})")
    ax.set_title("Identification residuals per pose and chain (eq. 1)")
    ax.legend(fontsize=8)
    return _png(fig)


def parameter_figure(rows):
    """Identified minus a-priori value per parameter with its 95 % interval, in display units.
    rows: [(label, delta, half_width)]; one marker each."""
    fig, ax = plt.subplots(figsize=(8, 0.28 * len(rows) + 1.2))
    y = np.arange(len(rows))[::-1]
    d = np.array([r[1] for r in rows], float)
    h = np.array([r[2] for r in rows], float)
    ax.errorbar(d, y, xerr=np.where(np.isfinite(h), h, 0), fmt="o", ms=4, capsize=3)
    ax.axvline(0, color="k", lw=0.6)
    ax.set_yticks(y, [r[0] for r in rows], fontsize=7)
    ax.set_xlabel("identified - a priori (mm or deg), with the 95 % interval")
    ax.set_title("Parameters: change from the a-priori model")
    return _png(fig)


def validation_figure(errors_mm, half_mm):
    """Positioning error per held-out pose and axis (mm) with the camera's 95 % interval
    of each measured component. errors_mm, half_mm: (N, 3)."""
    e, h = np.asarray(errors_mm, float), np.asarray(half_mm, float)
    fig, ax = plt.subplots(figsize=(8, 3.6))
    x = np.arange(len(e))
    for k, axis in enumerate("xyz"):
        ax.errorbar(x + (k - 1) * 0.22, e[:, k], yerr=h[:, k], fmt="o", ms=4, capsize=2,
                    label=axis)
    ax.plot(x, np.linalg.norm(e, axis=1), "k_", ms=12, label="|e|")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("held-out pose")
    ax.set_ylabel("error (mm)")
    ax.set_title("Positioning error per pose and axis (measured - commanded)")
    ax.legend(fontsize=8, ncol=4)
    return _png(fig)


def drift_figure(statistics, thresholds, alarms):
    """The windowed chi-square statistic T of each window against its threshold, alarms red."""
    T, thr = np.asarray(statistics, float), np.asarray(thresholds, float)
    a = np.asarray(alarms, bool)
    x = np.arange(1, len(T) + 1)
    fig, ax = plt.subplots(figsize=(8, 3.4))
    ax.plot(x, thr, "k--", lw=1, label="threshold chi2_k(1 - alpha)")
    ax.plot(x[~a], T[~a], "o", color="tab:blue", label="window, no alarm")
    ax.plot(x[a], T[a], "o", color="tab:red", label="window, alarm")
    if np.all(T > 0) and np.all(thr > 0):
        ax.set_yscale("log")
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_xlabel("window")
    ax.set_ylabel("statistic T")
    ax.set_title("Drift test per window")
    ax.legend(fontsize=8)
    return _png(fig)
