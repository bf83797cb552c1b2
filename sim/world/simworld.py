"""``SimWorld``: the simulated light-field world the fake camera and the tests talk to.

One object holds the built scene (textures are generated once, seeded) and offers rendering,
ground truth, LFR captures and the white-image calibration archive. Captures and white images
come from the lenslet forward model (:class:`sim.world.lenslet.LensletCamera`, configured by
``settings.lenslet``); its ray model (and so the H of a decoded capture) is the lenslet
camera's, while :meth:`SimWorld.render_lightfield` uses ``settings.camera``'s ``H``.
"""

from __future__ import annotations

import cv2
import numpy as np

from rlff.geometry import Pose
from rlff.lightfield import LightField
from sim.world.groundtruth import GroundTruth, ground_truth, project_point
from sim.world.lenslet import LensletCamera
from sim.world.objects import Scene
from sim.world.render import render_lightfield, render_ray_array
from sim.world.scene import SceneSettings, plane_axes, unit


class SimWorldError(RuntimeError):
    """The simulated world failed to produce an output (e.g. PNG encoding)."""


class SimWorld:
    """Simulated scene + light-field camera; deterministic given ``settings.seed``.

    Attributes: ``settings``, ``scene``, ``H`` (5x5), ``D`` (m), ``lf_shape`` (J, I, L, K).
    """

    def __init__(self, settings: SceneSettings) -> None:
        self.settings = settings
        self.scene = Scene.from_settings(settings)
        cam = settings.camera
        self.H: np.ndarray = cam.intrinsics()
        self.D: float = float(cam.plane_separation_m)
        self.lf_shape: tuple[int, int, int, int] = (*cam.n_views, *cam.n_pixels)
        self._lenslet: LensletCamera | None = None

    # ---- rendering ---------------------------------------------------------------------------
    def render_lightfield(self, camera_pose: Pose) -> LightField:
        """RGB float32 light field in [0, 1] seen from ``camera_pose`` (camera in base frame).

        With ``settings.true_optics`` the rays traced are the true ones (and from the true
        camera pose) while the light field carries the model's ``H``."""
        to = self.settings.true_optics
        if to is None:
            return render_lightfield(self.scene, camera_pose, self.H, self.D, self.lf_shape,
                                     self.settings.camera.supersampling)
        per_px = (self.H[2, 2], self.H[3, 3])
        lf = render_lightfield(self.scene, to.camera_pose(camera_pose), self.H, self.D,
                               self.lf_shape, self.settings.camera.supersampling,
                               ray_map=lambda rays: to.true_rays(rays, self.D, per_px))
        lf.metadata["camera_pose"] = camera_pose.to_dict()
        return lf

    def render_rays(self, camera_pose: Pose, rays: np.ndarray) -> np.ndarray:
        """Radiance (N, 3) float32 of camera-frame rays (N, 4) = (s, t, u, v) with this ``D``."""
        rays = np.asarray(rays, dtype=np.float64)
        if rays.ndim != 2 or rays.shape[1] != 4:
            raise ValueError(f"rays must have shape (N, 4) = s, t, u, v; got {rays.shape}")
        return render_ray_array(self.scene, camera_pose, rays, self.D)

    def ground_truth(self, camera_pose: Pose, grid_step_px: int = 8) -> GroundTruth:
        """True pose and characteristic points of the textured features on a ``grid_step_px``
        pixel grid of the central view (see :mod:`sim.world.groundtruth`)."""
        return ground_truth(self.scene, camera_pose, self.H, self.D, self.lf_shape,
                            grid_step_px)

    def project_point(self, camera_pose: Pose, points_base: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Central-view (k, l) of base-frame points through refraction; see
        :func:`sim.world.groundtruth.project_point` (returns kl, refractor, converged, visible)."""
        return project_point(self.scene, camera_pose, points_base, self.H, self.D,
                             self.lf_shape)

    def board_pose(self, index: int = 0) -> Pose:
        """Pose of ``settings.boards[index]``'s board frame (OpenCV ChArUco convention) in the
        base frame. Raises IndexError when there is no such board."""
        bs = self.settings.boards[index]
        return bs.board_pose(*plane_axes(unit(bs.normal, "board normal"), bs.x_hint))

    def preview_png(self, camera_pose: Pose) -> bytes:
        """Central view as an 8-bit RGB PNG (rendered on the fly)."""
        J, I, L, K = self.lf_shape
        jc, ic = J // 2, I // 2
        kk, ll = np.meshgrid(np.arange(K, dtype=float), np.arange(L, dtype=float))
        idx = np.stack([np.full(kk.size, ic), np.full(kk.size, jc), kk.ravel(), ll.ravel(),
                        np.ones(kk.size)], axis=1)
        rgb = self.render_rays(camera_pose, (idx @ self.H.T)[:, :4]).reshape(L, K, 3)
        img = np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8)
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
        if not ok:
            raise SimWorldError("OpenCV failed to encode the preview PNG")
        return buf.tobytes()

    # ---- captures ------------------------------------------------------------------------------
    @property
    def lenslet(self) -> LensletCamera:
        """The lenslet forward model (``settings.lenslet``, built on first use)."""
        if self._lenslet is None:
            self._lenslet = LensletCamera(self.settings)
        return self._lenslet

    def true_lightfield_H(self) -> np.ndarray:
        """The H of this camera's true optics (``settings.true_optics``), 5x5 0-based: what
        a perfect board calibration finds, where the decoded captures carry the metadata
        model's :meth:`LensletCamera.lightfield_H`."""
        to = self.settings.true_optics
        h = self.lenslet.lightfield_H()
        per_px = np.array([np.hypot(*h[2, 2:4]), np.hypot(*h[3, 2:4])])
        out = h.copy()
        out[2:4] = to.focal_scale * h[2:4]
        out[2:4, 4] -= to.focal_scale * np.asarray(to.principal_point_offset_px) * per_px
        if to.focus_distance_m:
            out[2:4] -= h[0:2] * (self.D / to.focus_distance_m)
        return out

    def capture_lfr(self, camera_pose: Pose, serial: str = "SIM0000001",
                    frame_index: int = 0) -> bytes:
        """A raw LFR file (bytes) of a picture taken at ``camera_pose``: the lenslet model's
        sensor image of this scene (through ``settings.true_optics`` when set; the metadata
        stays the model's), with shot / read noise drawn from (seed, frame_index), so
        the same arguments give the same bytes."""
        rng = np.random.default_rng([self.settings.seed, int(frame_index)])
        to = self.settings.true_optics
        if to is None:
            raw = self.lenslet.raw_image(lambda rays: self.render_rays(camera_pose, rays), rng)
        else:  # the model's rays -> the true ones, from the true camera pose
            h = self.lenslet.lightfield_H()
            per_px = (float(np.hypot(*h[2, 2:4])), float(np.hypot(*h[3, 2:4])))
            true_pose = to.camera_pose(camera_pose)
            raw = self.lenslet.raw_image(
                lambda rays: self.render_rays(true_pose, to.true_rays(rays, self.D, per_px)),
                rng)
        return bytes(self.lenslet.to_lfr(raw, serial, frame_index))

    def calibration_archive(self) -> bytes:
        """Tar archive (bytes) of the white images ``MOD_NNNN.RAW`` / ``.TXT`` (caldata) of the
        lenslet model at its ``calibration_steps``."""
        return bytes(self.lenslet.calibration_archive())
