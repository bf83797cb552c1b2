"""Ground truth of the simulated world: true camera pose and RLFF characteristic points.

For a textured point Q seen (possibly through a refractive object), the rays of the camera's
light field that reach Q form a 2-D family (s, t) -> (u, v). Linearised at the central view's
ray this is the RLFF model [u, v] = H2 ([s, t] - [Px, Py]), H2 = V diag(-D/Pz1, -D/Pz2) V^T
(Tsai et al., RA-L 2021). H2 is measured by central finite differences of the ray tracer
(exact up to rounding for a thin lens parallel to the image plane, whose map is affine; see
:func:`sim.world.optics.thin_lens_characteristic_points` for the closed form). Lambertian
points give Pz1 = Pz2 = their depth.

Features are the surface points hit by the central view's rays on a pixel grid, so every
feature is visible by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rlff.geometry import Pose
from sim.world.objects import Scene
from sim.world.render import camera_rays_to_base, trace

_H_FD = 1e-5  # finite-difference step: m for s, t; D * 1e-5 for u, v


@dataclass
class GroundTruth:
    """Ground truth for one camera pose. Arrays have one row per feature point (N).

    ``points_base``/``points_cam``: the textured surface point (m); ``Px, Py, Pz1, Pz2`` (m) and
    ``theta1, theta2`` (rad, theta2 = theta1 + pi/2, theta1 in [0, pi)) its characteristic
    points in the camera frame (Pz1 <= Pz2; inf for a parallel bundle); ``H2`` (N, 2, 2);
    ``refractor`` index into ``refractor_names`` (-1: seen directly); ``kl`` (N, 2) pixel
    (k, l) in the central view; ``asymmetry`` |H2 - H2^T| / |H2| (0 for the ideal model).
    """

    camera_pose: Pose
    points_base: np.ndarray
    points_cam: np.ndarray
    Px: np.ndarray
    Py: np.ndarray
    Pz1: np.ndarray
    Pz2: np.ndarray
    theta1: np.ndarray
    theta2: np.ndarray
    H2: np.ndarray
    refractor: np.ndarray
    refractor_names: list[str]
    surface: np.ndarray
    kl: np.ndarray
    asymmetry: np.ndarray

    def __len__(self) -> int:
        return int(self.points_base.shape[0])

    def characteristic_points(self) -> np.ndarray:
        """(N, 6) array: Px, Py, Pz1, Pz2, theta1, theta2."""
        return np.stack([self.Px, self.Py, self.Pz1, self.Pz2, self.theta1, self.theta2], 1)

    def refracted(self) -> np.ndarray:
        """Boolean mask of features seen through a refractive object."""
        return self.refractor >= 0


def _residual(scene: Scene, pose: Pose, rays: np.ndarray, D: float, z_cam: np.ndarray,
              target_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where the final segment of each ray crosses the camera-frame plane z = z_cam, minus
    ``target_xy`` (N, 2); also the refractor, surface and weight of each traced ray."""
    o, d = camera_rays_to_base(pose, rays, D)
    tr = trace(scene, o, d, shade=False)
    oc = (tr.last_origin - pose.translation_m) @ pose.rotation
    dc = tr.last_direction @ pose.rotation
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (z_cam - oc[:, 2]) / dc[:, 2]
    xy = oc[:, :2] + lam[:, None] * dc[:, :2]
    return xy - target_xy, tr.refractor, tr.surface, tr.weight


