"""True optics of the simulated camera, departing from the metadata model as a real Illum does.

The decoder builds H from the frame metadata through a thin-lens model focused at infinity
(:class:`rlff.lytro.calibration.PlenopticOptics`), and the config gives a nominal
camera-in-flange (``arm.tool_offset``). Without ``scene.true_optics`` the simulator renders with
exactly that model, so nothing shows the model's error. With it, every ray the simulated camera
records is first mapped from the model's ray to the *true* ray:

* ``focus_distance_m``: the main lens focused at a finite distance Z_f: all rays of one lenslet
  meet at depth Z_f, so ``u += -s D / Z_f`` (a view-pixel coupling the model lacks);
* ``focal_scale``: the true focal length over the model's (scales the directions);
* ``principal_point_offset_px``: the optical axis is this many light-field pixels ``(k, l)``
  from where the model puts it (shifts the directions);
* ``radial_k``: radial distortion ``(k1, k2)`` of the normalised directions
  ``d = (u, v) / D`` (after the terms above): ``d' = d (1 + k1 |d|^2 + k2 |d|^4)``;
* ``camera_offset``: the true camera pose in the nominal camera frame (the true
  camera-in-flange differs from the config's by this transform).

The ray model is the plane pair of :mod:`rlff.lightfield`: a ray ``(s, t, u, v)`` passes through
``(s, t, 0)`` and ``(s + u, t + v, D)`` in the camera frame.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from drivers.settings import PoseSpec, StrictModel
from rlff.geometry import Pose


class TrueOpticsSettings(StrictModel):
    """``scene.true_optics``: how the simulated camera's real optics depart from the model."""

    focus_distance_m: float | None = Field(
        None, gt=0, description="main lens focus distance, m (None: infinity, as the model)")
    focal_scale: float = Field(1.0, gt=0.5, lt=2.0,
                               description="true focal length / the metadata's")
    principal_point_offset_px: tuple[float, float] = Field(
        (0.0, 0.0), description="optical axis offset, light-field pixels (k, l)")
    radial_k: tuple[float, float] = Field((0.0, 0.0),
                                          description="radial distortion k1, k2 of (u, v)/D")
    camera_offset: PoseSpec = Field(
        default_factory=PoseSpec,
        description="true camera pose in the nominal camera frame (camera-in-flange error)")

    def camera_pose(self, nominal_camera_pose: Pose) -> Pose:
        """Where the camera really is when the arm reports ``nominal_camera_pose``."""
        return nominal_camera_pose @ self.camera_offset.to_pose()

    def true_rays(self, rays: np.ndarray, D: float, u_per_px: tuple[float, float]
                  ) -> np.ndarray:
        """True rays (N, 4) of the model's rays ``(s, t, u, v)`` (N, 4); ``u_per_px`` is the
        change of ``(u, v)`` per light-field pixel ``(k, l)`` (H[2, 2], H[3, 3])."""
        r = np.array(rays, dtype=np.float64, copy=True)
        pp = np.asarray(self.principal_point_offset_px, dtype=float) * np.asarray(u_per_px)
        d = (r[:, 2:4] - pp) * self.focal_scale / D
        if self.focus_distance_m is not None:
            d -= r[:, 0:2] / self.focus_distance_m
        k1, k2 = self.radial_k
        if k1 or k2:  # distortion of the ray direction, as the LF Toolbox models it
            rr = np.sum(d * d, axis=1, keepdims=True)
            d = d * (1.0 + k1 * rr + k2 * rr * rr)
        r[:, 2:4] = d * D
        return r
