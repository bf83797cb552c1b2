"""ChArUco calibration boards (OpenCV aruco): the board's description and corner detection.

A :class:`CharucoBoardSpec` is what a lab measures on its printed board: the ArUco dictionary,
the number of squares along x and y, the square and marker sizes in metres. Board frame
(OpenCV's): origin at the outer corner of the first square, x along the squares' rows, y down
the board, z into it; chessboard corner ``n`` sits at :meth:`CharucoBoardSpec.corners_m` ``[n]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


class BoardError(ValueError):
    """A board description is invalid (the message names the field)."""


@dataclass(frozen=True)
class CharucoBoardSpec:
    """A ChArUco board: ``squares`` (x, y), ``square_m`` and ``marker_m`` (marker side < square
    side), ``dictionary`` an OpenCV predefined dictionary name (e.g. ``DICT_5X5_100``)."""

    squares: tuple[int, int] = (8, 6)
    square_m: float = 0.03
    marker_m: float = 0.022
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        if len(self.squares) != 2 or min(self.squares) < 3:
            raise BoardError(f"board squares must be two counts >= 3, got {self.squares}")
        if not self.square_m > 0:
            raise BoardError(f"board square_m must be positive, got {self.square_m}")
        if not 0 < self.marker_m < self.square_m:
            raise BoardError(f"board marker_m {self.marker_m} must lie in (0, square_m = "
                             f"{self.square_m})")
        if not hasattr(cv2.aruco, self.dictionary) or not self.dictionary.startswith("DICT_"):
            raise BoardError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_5X5_100)")
        n_markers = self.squares[0] * self.squares[1] // 2
        size = int(self.dictionary.rsplit("_", 1)[-1]) if self.dictionary[-1].isdigit() else 0
        if size and n_markers > size:
            raise BoardError(f"{self.squares[0]}x{self.squares[1]} squares need {n_markers} "
                             f"markers; {self.dictionary} has {size}")

    @property
    def size_m(self) -> tuple[float, float]:
        """Board extent (x, y) in metres."""
        return self.squares[0] * self.square_m, self.squares[1] * self.square_m

    def cv2_board(self) -> cv2.aruco.CharucoBoard:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(tuple(self.squares), self.square_m, self.marker_m, d)

    def image(self, px_per_square: int) -> np.ndarray:
        """The board as a uint8 grey image, ``px_per_square`` pixels per square, no margin."""
        nx, ny = self.squares
        return self.cv2_board().generateImage((nx * px_per_square, ny * px_per_square),
                                              marginSize=0, borderBits=1)

    def corners_m(self) -> np.ndarray:
        """Chessboard corners (N, 3) in the board frame, metres (z = 0)."""
        return np.asarray(self.cv2_board().getChessboardCorners(), dtype=np.float64)


def detect_charuco(gray: np.ndarray, spec: CharucoBoardSpec, min_corners: int = 6,
                   refine: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """ChArUco corners in a grey image: ``(ids (M,), corners_px (M, 2))``, sub-pixel, image
    coordinates with pixel centres at integers. Fewer than ``min_corners``: empty arrays.
    ``gray`` float in [0, 1] or uint8.

    ``refine``: OpenCV's corners are refined again, on the image (not its 8-bit copy)
    smoothed by a 1 px Gaussian, with a saddle window of at most 3 px half-size, and no wider
    than the gap between the chessboard corner and the nearest marker, so no marker edge
    enters it. On decoded light-field views (~140 x 200 px, squares of 20-35 px) this halves
    the corner error (RMS 0.11 -> 0.05 px on the simulated calibration session)."""
    src = np.asarray(gray)
    img = src
    if img.dtype != np.uint8:
        img = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    detector = cv2.aruco.CharucoDetector(spec.cv2_board())
    corners, ids, _, _ = detector.detectBoard(img)
    if ids is None or len(ids) < min_corners:
        return np.zeros(0, int), np.zeros((0, 2))
    pts = corners.reshape(-1, 1, 2).astype(np.float32)
    if refine and len(pts) >= 2:
        f = src.astype(np.float32) / (255.0 if src.dtype == np.uint8 else 1.0)
        f = cv2.GaussianBlur(f, (0, 0), 1.0)
        d = np.linalg.norm(pts[:, None, 0] - pts[None, :, 0], axis=-1)
        np.fill_diagonal(d, np.inf)
        square_px = float(np.median(d.min(axis=1)))  # neighbouring corners: one square apart
        gap_px = 0.5 * (1.0 - spec.marker_m / spec.square_m) * square_px * np.sqrt(2.0)
        win = int(np.clip(np.floor(gap_px), 2, 3))
        cv2.cornerSubPix(f, pts, (win, win), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4))
    return ids.reshape(-1).astype(int), pts.reshape(-1, 2).astype(np.float64)