def _jacobian(scene: Scene, pose: Pose, rays: np.ndarray, D: float, z_cam: np.ndarray,
              target_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d residual / d (s, t, u, v): (N, 2, 4); plus a mask of rays whose perturbed neighbours
    kept the same path (same refractor and surface)."""
    n = rays.shape[0]
    jac = np.empty((n, 2, 4))
    _, ref0, surf0, _ = _residual(scene, pose, rays, D, z_cam, target_xy)
    same = np.ones(n, bool)
    for c in range(4):
        h = _H_FD * (D if c >= 2 else 1.0)
        plus, minus = rays.copy(), rays.copy()
        plus[:, c] += h
        minus[:, c] -= h
        rp, refp, surfp, _ = _residual(scene, pose, plus, D, z_cam, target_xy)
        rm, refm, surfm, _ = _residual(scene, pose, minus, D, z_cam, target_xy)
        jac[:, :, c] = (rp - rm) / (2 * h)
        same &= (refp == ref0) & (refm == ref0) & (surfp == surf0) & (surfm == surf0)
    return jac, same


def _decompose(h2: np.ndarray, D: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Symmetric part of H2 (N, 2, 2) -> (Pz1, Pz2, theta1) with Pz1 <= Pz2."""
    sym = 0.5 * (h2 + np.swapaxes(h2, 1, 2))
    lam, vec = np.linalg.eigh(sym)
    with np.errstate(divide="ignore"):
        pz = np.where(np.abs(lam) < 1e-300, np.inf, -D / lam)
    order = np.argsort(pz, axis=1)
    rows = np.arange(h2.shape[0])
    pz1, pz2 = pz[rows, order[:, 0]], pz[rows, order[:, 1]]
    v1 = vec[rows, :, order[:, 0]]
    theta1 = np.mod(np.arctan2(v1[:, 1], v1[:, 0]), np.pi)
    return pz1, pz2, theta1


def ground_truth(scene: Scene, camera_pose: Pose, H: np.ndarray | None = None,
                 D: float | None = None, lf_shape: tuple[int, int, int, int] | None = None,
                 grid_step_px: int = 8) -> GroundTruth:
    """Ground truth of the features on a ``grid_step_px`` grid of the central view.

    Defaults for ``H``, ``D``, ``lf_shape`` come from ``scene.settings.camera``. Features are
    dropped where the path changes within the finite-difference step (object silhouettes).
    """
    cam = scene.settings.camera
    H = cam.intrinsics() if H is None else np.asarray(H, float)
    D = cam.plane_separation_m if D is None else float(D)
    lf_shape = (*cam.n_views, *cam.n_pixels) if lf_shape is None else lf_shape
    J, I, L, K = lf_shape
    half = grid_step_px / 2.0
    kk, ll = np.meshgrid(np.arange(half, K - 1, grid_step_px), np.arange(half, L - 1,
                                                                         grid_step_px))
    idx = np.stack([np.full(kk.size, I // 2), np.full(kk.size, J // 2), kk.ravel(), ll.ravel(),
                    np.ones(kk.size)], axis=1)
    rays = (idx @ H.T)[:, :4]
    o, d = camera_rays_to_base(camera_pose, rays, D)
    tr = trace(scene, o, d, shade=False)
    keep = (tr.surface >= 0) & (tr.weight > 0)
    rays, p_base = rays[keep], tr.hit[keep]
    p_cam = (p_base - camera_pose.translation_m) @ camera_pose.rotation
    jac, same = _jacobian(scene, camera_pose, rays, D, p_cam[:, 2], p_cam[:, :2])
    j_st, j_uv = jac[:, :, :2], jac[:, :, 2:]
    ok = same & (np.abs(np.linalg.det(j_uv)) > 1e-18)
    rays, p_base, p_cam, j_st, j_uv = rays[ok], p_base[ok], p_cam[ok], j_st[ok], j_uv[ok]
    h2 = -np.linalg.solve(j_uv, j_st)
    pz1, pz2, theta1 = _decompose(h2, D)
    det = np.linalg.det(h2)
    pxy = np.full((h2.shape[0], 2), np.nan)
    good = np.abs(det) > 1e-300
    pxy[good] = rays[good, :2] - np.linalg.solve(h2[good], rays[good, 2:, None])[..., 0]
    asym = np.linalg.norm(h2 - np.swapaxes(h2, 1, 2), axis=(1, 2)) / np.maximum(
        np.linalg.norm(h2, axis=(1, 2)), 1e-300)
    kl = idx[keep][ok][:, 2:4]
    return GroundTruth(camera_pose, p_base, p_cam, pxy[:, 0], pxy[:, 1], pz1, pz2, theta1,
                       theta1 + np.pi / 2, h2, tr.refractor[keep][ok],
                       [r.name for r in scene.refractive], tr.surface[keep][ok], kl, asym)


def project_point(scene: Scene, camera_pose: Pose, points_base: np.ndarray,
                  H: np.ndarray | None = None, D: float | None = None,
                  lf_shape: tuple[int, int, int, int] | None = None, max_iter: int = 30,
                  tol_m: float = 1e-10, visible_tol_m: float = 1e-6
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Central-view pixel (k, l) of base-frame points (N, 3), through refraction.

    Solves for the central view's ray whose final straight segment passes each point (Newton
    on (u, v), starting from the pinhole projection). Points must lie where the final segment
    reaches them (on textured surfaces, as features do). Returns (kl (N, 2), refractor (N,),
    converged (N,), visible (N,)): unconverged rows are nan; ``visible`` means converged and
    the ray's first opaque hit is the point itself (within ``visible_tol_m``), i.e. nothing
    occludes it.
    """
    cam = scene.settings.camera
    H = cam.intrinsics() if H is None else np.asarray(H, float)
    D = cam.plane_separation_m if D is None else float(D)
    lf_shape = (*cam.n_views, *cam.n_pixels) if lf_shape is None else lf_shape
    J, I = lf_shape[:2]
    pts = np.atleast_2d(np.asarray(points_base, float))
    p_cam = (pts - camera_pose.translation_m) @ camera_pose.rotation
    n = pts.shape[0]
    st = (H @ np.array([I // 2, J // 2, 0.0, 0.0, 1.0]))[:2]
    rays = np.empty((n, 4))
    rays[:, :2] = st
    rays[:, 2:] = D * (p_cam[:, :2] - st) / p_cam[:, 2:3]
    done = np.zeros(n, bool)
    for _ in range(max_iter):
        todo = np.flatnonzero(~done)
        if todo.size == 0:
            break
        r, _, _, _ = _residual(scene, camera_pose, rays[todo], D, p_cam[todo, 2],
                               p_cam[todo, :2])
        conv = np.linalg.norm(r, axis=1) < tol_m
        done[todo[conv]] = True
        todo, r = todo[~conv], r[~conv]
        if todo.size == 0:
            break
        jac, _ = _jacobian(scene, camera_pose, rays[todo], D, p_cam[todo, 2], p_cam[todo, :2])
        j_uv = jac[:, :, 2:]
        bad = ~np.isfinite(j_uv).all(axis=(1, 2)) | (np.abs(np.linalg.det(j_uv)) < 1e-18)
        j_uv[bad] = np.eye(2)
        step = np.linalg.solve(j_uv, r[..., None])[..., 0]
        rays[todo, 2:] -= np.where(np.isfinite(step), step, 0.0)
    o, d = camera_rays_to_base(camera_pose, rays, D)
    tr = trace(scene, o, d, shade=False)
    with np.errstate(invalid="ignore"):
        visible = done & (np.linalg.norm(tr.hit - pts, axis=1) < visible_tol_m)
    ext = np.concatenate([rays, np.ones((n, 1))], axis=1)
    kl = (ext @ np.linalg.inv(H).T)[:, 2:4]
    kl[~done] = np.nan
    return kl, np.where(done, tr.refractor, -1), done, visible
