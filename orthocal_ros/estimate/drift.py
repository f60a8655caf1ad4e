"""Drift monitoring: is the calibrated model still right? A windowed chi-square test.

While the robot works, each pose the camera sees gives the inverse-model residuals of eq. 1 at
the calibrated parameters xi_hat, r = q - q_c(X, xi_hat) (one per chain). To first order
    r = B (xi - xi_hat) - A n_X + n_q,     B = dq/dxi (c x cp), A = dq/dX (c x 3),
so r carries both the calibration's own error delta = xi - xi_hat ~ N(0, C) (the same in every
observation: the residuals of a well-calibrated robot are *not* white noise about zero) and any
later drift d. The monitor therefore tracks delta as a static state (a Kalman filter on
constant parameters, information form): per window of n observations (non-overlapping)
    N = sum_i B_i^T R_i^-1 B_i,    g = sum_i B_i^T R_i^-1 r_i
(R_i the residual covariance of the noise model: sigma_q^2 I + A Sigma_X A^T, the camera noise
shared by the chains). With the prior delta ~ N(m, P) (m = 0, P = C at the start) and no drift,
the innovation v = g - N m ~ N(0, S), S = N + N P N, so
    T = v^T S^+ v ~ chi-square(k),  k = rank(S)
and the alarm is T > chi2_k(1 - alpha): exactly alpha false alarms per window (linear-Gaussian
model), at most K alpha over K windows (union bound; windows share the prior's error, so they
are not independent). Windows without alarm update the prior (P^-1 += N, m accordingly) during
the first `baseline_windows` windows, then the prior is frozen: learning the calibration's own
error sharpens the test (and the attribution) from C towards the sensor's noise floor, while a
frozen prior keeps a slow (thermal) ramp from being absorbed into it. A drift d gives a
non-central chi-square of non-centrality lambda = d^T N S^+ N d, hence the per-window power and
the detection delay (`predicted_power`, `predicted_delay`).

Attribution: each parameter k alone, g = N e_k a + noise of covariance N + N C N: the
generalized least-squares size a_k = (N e_k)^T S^+ g / (N e_k)^T S^+ N e_k and its z-score
a_k sqrt((N e_k)^T S^+ N e_k) (the likelihood-ratio test of "only parameter k drifted"), ranked
by |z|. The size of the drift in metres is the workspace RMS positioning change of the
top suspect (online.positioning_jacobian).
"""
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from ..errors import InvalidInputError, require_finite
from ..model.mechanism import parameter_names
from ..model.workspace import measurement_dim
from .online import residual_covariance, workspace_metric

DEFAULT_WINDOW = 20
DEFAULT_ALPHA = 1e-4          # false alarms per window
DEFAULT_BASELINE = 5          # windows learned into the prior before it is frozen
_RANK_RTOL = 1e-10


@dataclass
class DriftStatus:
    """One window's test. `alarm`: this window rejects the model; `drifting` (latched at the
    first alarm) -> WARN, recalibrate. suspects: (name, size SI, z) by |z|, from every window
    since the alarm."""

    alarm: bool
    statistic: float
    threshold: float
    dof: int
    alpha: float
    n_obs: int
    suspects: list = field(default_factory=list)
    size_m: float = float("nan")      # workspace RMS positioning change of the top suspect
    message: str = ""
    drifting: bool = False            # latched since the first alarm (evidence accumulates)


def _window_terms(model, X_cam, q, camera_noise, encoder_noise):
    """(N (cp, cp), g (cp,)) of a window: X_cam (n, 3), q (n, c) measured."""
    qc, B, A = model.jacobians(X_cam)                               # (n, c), (n, c, p), (n, c, 3)
    if not (np.all(np.isfinite(qc)) and np.all(np.isfinite(B)) and np.all(np.isfinite(A))):
        raise InvalidInputError("an observed pose is unreachable or singular for the "
                                "calibrated model: drop it or recalibrate")
    n, c, p = B.shape
    Rinv = np.linalg.inv(residual_covariance(X_cam, A, camera_noise, encoder_noise))
    Bf = np.zeros((n, c, c * p))
    for j in range(c):
        Bf[:, j, j * p:(j + 1) * p] = B[:, j]
    r = q - qc
    N = np.einsum("nji,njk,nkl->il", Bf, Rinv, Bf)
    g = np.einsum("nji,njk,nk->i", Bf, Rinv, r)
    return N, g


def _pinv_rank(S):
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    keep = w > _RANK_RTOL * w.max()
    return (V[:, keep] / w[keep]) @ V[:, keep].T, int(keep.sum())


