"""Chessboard calibration board carried by the end-effector.

Default: OpenCV's classic 9 x 6 inner-corner pattern (10 x 7 squares) of 15 mm squares, i.e.
a 150 x 105 mm pattern with a 10 mm white margin (170 x 125 mm board) -- a size that an
end-effector moving in a 200 mm cube can carry and that a 660 px lens still resolves at 0.97 m
(squares ~10 px). One inner-corner count odd and the other even makes the colouring change
under a 180 deg turn, so the corner order (hence the board frame) is never ambiguous.

Board frame (the paper's point M is its origin): origin at the centre of the pattern (the
centroid of the inner corners), x along the 9-corner rows, y along the 6-corner columns,
z = x cross y out of the printed face (towards a camera that sees the board). With the origin
at the centre, M is where the pose is best determined and its camera-frame position is just
the PnP translation t.
Square (a, b) (a = 0..9 along x, b = 0..6 along y, from the -x, -y corner) is black when
a + b is even.
"""
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..errors import InvalidInputError


@dataclass(frozen=True)
class Chessboard:
    """Inner-corner counts along x and y, square side (m), white margin (m)."""

    cols: int = 9
    rows: int = 6
    square: float = 0.015
    margin: float = 0.010

    def __post_init__(self):
        if self.cols < 3 or self.rows < 3:
            raise InvalidInputError("a chessboard needs at least 3 x 3 inner corners")
        if (self.cols + self.rows) % 2 == 0:
            raise InvalidInputError(
                "use one odd and one even inner-corner count: otherwise the board looks the "
                "same after a 180 deg turn and its frame is ambiguous")
        if not (self.square > 0 and self.margin >= 0):
            raise InvalidInputError("square side must be positive and margin non-negative (m)")

    @property
    def pattern_size(self):
        """OpenCV patternSize (points per row, rows)."""
        return (int(self.cols), int(self.rows))

    @property
    def n_corners(self):
        return int(self.cols * self.rows)

    @property
    def squares(self):
        """Squares along x and y."""
        return (self.cols + 1, self.rows + 1)

    @property
    def pattern_extent(self):
        """Half sizes (m) of the squared area along x and y."""
        return (0.5 * (self.cols + 1) * self.square, 0.5 * (self.rows + 1) * self.square)

    @property
    def board_extent(self):
        """Half sizes (m) of the whole board, margin included."""
        hx, hy = self.pattern_extent
        return (hx + self.margin, hy + self.margin)

    @cached_property
    def object_points(self):
        """Inner corners in the board frame, (rows*cols, 3), OpenCV order (x fastest), z = 0."""
        i, j = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        x = (i.ravel() - 0.5 * (self.cols - 1)) * self.square
        y = (j.ravel() - 0.5 * (self.rows - 1)) * self.square
        return np.stack([x, y, np.zeros_like(x)], -1)

    def outline(self, n_per_side=16, margin=False):
        """Closed outline of the squared area (or of the whole board), (4 n, 3), board frame.

        Densely sampled because lens distortion bends straight board edges in the image.
        """
        hx, hy = self.board_extent if margin else self.pattern_extent
        s = np.linspace(-1.0, 1.0, n_per_side, endpoint=False)
        e = np.ones_like(s)
        pts = np.concatenate([np.stack([s * hx, -hy * e], -1), np.stack([hx * e, s * hy], -1),
                              np.stack([-s * hx, hy * e], -1), np.stack([-hx * e, -s * hy], -1)])
        return np.hstack([pts, np.zeros((len(pts), 1))])
