"""Camera-in-flange (hand-eye) calibration from arm poses and board poses.

Every capture ``c`` gives the flange pose in the base frame ``F_c`` (from the arm) and the
board pose in the camera frame ``B_c`` (from :func:`rlff.calib.lf_fit.fit_intrinsics`); with the
camera-in-flange ``X`` and the board-in-base ``Y``: ``F_c X B_c = Y``. :func:`hand_eye`
starts from ``cv2.calibrateHandEye`` (Tsai) and refines ``X`` and ``Y`` jointly by least
squares on the ray reprojection error of every board corner, with the intrinsics held.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from rlff.calib.lf_fit import (
    CalibrationFitError,
    CornerObservations,
    distorted_rays,
    ray_residuals_m,
)
from rlff.geometry import Pose


@dataclass
class HandEyeFit:
    """``camera_in_flange`` X, ``board_in_base`` Y, ``rms_m`` RMS ray reprojection error
    with the camera poses they imply, ``rotation_spread_deg`` the largest angle between
    captures' flange rotations (a degenerate set has small spread)."""

    camera_in_flange: Pose
    board_in_base: Pose
    rms_m: float
    rotation_spread_deg: float


def _to_vec(p: Pose) -> np.ndarray:
    return np.r_[Rotation.from_matrix(p.rotation).as_rotvec(), p.translation_m]


def _from_vec(x: np.ndarray) -> Pose:
    return Pose(x[3:6], Rotation.from_rotvec(x[:3]).as_matrix())


def rotation_spread_deg(poses: list[Pose]) -> float:
    """Largest rotation angle (deg) between any two of ``poses``."""
    rots = Rotation.from_matrix(np.stack([p.rotation for p in poses]))
    ang = [np.degrees((rots[a].inv() * rots[b]).magnitude())
           for a in range(len(poses)) for b in range(a + 1, len(poses))]
    return float(max(ang)) if ang else 0.0


def hand_eye(flange_poses: list[Pose], board_in_camera: list[Pose], obs: CornerObservations,
             H: np.ndarray, distortion: np.ndarray, D: float,
             min_rotation_spread_deg: float = 10.0) -> HandEyeFit:
    """Camera-in-flange and board-in-base from per-capture flange and board poses.

    Raises CalibrationFitError for fewer than 3 captures or rotations spread less than
    ``min_rotation_spread_deg`` (translations alone do not determine the rotation of X).
    Blocks for the fit (well under a second).
    """
    if len(flange_poses) != len(board_in_camera) or len(flange_poses) < 3:
        raise CalibrationFitError("hand-eye needs >= 3 captures with both an arm pose and a "
                                  "board pose")
    spread = rotation_spread_deg(flange_poses)
    if spread < min_rotation_spread_deg:
        raise CalibrationFitError(f"degenerate poses: the arm's rotations differ by at most "
                                  f"{spread:.1f} deg (< {min_rotation_spread_deg}); tilt the "
                                  "camera (trajectory.type: calibration)")
    r_x, t_x = cv2.calibrateHandEye(
        [f.rotation for f in flange_poses], [f.translation_m for f in flange_poses],
        [b.rotation for b in board_in_camera], [b.translation_m for b in board_in_camera],
        method=cv2.CALIB_HAND_EYE_TSAI)
    x0 = Pose(np.asarray(t_x).ravel(), np.asarray(r_x))
    y0 = flange_poses[0] @ x0 @ board_in_camera[0]
    rays = distorted_rays(H, distortion, obs.ijkl, D)
    pts = obs.board_points_m[obs.point]
    f_inv = [f.inverse() for f in flange_poses]

    def fun(v: np.ndarray) -> np.ndarray:
        x, y = _from_vec(v[:6]), _from_vec(v[6:])
        xi = x.inverse()
        cam = np.empty_like(pts)
        for c in range(len(flange_poses)):
            sel = obs.capture == c
            cam[sel] = (xi @ f_inv[c] @ y).apply(pts[sel])
        return ray_residuals_m(rays, cam, D).ravel()

    sol = least_squares(fun, np.r_[_to_vec(x0), _to_vec(y0)], loss="soft_l1", f_scale=2e-4,
                        x_scale=np.tile([0.01, 0.01, 0.01, 0.001, 0.001, 0.001], 2))
    res = sol.fun.reshape(-1, 2)
    return HandEyeFit(_from_vec(sol.x[:6]), _from_vec(sol.x[6:]),
                      float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))), spread)