class DriftMonitor:
    """Feed observations (X_cam, q) with `observe`; every `window` of them it returns a
    DriftStatus (else None).

    model       the calibrated mechanism (xi_hat)
    covariance  (cp, cp) of xi_hat (online.parameter_covariance at the calibration poses)
    alpha       false-alarm probability per window
    workspace_cam  optional workspace sample for the drift size in metres
    """

    def __init__(self, model, covariance, camera_noise, encoder_noise, window=DEFAULT_WINDOW,
                 alpha=DEFAULT_ALPHA, workspace_cam=None, baseline_windows=DEFAULT_BASELINE):
        self.model, self.camera_noise, self.encoder_noise = model, camera_noise, encoder_noise
        C = require_finite("parameter covariance", covariance)
        cp = int(np.size(model.params))
        if C.shape != (cp, cp):
            raise InvalidInputError(f"covariance has shape {C.shape}; give ({cp}, {cp}) "
                                    "(online.parameter_covariance)")
        if int(window) < 1 or not 0.0 < alpha < 1.0:
            raise InvalidInputError("window must be >= 1 observation and alpha in (0, 1)")
        self.window, self.alpha = int(window), float(alpha)
        self.baseline_windows = int(baseline_windows)
        self.names = parameter_names(model)
        self.M = None if workspace_cam is None else workspace_metric(model, workspace_cam)[1]
        self.P = 0.5 * (C + C.T)                 # prior covariance of delta = xi - xi_hat
        self.info = np.linalg.inv(self.P)        # its information P^-1
        self.m = np.zeros(cp)                    # prior mean of delta
        self.learned = 0                         # windows absorbed into the prior
        self.drifting = False                    # latched at the first alarm
        self.drift_windows = 0
        self._acc_N, self._acc_v = np.zeros((cp, cp)), np.zeros(cp)
        self._X, self._q = [], []
        self.history = []

    def observe(self, X_cam, q):
        """Add one observation (board position, camera frame; joint values of every chain)."""
        self._X.append(require_finite("observed pose", X_cam).reshape(
            measurement_dim(self.model)))
        self._q.append(require_finite("observed joints", q).reshape(-1))
        if len(self._X) < self.window:
            return None
        status = self.test(np.array(self._X), np.array(self._q))
        self._X, self._q = [], []
        self.history.append(status)
        return status

    def test(self, X_cam, q):
        """The window test on observations X_cam (n, 3), q (n, c); a window without alarm is
        learned into the prior while fewer than baseline_windows are."""
        N, g = _window_terms(self.model, np.atleast_2d(X_cam), np.atleast_2d(q),
                             self.camera_noise, self.encoder_noise)
        v = g - N @ self.m                                          # innovation
        Sg = N + N @ self.P @ N
        Sinv, k = _pinv_rank(Sg)
        T = float(v @ Sinv @ v)
        thr = float(stats.chi2.isf(self.alpha, k))
        alarm = T > thr
        if not alarm and self.learned < self.baseline_windows:
            info = self.info + N
            self.m = np.linalg.solve(info, self.info @ self.m + g)
            self.info, self.P = info, np.linalg.inv(info)
            self.learned += 1
        if alarm or self.drifting:              # latch: the evidence on the drift accumulates
            self.drifting = True
            self._acc_N = self._acc_N + N
            self._acc_v = self._acc_v + v
            self.drift_windows += 1
            suspects, size_m = self._attribute(self._acc_N, self._acc_v)
        else:
            suspects, size_m = self._attribute(N, v)
        msg = (f"chi2 {T:.1f} {'>' if alarm else '<='} {thr:.1f} ({k} dof, false alarm "
               f"{self.alpha:g}/window)")
        if self.drifting:
            name, sz, zz = suspects[0]
            msg = (f"WARN: the model drifted ({msg}; {self.drift_windows} window(s) since the "
                   f"alarm); most likely {name} by {sz:.3g} (z {zz:.1f})"
                   + (f", {size_m * 1e3:.3g} mm RMS over the workspace" if self.M is not None
                      else "") + "; recalibrate")
        return DriftStatus(alarm, T, thr, k, self.alpha, len(X_cam), suspects, size_m, msg,
                           self.drifting)

    def _attribute(self, N, v):
        """Suspects (name, size, z) by |z| and the top one's workspace RMS effect [m]: each
        parameter alone, v = N e_k a + noise (Cov N + N P N), GLS fit of a and its z (the
        likelihood-ratio test of "only parameter k drifted")."""
        Sinv, _ = _pinv_rank(N + N @ self.P @ N)
        F = Sinv @ N                                                # (cp, cp): column k
        info = np.einsum("ik,ik->k", N, F)                          # (N e_k)^T S^+ (N e_k)
        with np.errstate(invalid="ignore", divide="ignore"):
            size = (F.T @ v) / info
            z = (F.T @ v) / np.sqrt(info)
        z, size = np.nan_to_num(z), np.nan_to_num(size)
        order = np.argsort(-np.abs(z))
        suspects = [(self.names[i], float(size[i]), float(z[i])) for i in order[:5]]
        size_m = float("nan")
        if self.M is not None:
            i = order[0]
            size_m = float(np.sqrt(np.mean(np.sum((self.M[:, :, i] * size[i]) ** 2, -1))))
        return suspects, size_m

    def predicted_power(self, drift, X_cam):
        """(probability that one window at poses X_cam (n, 3) alarms, non-centrality) for a drift
        (c, p) of the true parameters, with the current prior (non-central chi-square)."""
        d = np.asarray(drift, float).ravel()
        N, _ = _window_terms(self.model, np.atleast_2d(X_cam),
                             self.model.inverse(np.atleast_2d(X_cam)), self.camera_noise,
                             self.encoder_noise)
        Sinv, k = _pinv_rank(N + N @ self.P @ N)
        lam = float(d @ N @ Sinv @ N @ d)
        return float(stats.ncx2.sf(stats.chi2.isf(self.alpha, k), k, lam)), lam


def predicted_delay(power, window, quantile=0.99):
    """Observations until the alarm, at `quantile`, for a drift present from a window start:
    windows fail independently with probability 1 - power (approximately: they share the
    calibration error), so the alarm comes at window ceil(log(1 - quantile) / log(1 - power))."""
    if power >= 1.0:
        return int(window)
    if power <= 0.0:
        return np.inf
    return int(window * np.ceil(np.log(1.0 - quantile) / np.log1p(-power)))
