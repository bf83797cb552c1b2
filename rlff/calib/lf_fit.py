"""Light-field camera calibration from board corners: H, distortion and board poses.

Following Dansereau, Pizarro and Williams (CVPR 2013), the camera maps a sample index
``n = [i, j, k, l, 1]`` to the ray ``H n`` and then distorts the ray direction
``d = (u, v) / D`` radially, ``d' = d (1 + k1 |d|^2 + k2 |d|^4)``. A board corner ``P`` seen
by sample ``n`` at board pose ``T`` should lie on that ray; the *ray reprojection error* is the
distance, at the point's depth, between the ray and ``T P`` (metres).

H has 12 free entries (a block per axis: view scale, view-pixel coupling, pixel scale and the
two offsets). Four of them are gauge -- where the camera frame's s,t plane and origin sit --
and are fixed: the s,t plane is the one where ``s`` does not depend on the pixel
(``H[0, 2] = H[1, 3] = 0``) and the central view sits at ``s = t = 0``. The other eight,
``(k1, k2)`` and every board pose are fitted together by Levenberg-Marquardt with exact steps
on the small normal equations (:mod:`rlff.calib.block_lm`: the board poses are per-capture
blocks of a sparse Jacobian) and a soft-L1 loss (robust to a few bad corners). The cross-axis
entries (the lenslet grid's rotation, measured by the decoder) are kept from the initial H.
Pure numpy / scipy / OpenCV; every function blocks for its computation.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from rlff.calib.block_lm import block_lm
from rlff.geometry import Pose

# fitted entries of H (row, col): per axis view scale, view-pixel coupling, pixel scale, offset
H_FREE = ((0, 0), (2, 0), (2, 2), (2, 4), (1, 1), (3, 1), (3, 3), (3, 4))
N_DIST = 2  # radial k1, k2


class CalibrationFitError(ValueError):
    """The corners cannot determine a calibration (too few, degenerate poses)."""


@dataclass
class CornerObservations:
    """Board corners seen in the views of several captures (parallel arrays of length N).

    ``capture`` index of the capture, ``ijkl`` (N, 4) view column, view row, pixel column,
    pixel row (0-based, pixel centres at integers), ``point`` index into ``board_points_m``
    (M, 3), the corners in the board frame.
    """

    capture: np.ndarray
    ijkl: np.ndarray
    point: np.ndarray
    board_points_m: np.ndarray

    def __post_init__(self) -> None:
        self.capture = np.asarray(self.capture, dtype=int).reshape(-1)
        self.ijkl = np.asarray(self.ijkl, dtype=float).reshape(-1, 4)
        self.point = np.asarray(self.point, dtype=int).reshape(-1)
        self.board_points_m = np.asarray(self.board_points_m, dtype=float).reshape(-1, 3)
        if not len(self.capture) == len(self.ijkl) == len(self.point):
            raise CalibrationFitError("corner observation arrays differ in length")

    @property
    def n_captures(self) -> int:
        return int(self.capture.max()) + 1 if len(self.capture) else 0


def distorted_rays(H: np.ndarray, distortion: np.ndarray, ijkl: np.ndarray, D: float
                   ) -> np.ndarray:
    """Rays (N, 4) of samples ``ijkl`` (N, 4) through ``H`` and radial ``distortion``."""
    idx = np.c_[ijkl, np.ones(len(ijkl))]
    r = idx @ np.asarray(H, float).T[:, :4]
    d = r[:, 2:4] / D
    rr = np.sum(d * d, axis=1, keepdims=True)
    k = np.asarray(distortion, float)
    r[:, 2:4] = d * (1.0 + k[0] * rr + k[1] * rr * rr) * D
    return r


def ray_residuals_m(rays: np.ndarray, points_cam: np.ndarray, D: float) -> np.ndarray:
    """(N, 2) offsets, at each point's depth, from the ray to the camera-frame point (m)."""
    z = points_cam[:, 2:3]
    return rays[:, 0:2] + rays[:, 2:4] * z / D - points_cam[:, 0:2]


