"""The recorded message streams a sample is made of: integer ns stamps and fixed-size rows.

targets  (T_k, P_k)                      from the `target` topic
joints   (t, q (3,))                     from `joint_states` (encoders)
boards   (t, X_cam (3,), Sigma_X (3, 3))  from `board_pose` (camera frame; its covariance's
                                         position block, a row of BOARD_WIDTH values)
"""
import numpy as np

NS = 1_000_000_000
# a board stream's row: the position (3) and its 3 x 3 covariance, row-major (9; NaN: unknown)
BOARD_WIDTH = 12


def board_row(position, covariance=None):
    """A board stream row (BOARD_WIDTH,): position (3,) [m] and its covariance (3, 3) [m^2]
    (None: not known, NaN)."""
    c = np.full(9, np.nan) if covariance is None else np.asarray(covariance, float).reshape(9)
    return np.concatenate([np.asarray(position, float).reshape(3), c])


class Stream:
    """An append-mostly time series: integer ns stamps and fixed-size float rows, kept sorted.

    Rows go into a buffer that doubles when full, so appending is amortised O(1) and reading
    `t` / `v` costs nothing new when the stamps came in order (the usual case); a row stamped
    before the last one re-sorts the stream once (stable: equal stamps keep arrival order).
    """

    def __init__(self, width):
        self.width = width
        self._tb = np.empty(64, np.int64)
        self._vb = np.empty((64, width))
        self._n = 0
        self._sorted = True
        self.reorders = 0              # times a row stamped out of order moved rows
        self.dropped = 0               # rows forgotten (drop_before)

    def append(self, t_ns, value):
        v = np.asarray(value, float).reshape(self.width)
        t = int(t_ns)
        n = self._n
        if n == len(self._tb):
            self._tb = np.concatenate([self._tb, np.empty(n, np.int64)])
            self._vb = np.concatenate([self._vb, np.empty((n, self.width))])
        if n and t < self._tb[n - 1]:
            self._sorted = False
        self._tb[n] = t
        self._vb[n] = v
        self._n = n + 1

    def _sort(self):
        if not self._sorted:
            order = np.argsort(self._tb[:self._n], kind="stable")
            self._tb[:self._n] = self._tb[:self._n][order]
            self._vb[:self._n] = self._vb[:self._n][order]
            self._sorted = True
            self.reorders += 1

    @property
    def t(self):
        self._sort()
        return self._tb[:self._n]

    @property
    def v(self):
        self._sort()
        return self._vb[:self._n]

    def __len__(self):
        return self._n

    def drop_before(self, t_ns):
        """Forget the rows stamped before t_ns (what no later sample can use: memory stays
        what the open sample needs); their number. Rows move: `reorders` counts it, so an
        index kept into the stream (settle.SettleScan) starts again."""
        k = int(np.searchsorted(self.t, int(t_ns), side="left"))
        if k:
            n = self._n - k
            self._tb[:n], self._vb[:n] = self._tb[k:self._n], self._vb[k:self._n]
            self._n, self.dropped, self.reorders = n, self.dropped + k, self.reorders + 1
            if len(self._tb) > 256 and n < len(self._tb) // 4:       # give memory back
                self._tb, self._vb = self._tb[:2 * n + 64].copy(), self._vb[:2 * n + 64].copy()
        return k

    def last_stamp(self):
        t = self.t
        return int(t[-1]) if len(t) else None
