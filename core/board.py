"""Calibration targets: ``BoardSpec``, a checkerboard or ChArUco board and its corner geometry.

In the kernel because the simulator draws boards (drivers), the calibration solver finds them
(fusion) and the wizard and CLI parse them (app).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

log = logging.getLogger(__name__)

ARUCO_DICTS = {
    "DICT_4X4_50": cv2.aruco.DICT_4X4_50,
    "DICT_4X4_100": cv2.aruco.DICT_4X4_100,
    "DICT_5X5_100": cv2.aruco.DICT_5X5_100,
    "DICT_6X6_250": cv2.aruco.DICT_6X6_250,
    "DICT_APRILTAG_36h11": cv2.aruco.DICT_APRILTAG_36h11,
}


@dataclass(frozen=True)
class BoardSpec:
    """A calibration target.

    Attributes
    ----------
    kind : str
        ``"checkerboard"`` or ``"charuco"``.
    cols, rows : int
        Inner corners along the board's x (columns) and y (rows). The thesis's A4 board
        (11x8 squares) is 10x7. A ChArUco board of ``cols x rows`` inner corners has
        ``(cols + 1) x (rows + 1)`` squares.
    square_m : float
        Square edge, m.
    marker_m : float
        ChArUco only: marker edge, m (default 0.75 of the square).
    dictionary : str
        ChArUco only: an ``ARUCO_DICTS`` name.
    """

    kind: str = "checkerboard"
    cols: int = 10
    rows: int = 7
    square_m: float = 0.025
    marker_m: float | None = None
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        if self.kind not in ("checkerboard", "charuco"):
            raise ValueError(f"board kind must be 'checkerboard' or 'charuco', got {self.kind!r}")
        # OpenCV's chessboard finder needs more than 2 inner corners each way
        if (not (isinstance(self.cols, int) and isinstance(self.rows, int)) or self.cols < 3 or self.rows < 3
                or self.cols > 64 or self.rows > 64):
            raise ValueError(f"board needs 3..64 inner corners each way, got {self.cols}x{self.rows}")
        if self.cols == self.rows and self.kind == "checkerboard":
            log.warning("a square %dx%d checkerboard is ambiguous under 90 degree turns",
                        self.cols, self.rows)
        if not (self.square_m > 0 and math.isfinite(self.square_m)):
            raise ValueError(f"square size must be > 0 m, got {self.square_m!r}")
        if self.kind == "charuco":
            if self.dictionary not in ARUCO_DICTS:
                raise ValueError(f"unknown ArUco dictionary {self.dictionary!r}; "
                                 f"one of {sorted(ARUCO_DICTS)}")
            if self.marker_m is not None and not 0 < self.marker_m < self.square_m:
                raise ValueError(f"marker size must be in (0, square), got {self.marker_m!r}")

    @property
    def n_corners(self) -> int:
        return self.cols * self.rows

    @property
    def marker_size_m(self) -> float:
        return self.marker_m if self.marker_m is not None else 0.75 * self.square_m

    def object_points(self) -> np.ndarray:
        """(cols*rows, 3) float32 corner positions in the board frame, m.

        Row-major (corner ``i`` is at column ``i % cols``, row ``i // cols``), origin at
        the first inner corner, x along columns, y along rows, z = 0 on the board.
        The same numbering is used for checkerboard corners and ChArUco ids.
        """
        grid = np.mgrid[0 : self.cols, 0 : self.rows].T.reshape(-1, 2)
        pts = np.zeros((self.n_corners, 3), np.float32)
        pts[:, :2] = grid * self.square_m
        return pts

    def charuco_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board object (ChArUco only)."""
        d = cv2.aruco.getPredefinedDictionary(ARUCO_DICTS[self.dictionary])
        return cv2.aruco.CharucoBoard((self.cols + 1, self.rows + 1), self.square_m, self.marker_size_m, d)

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "cols": self.cols, "rows": self.rows, "square_m": self.square_m}
        if self.kind == "charuco":
            d.update({"marker_m": self.marker_size_m, "dictionary": self.dictionary})
        return d

    @staticmethod
    def from_dict(d: dict) -> BoardSpec:
        """Parse ``{"kind", "cols", "rows", "square_m", ["marker_m", "dictionary"]}``; ValueError if bad."""
        if not isinstance(d, dict):
            raise ValueError("board must be an object {kind, cols, rows, square_m}")
        known = {"kind", "cols", "rows", "square_m", "marker_m", "dictionary"}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"board: unknown keys {sorted(unknown)}")
        kw: dict = {}
        for k in ("cols", "rows"):
            if k in d:
                v = d[k]
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ValueError(f"board.{k} must be an integer, got {v!r}")
                kw[k] = v
        for k in ("square_m", "marker_m"):
            if k in d and d[k] is not None:
                v = d[k]
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise ValueError(f"board.{k} must be a number (m), got {v!r}")
                kw[k] = float(v)
        for k in ("kind", "dictionary"):
            if k in d:
                if not isinstance(d[k], str):
                    raise ValueError(f"board.{k} must be a string")
                kw[k] = d[k]
        return BoardSpec(**kw)