def gauge_fixed_H(H: np.ndarray, centre_ij: tuple[float, float]) -> np.ndarray:
    """``H`` with the gauge entries set: ``H[0, 2] = H[1, 3] = 0`` (s,t plane where s does not
    depend on the pixel; the plane is moved, the rays are the same) and the central view at
    ``s = t = 0`` (origin moved sideways). The cross-axis entries ``H[0, 1], H[1, 0], H[2, 3],
    H[3, 2]`` (the lenslet grid's rotation) are kept; the others across axes are dropped."""
    h = np.asarray(H, dtype=float)
    out = np.eye(5)
    for ax in (0, 1):  # x: rows 0 / 2, cols 0 / 2 ; y: rows 1 / 3, cols 1 / 3
        s_row, u_row, v_col, p_col = ax, 2 + ax, ax, 2 + ax
        v_other, p_other = 1 - ax, 3 - ax  # the other axis' view and pixel columns
        dz = -h[s_row, p_col] / h[u_row, p_col]  # move the plane by dz * D: s += dz * u
        row_s = h[s_row] + dz * h[u_row]
        out[u_row, [v_col, p_col, p_other, 4]] = h[u_row, [v_col, p_col, p_other, 4]]
        out[s_row, [v_col, v_other]] = row_s[[v_col, v_other]]
        out[s_row, 4] = -row_s[v_col] * centre_ij[ax] - row_s[v_other] * centre_ij[1 - ax]
    return out


def _unpack(x: np.ndarray, H0: np.ndarray, centre_ij: tuple[float, float], n_cap: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    H = H0.copy()
    for n, (r, c) in enumerate(H_FREE):
        H[r, c] = x[n]
    H[0, 4] = -H[0, 0] * centre_ij[0] - H[0, 1] * centre_ij[1]
    H[1, 4] = -H[1, 1] * centre_ij[1] - H[1, 0] * centre_ij[0]
    dist = x[len(H_FREE):len(H_FREE) + N_DIST]
    poses = x[len(H_FREE) + N_DIST:].reshape(n_cap, 6)
    return H, dist, poses[:, :3], poses[:, 3:]


def _points_cam(obs: CornerObservations, rotvecs: np.ndarray, trans: np.ndarray) -> np.ndarray:
    rot = Rotation.from_rotvec(rotvecs[obs.capture])
    return rot.apply(obs.board_points_m[obs.point]) + trans[obs.capture]


def init_board_poses(obs: CornerObservations, H: np.ndarray, D: float,
                     centre_ij: tuple[float, float]) -> np.ndarray:
    """Board pose (n_captures, 6: rotvec, t) per capture from a pinhole PnP on the view
    nearest the centre, with the pinhole that ``H`` gives that view. Raises
    CalibrationFitError for a capture with fewer than 4 corners in any view."""
    out = np.zeros((obs.n_captures, 6))
    for c in range(obs.n_captures):
        sel = obs.capture == c
        views = obs.ijkl[sel, :2]
        dist2 = np.sum((views - np.asarray(centre_ij)) ** 2, axis=1)
        i, j = views[np.argmin(dist2)] if len(views) else (0, 0)
        v = sel & (obs.ijkl[:, 0] == i) & (obs.ijkl[:, 1] == j)
        if v.sum() < 4:
            raise CalibrationFitError(f"capture {c}: fewer than 4 board corners in one view")
        fx, fy = D / H[2, 2], D / H[3, 3]
        cx = -(H[2, 4] + H[2, 0] * i + H[2, 1] * j) / H[2, 2]
        cy = -(H[3, 4] + H[3, 0] * i + H[3, 1] * j) / H[3, 3]
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        ok, rvec, tvec = cv2.solvePnP(obs.board_points_m[obs.point[v]], obs.ijkl[v, 2:4], K,
                                      None, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            raise CalibrationFitError(f"capture {c}: board pose not found (PnP failed)")
        # the view sits at (s, t); the camera frame origin at the central view
        s, t = (H[0:2, :4] @ np.r_[i, j, 0.0, 0.0]) + H[0:2, 4]
        out[c] = np.r_[rvec.ravel(), tvec.ravel() + [s, t, 0.0]]
    return out


@dataclass
class IntrinsicFit:
    """Result of :func:`fit_intrinsics`.

    ``H`` (5x5, 0-based, gauge as in the module docstring), ``distortion`` (k1, k2),
    ``board_poses`` camera-from-board per capture, ``rms_m`` RMS ray reprojection error over
    inlier corners (m), ``rms_px`` the same in pixels at each corner's depth,
    ``per_capture_rms_m``, ``inliers`` mask of corners within 3 robust sigmas,
    ``residuals_m`` (N, 2), ``converged`` (the solver stopped on its tolerances, not on its
    iteration limit), ``iterations`` and ``k2_fitted`` (False: k2 held at 0).
    """

    H: np.ndarray
    distortion: np.ndarray
    board_poses: list[Pose]
    rms_m: float
    rms_px: float
    per_capture_rms_m: np.ndarray
    inliers: np.ndarray
    residuals_m: np.ndarray
    converged: bool = True
    iterations: int = 0
    k2_fitted: bool = True


def fit_intrinsics(obs: CornerObservations, H_init: np.ndarray, D: float,
                   centre_ij: tuple[float, float], robust_scale_m: float = 2e-4,
                   max_iter: int = 100, n_pixels: tuple[int, int] | None = None,
                   fit_k2: bool | None = None) -> IntrinsicFit:
    """Fit H's eight non-gauge entries, radial distortion and every board pose (see the
    module docstring), starting from ``H_init`` (e.g. the metadata model) and per-capture PnP.

    ``n_pixels`` (L, K), the view size: with it, k2 is fitted only when the corners reach
    the view's corners (:func:`reaches_view_corners`; else it stays 0: a |d|^4 term fitted
    inside 80 % of the field extrapolates wildly beyond it); ``fit_k2`` forces either way.
    Raises CalibrationFitError for fewer than 3 captures or fewer corners than unknowns.
    Blocks for the fit (a few seconds for 27 captures x 225 views x 20 corners; at most
    ``max_iter`` Levenberg-Marquardt iterations).
    """
    n_cap = obs.n_captures
    if n_cap < 3:
        raise CalibrationFitError(f"{n_cap} capture(s) with corners; a calibration needs >= 3")
    H0 = gauge_fixed_H(H_init, centre_ij)
    poses0 = init_board_poses(obs, H0, D, centre_ij)
    x0 = np.r_[[H0[r, c] for r, c in H_FREE], np.zeros(N_DIST), poses0.ravel()]
    n_obs = len(obs.capture)
    if 2 * n_obs <= len(x0):
        raise CalibrationFitError(f"{n_obs} corners cannot determine {len(x0)} unknowns")

    def fun(x: np.ndarray) -> np.ndarray:
        H, dist, rv, t = _unpack(x, H0, centre_ij, n_cap)
        return ray_residuals_m(distorted_rays(H, dist, obs.ijkl, D),
                               _points_cam(obs, rv, t), D).ravel()

    n_int = len(H_FREE) + N_DIST
    # typical step sizes: a view's baseline, a pixel's direction pitch (coupling: ~1 px per
    # view), tens of pixels of offset; distortion ~0.1; poses ~0.1 rad and ~1 cm
    b_x, b_y, p_x, p_y = abs(H0[0, 0]), abs(H0[1, 1]), abs(H0[2, 2]), abs(H0[3, 3])
    scale = np.r_[b_x, p_x, p_x, 10 * p_x, b_y, p_y, p_y, 10 * p_y, np.full(N_DIST, 0.1),
                  np.tile([0.1, 0.1, 0.1, 0.01, 0.01, 0.01], n_cap)]
    if fit_k2 is None:
        fit_k2 = n_pixels is None or reaches_view_corners(obs, H0, D, n_pixels)
    free = np.ones(len(x0), bool)
    free[len(H_FREE) + 1] = fit_k2  # k2 stays 0 unless the corners reach the view's corners
    x_full = x0.copy()

    def fun_free(xf: np.ndarray) -> np.ndarray:
        x_full[free] = xf
        return fun(x_full)

    sol = block_lm(fun_free, x0[free], n_int - int(not fit_k2), np.repeat(obs.capture, 2), 6,
                   scale[free], robust_scale_m, max_iter=max_iter)
    x_full[free] = sol.x
    H, dist, rv, t = _unpack(x_full, H0, centre_ij, n_cap)
    res = sol.residuals.reshape(-1, 2)
    err = np.hypot(res[:, 0], res[:, 1])
    sigma = 1.4826 * np.median(err)
    inl = err <= 3.0 * max(sigma, 1e-12)
    pts = _points_cam(obs, rv, t)
    px_m = np.abs(pts[:, 2]) * np.hypot(H[2, 2], H[3, 3]) / np.sqrt(2) / D  # m per pixel
    per_cap = np.array([np.sqrt(np.mean(err[inl & (obs.capture == c)] ** 2))
                        if np.any(inl & (obs.capture == c)) else np.nan for c in range(n_cap)])
    poses = [Pose(t[c], Rotation.from_rotvec(rv[c]).as_matrix()) for c in range(n_cap)]
    return IntrinsicFit(H, dist.copy(), poses, float(np.sqrt(np.mean(err[inl] ** 2))),
                        float(np.sqrt(np.mean((err[inl] / px_m[inl]) ** 2))), per_cap, inl,
                        res, sol.converged, sol.iterations, bool(fit_k2))


def reaches_view_corners(obs: CornerObservations, H: np.ndarray, D: float,
                         n_pixels: tuple[int, int], reach: float = 0.8,
                         min_share: float = 0.02) -> bool:
    """Whether at least ``min_share`` of the corners lie beyond ``reach`` of the largest ray
    angle of a view of ``n_pixels`` (L, K) (its corners, through ``H``). Only then is the
    radial term k2 (|d|^4) determined by the data and not an extrapolation into where no
    corner was seen."""
    k, l_ = obs.ijkl[:, 2], obs.ijkl[:, 3]
    L, K = n_pixels
    d = np.c_[H[2, 2] * k + H[2, 4], H[3, 3] * l_ + H[3, 4]] / D
    corners = np.array([[H[2, 2] * a + H[2, 4], H[3, 3] * b + H[3, 4]]
                        for a in (0, K - 1) for b in (0, L - 1)]) / D
    r_max = float(np.max(np.hypot(*corners.T)))
    return bool(np.mean(np.hypot(*d.T) > reach * r_max) >= min_share)


def distortion_effect_px(dist_a: np.ndarray, dist_b: np.ndarray, H: np.ndarray,
                         n_pixels: tuple[int, int], D: float = 1.0, n: int = 21) -> float:
    """Largest difference (px) over the view between the direction displacements of two
    radial distortions, on an ``n x n`` grid of the central view's pixels ``(L, K)``."""
    L, K = n_pixels
    kk, ll = np.meshgrid(np.linspace(0, K - 1, n), np.linspace(0, L - 1, n))
    d = np.c_[H[2, 2] * kk.ravel() + H[2, 4], H[3, 3] * ll.ravel() + H[3, 4]] / D
    rr = np.sum(d * d, axis=1, keepdims=True)

    def disp(k: np.ndarray) -> np.ndarray:
        return d * (k[0] * rr + k[1] * rr * rr)

    diff = (disp(np.asarray(dist_a, float)) - disp(np.asarray(dist_b, float))) * D
    return float(np.max(np.hypot(diff[:, 0] / H[2, 2], diff[:, 1] / H[3, 3])))
